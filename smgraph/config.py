"""The training configuration: one typed, validated dataclass with a JSON round trip.

Every run writes its :class:`TrainConfig` as ``config.json`` beside its checkpoints;
:func:`smgraph.train.train` and :func:`smgraph.evaluate.evaluate` read it back.
The defaults follow the authors' setup (NRI: batch 32, Adam at 5e-4 halved every
200 of 500 epochs, 256 encoder / 400 decoder hidden units, Gumbel temperature 0.5,
output variance 5e-5), with the step decay scaled to our default of 100 epochs.

Two training protocols (``protocol``):

- ``"dense"``: every window of every training hand once per epoch (36 windows a
  hand at stride 1), shuffled; validation on windows at ``eval_t0, eval_t0 +
  valid_stride, ...``; stop after ``patience`` epochs without a lower validation MSE.
- ``"paper"``: the budget of the authors' code (``joaodalmeida/SMG``, see
  :data:`PAPER_BUDGETS` and :func:`paper_defaults`): one window per training hand
  per epoch at fixed frames, in store order; validation on the whole rest of every
  validation hand; SMG's early-stopping rule (:func:`smgraph.train.paper_should_stop`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from softsim.device import check_device

if TYPE_CHECKING:
    from smgraph.models.base import ModelConfig

#: The authors' baselines (``joaodalmeida/SMG``, ``models/linear_baseline.py`` and
#: ``models/lstm_baseline.py``), see :mod:`smgraph.models.paper_baselines`.
PAPER_MODEL_NAMES = ("linear-paper", "mlp-paper", "lstm-paper")
#: Model names :func:`smgraph.models.build_model` knows.
MODEL_NAMES = ("last", "linear", "mlp", "lstm", "nri-mlp", "nri-rnn", *PAPER_MODEL_NAMES)
#: Models with an edge encoder (and so edge losses and edge metrics).
NRI_MODELS = ("nri-mlp", "nri-rnn")
#: Models whose input is the flattened vector of all nodes: they take only their N.
FIXED_NODE_MODELS = ("linear", "mlp", "lstm", *PAPER_MODEL_NAMES)
#: Models with SMG's recurrent burn-in loop (``step <= burn_in_steps``), where
#: ``smg_burn_in`` applies.
SMG_BURN_IN_MODELS = ("nri-rnn", "lstm-paper")
#: Burn-in (frames of ground truth before the first prediction) when not given.
DEFAULT_BURN_IN = {"lstm": 50, "lstm-paper": 50}
EDGE_MODES = ("supervised", "unsupervised")
NORMALISATIONS = ("minmax", "standard", "scalar")
PROTOCOLS = ("dense", "paper")


@dataclass(frozen=True)
class PaperBudget:
    """The training budget of one family of the authors' scripts (``joaodalmeida/SMG``).

    epochs, patience, lr_decay_every: the scripts' ``--epochs``, ``--patience`` and
    ``--lr-decay`` defaults (``None`` patience: the rule can never fire within
    ``epochs``); to_end: training rolls out to the last frame (the linear and MLP
    baselines) instead of the ``pred_train`` window. Every script: batch 32, Adam at
    lr 5e-4, the rate times 0.5 every ``lr_decay_every`` epochs.
    """

    epochs: int
    patience: int | None
    lr_decay_every: int
    to_end: bool = False
    source: str = ""


#: SMG's budgets: ``models/train.py`` lines 33-96 for the NRI (epochs 220, patience 5,
#: lr decay 100), ``models/linear_baseline.py`` lines 33-78 (epochs 200, patience 200
#: which cannot fire in 200 epochs, lr decay 200, 49-step rollouts in training) and
#: ``models/lstm_baseline.py`` lines 32-77 (epochs 200, patience 40, lr decay 200).
#: Our own baselines under the paper protocol get the NRI's budget.
PAPER_BUDGETS = {
    "nri": PaperBudget(220, 5, 100, source="models/train.py:33,72,88"),
    "linear-paper": PaperBudget(200, None, 200, True, "models/linear_baseline.py:33,62,74"),
    "mlp-paper": PaperBudget(200, None, 200, True, "models/linear_baseline.py:33,62,74"),
    "lstm-paper": PaperBudget(200, 40, 200, source="models/lstm_baseline.py:32,61,73"),
}


def paper_budget(model: str) -> PaperBudget:
    """The :class:`PaperBudget` of ``model`` (the NRI's for every model but the
    authors' baselines)."""
    _check_choice("model", model, MODEL_NAMES)
    return PAPER_BUDGETS.get(model, PAPER_BUDGETS["nri"])


def paper_defaults(model: str, encoder_frames: int = 50) -> dict[str, Any]:
    """TrainConfig values of the paper protocol for ``model``: its budget, batch 32,
    lr 5e-4, the first predicted frame ``encoder_frames + 1`` (SMG: frame 51) and, for
    the NRI, PyTorch's default initialisation of the output layer (SMG's; ours starts
    it at zero, ``ModelConfig.output_init``)."""
    b = paper_budget(model)
    extra = {"output_init": "torch"} if model in NRI_MODELS else {}
    return {
        "extra": extra,
        "protocol": "paper",
        "epochs": b.epochs,
        "patience": b.patience,
        "lr_decay_every": b.lr_decay_every,
        "lr_gamma": 0.5,
        "lr": 5e-4,
        "batch_size": 32,
        "eval_t0": encoder_frames + 1,
    }


@dataclass
class TrainConfig:
    """Everything one training run needs; validated on construction.

    Attributes:
        data: directory holding one zarr store per split (``train.zarr``, ``valid.zarr``, ...).
        out: run directory; receives ``config.json``, ``checkpoint.pt``, ``last.pt``,
            ``metrics.jsonl`` and ``normaliser.json``.
        model: one of :data:`MODEL_NAMES`.
        edges: ``"supervised"`` (edge cross-entropy on the true edges, decoder on the
            true edges) or ``"unsupervised"`` (ELBO); NRI models only, ignored otherwise.
        edge_types: 2 (no edge / edge) or 3 (none / proximal-to-distal / distal-to-proximal).
        skip_first: the decoder skips edge type 0 ("no edge") in its messages.
        prior: prior over edge types for the KL term (sums to 1, ``edge_types`` entries);
            ``None`` is uniform. Unsupervised NRI only.
        prediction_steps: predicted frames per training window.
        burn_in: ground-truth frames before the first prediction; ``None`` takes the
            model's default (50 for the LSTM, 5 otherwise).
        epochs: maximum number of epochs.
        batch_size, lr: Adam's batch size and learning rate.
        lr_decay_every, lr_gamma: step decay, the rate is multiplied by ``lr_gamma``
            every ``lr_decay_every`` epochs.
        encoder_hidden, decoder_hidden, tau, dropout: model sizes and settings.
        use_velocity: the models also see finite-difference velocities.
        variance: the Gaussian output variance of the NLL.
        encoder_frames: frames ``0 .. encoder_frames-1`` are the encoder's observation.
        decoder_start: first frame of the decoder's part of a trajectory; training
            windows start in ``[decoder_start, T - window]``.
        train_stride: spacing of training window starts; an epoch visits every window
            of every sample once (with T = 100, burn-in 5 and 10 steps: 36 windows a
            sample at stride 1, 8 at stride 5).
        eval_t0: first predicted frame of the deterministic validation/evaluation
            windows (the same target frames for every model).
        valid_stride: validation uses first predicted frames ``eval_t0, eval_t0 +
            valid_stride, ...`` that leave ``prediction_steps`` frames.
        patience: stop after this many epochs without a better validation loss
            (``None``: never stop early). The best epoch is kept either way. Under the
            paper protocol SMG's rule: stop when ``epoch > best_epoch + patience`` or
            the validation loss rose in ``patience / 2`` epochs in a row.
        normalisation: ``"minmax"`` (per coordinate to [-1, 1]), ``"standard"`` (per
            coordinate zero mean, unit standard deviation) or ``"scalar"`` (one offset
            and scale over all coordinates to [-1, 1], as SMG's ``utils.load_data``).
        protocol: ``"dense"`` or ``"paper"`` (see the module docstring).
        permute_nodes: shuffle the node order of every training sample (augmentation;
            edges are permuted to match).
        seed: seeds the model initialisation, the loader shuffles and the Gumbel noise.
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (CUDA when available;
            :mod:`softsim.device`).
        max_train_batches, max_valid_batches: cap the batches per epoch (``None``: all).
        threads: torch intra-op CPU threads (``None``: torch's default, one per core).
            On a small, busy machine 1 can be several times faster than the default.
        train_subset: train on the first ``train_subset`` hands of the training store
            only (``None``: all), the normaliser fitted on them; for same-data
            comparisons between budgets.
        smg_burn_in: the recurrent decoder is fed the ground truth while ``step <=
            burn_in`` as in SMG's ``RNNDecoder`` (``models/modules.py``): one true frame
            more than the burn-in, the first target included (``nri-rnn``,
            ``lstm-paper`` only).
        max_steps: stop after this many gradient steps in all (``None``: no limit); the
            epoch in progress is cut there, validated and checkpointed.
        max_seconds: stop once the training time (resumes included) exceeds this many
            seconds, checked after every batch, validated as ``max_steps``.
        tf32: on CUDA, float32 matrix products in TF32 (``torch.set_float32_matmul_
            precision("high")``); a setting of how, not what, is trained.
        extra: further :class:`~smgraph.models.base.ModelConfig` options passed to the
            model as they are (e.g. ``{"baseline_hidden": 64, "action_frames": 2}``); see
            :func:`extra_model_fields`.

    The model fields (``model``, ``edge_types``, ``skip_first``, the hidden widths,
    ``tau``, ``dropout``, ``use_velocity``, ``encoder_frames``, ``smg_burn_in`` and
    ``extra``) stay flat, beside the training fields, so every ``config.json`` written
    so far loads and compares as it is (the experiments cache compares these dicts);
    :meth:`model_config` builds the :class:`~smgraph.models.base.ModelConfig` from them
    once the data's sizes are known, and its checks are the model fields' checks.
    """

    data: str = "data"
    out: str = "runs/run"
    model: str = "nri-rnn"
    edges: str = "supervised"
    edge_types: int = 2
    skip_first: bool = False
    prior: list[float] | None = None
    prediction_steps: int = 10
    burn_in: int | None = None
    epochs: int = 100
    batch_size: int = 32
    lr: float = 5e-4
    lr_decay_every: int = 40
    lr_gamma: float = 0.5
    encoder_hidden: int = 256
    decoder_hidden: int = 400
    tau: float = 0.5
    dropout: float = 0.0
    use_velocity: bool = False
    variance: float = 5e-5
    encoder_frames: int = 50
    decoder_start: int = 50
    train_stride: int = 1
    eval_t0: int = 55
    valid_stride: int = 5
    patience: int | None = 20
    normalisation: str = "minmax"
    permute_nodes: bool = False
    seed: int = 0
    device: str = "auto"
    max_train_batches: int | None = None
    max_valid_batches: int | None = None
    threads: int | None = None
    protocol: str = "dense"
    train_subset: int | None = None
    smg_burn_in: bool = False
    max_steps: int | None = None
    max_seconds: float | None = None
    tf32: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.data = str(self.data)
        self.out = str(self.out)
        if self.prior is not None:
            self.prior = [float(p) for p in self.prior]
        self.validate()

    # -- derived values -------------------------------------------------------------

    @property
    def is_nri(self) -> bool:
        """Whether the model has an edge encoder."""
        return self.model in NRI_MODELS

    @property
    def resolved_burn_in(self) -> int:
        """The burn-in actually used: ``burn_in`` or the model's default."""
        if self.burn_in is not None:
            return self.burn_in
        return DEFAULT_BURN_IN.get(self.model, 5)

    @property
    def train_steps(self) -> int:
        """Predicted frames per training window: ``prediction_steps`` (dense); under the
        paper protocol SMG's slice ``data[:, :, E-B+1 : E+P]`` (``models/train.py``
        line 241, E = 50 encoder frames, B = burn-in, P = ``pred_train``) holds
        ``P - 1`` targets after the burn-in, and the authors' linear and MLP baselines
        roll out to the last frame (``frames - eval_t0``, known once the data is)."""
        if self.protocol == "paper":
            return self.prediction_steps - 1
        return self.prediction_steps

    @property
    def paper_to_end(self) -> bool:
        """Under the paper protocol, whether training rolls out to the last frame."""
        return self.protocol == "paper" and paper_budget(self.model).to_end

    @property
    def window(self) -> int:
        """Frames per training window: burn-in + predicted steps (``train_steps``)."""
        return self.resolved_burn_in + self.train_steps

    # -- validation -----------------------------------------------------------------

    def validate(self) -> None:
        """Raise ``ValueError``/``TypeError`` naming the first bad field."""
        _check_choice("model", self.model, MODEL_NAMES)
        _check_choice("edges", self.edges, EDGE_MODES)
        _check_choice("normalisation", self.normalisation, NORMALISATIONS)
        check_device(self.device)
        _check_choice("protocol", self.protocol, PROTOCOLS)
        for name in ("permute_nodes", "tf32"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.edge_types not in (2, 3) or isinstance(self.edge_types, bool):
            raise ValueError(f"edge_types must be 2 or 3, got {self.edge_types!r}")
        if self.skip_first and not self.is_nri:
            raise ValueError(f"skip_first applies to NRI models only, model is {self.model!r}")
        for name, low in (
            ("prediction_steps", 1),
            ("epochs", 0),
            ("batch_size", 1),
            ("lr_decay_every", 1),
            ("decoder_start", 0),
            ("train_stride", 1),
            ("eval_t0", 1),
            ("valid_stride", 1),
            ("seed", 0),
        ):
            _check_int(name, getattr(self, name), low)
        for name in (
            "burn_in",
            "patience",
            "max_train_batches",
            "max_valid_batches",
            "threads",
            "train_subset",
            "max_steps",
        ):
            if getattr(self, name) is not None:
                _check_int(name, getattr(self, name), 1)
        if self.max_seconds is not None and (
            not _is_real(self.max_seconds)
            or not math.isfinite(self.max_seconds)
            or self.max_seconds <= 0
        ):
            raise ValueError(f"max_seconds must be a finite number > 0, got {self.max_seconds!r}")
        if self.protocol == "paper" and self.permute_nodes:
            raise ValueError(
                "permute_nodes is a dense-protocol augmentation; SMG's windows keep the order"
            )
        if self.protocol == "paper" and self.prediction_steps < 2:
            raise ValueError(
                "the paper protocol trains on prediction_steps - 1 targets (SMG's window); "
                f"prediction_steps must be >= 2, got {self.prediction_steps}"
            )
        for name in ("lr", "variance"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not _is_real(self.lr_gamma) or not 0 < self.lr_gamma <= 1:
            raise ValueError(f"lr_gamma must be in (0, 1], got {self.lr_gamma!r}")
        if self.prior is not None:
            if not self.is_nri or self.edges != "unsupervised":
                raise ValueError(
                    "prior applies to unsupervised NRI only (model nri-*, edges 'unsupervised')"
                )
            if len(self.prior) != self.edge_types:
                raise ValueError(
                    f"prior must have edge_types={self.edge_types} entries, got {len(self.prior)}"
                )
            if any(p <= 0 or not math.isfinite(p) for p in self.prior):
                raise ValueError(f"prior entries must be finite and > 0, got {self.prior}")
            if abs(sum(self.prior) - 1.0) > 1e-6:
                raise ValueError(f"prior must sum to 1, got sum {sum(self.prior):.6g}")
        if self.eval_t0 < self.resolved_burn_in:
            raise ValueError(
                f"eval_t0={self.eval_t0} must be >= burn_in={self.resolved_burn_in} "
                "(the burn-in frames precede the first predicted frame)"
            )
        if not isinstance(self.extra, dict):
            raise TypeError(f"extra must be a dict, got {type(self.extra).__name__}")
        allowed = extra_model_fields()
        bad = sorted(set(self.extra) - set(allowed))
        if bad:
            raise ValueError(f"extra keys {bad} are not model options; allowed: {list(allowed)}")
        # the model's own fields are checked where they are defined: by the ModelConfig they
        # make (the data's sizes do not enter its checks)
        self.model_config(n_nodes=2, n_actions=1, n_dims=3)

    # -- the model ------------------------------------------------------------------

    def model_config(self, n_nodes: int, n_actions: int, n_dims: int) -> ModelConfig:
        """The :class:`~smgraph.models.base.ModelConfig` of this run on data of N
        nodes, F action channels and D coordinates: the model fields here, the
        resolved burn-in, ``extra`` on top."""
        from smgraph.models.base import ModelConfig

        burn_in = self.resolved_burn_in
        values: dict[str, Any] = {
            "name": self.model,
            "n_nodes": n_nodes,
            "n_dims": n_dims,
            "n_actions": n_actions,
            "edge_types": self.edge_types,
            "skip_first": self.skip_first,
            "encoder_hidden": self.encoder_hidden,
            "decoder_hidden": self.decoder_hidden,
            "tau": self.tau,
            "dropout": self.dropout,
            "use_velocity": self.use_velocity,
            "encoder_frames": self.encoder_frames,
            "smg_burn_in": self.smg_burn_in,
        }
        if self.model in ("lstm", "lstm-paper"):
            values["lstm_burn_in"] = burn_in
        else:
            values["burn_in"] = burn_in
            values["history"] = min(5, burn_in)
        if self.model == "lstm-paper":
            from smgraph.models.paper_baselines import PAPER_LSTM_LAYERS

            values["lstm_layers"] = PAPER_LSTM_LAYERS
        values.update(self.extra)
        return ModelConfig(**values)

    # -- JSON -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A plain JSON-serialisable dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """Build from a dict; unknown keys are an error (they are typos or another version)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}; known: {sorted(names)}")
        return cls(**values)

    def to_json(self, path: str | Path | None = None) -> str:
        """The config as indented JSON; also written to ``path`` when given."""
        text = json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"
        if path is not None:
            Path(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, source: str | Path) -> TrainConfig:
        """Read from a JSON file path or from a JSON string."""
        text = str(source)
        if not text.lstrip().startswith("{"):
            path = Path(source)
            if not path.is_file():
                raise FileNotFoundError(f"no config file at {path}")
            text = path.read_text()
        return cls.from_dict(json.loads(text))

    def replace(self, **changes: Any) -> TrainConfig:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def extra_model_fields() -> tuple[str, ...]:
    """:class:`~smgraph.models.base.ModelConfig` fields ``extra`` may set (those that
    no TrainConfig field or the training data determines)."""
    from smgraph.models.base import ModelConfig

    fixed = {"name", "n_nodes", "n_dims", "n_actions", "burn_in", "lstm_burn_in"}
    own = {f.name for f in dataclasses.fields(TrainConfig)}
    return tuple(f.name for f in dataclasses.fields(ModelConfig) if f.name not in fixed | own)


def differing_fields(
    old: dict[str, Any], new: dict[str, Any], free: tuple[str, ...] = ()
) -> list[str]:
    """Sorted keys of two config dicts whose values differ (a key missing on one side
    counts as ``None``), leaving out the ``free`` ones."""
    return sorted(k for k in set(old) | set(new) if k not in free and old.get(k) != new.get(k))


def _is_real(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def check_int_fields(obj: Any, lows: dict[str, int], prefix: str = "") -> None:
    """Raise ``ValueError`` unless each field of ``obj`` named in ``lows`` is an int
    (not a bool) at least its bound: ``"{prefix}{name} must be an int >= {low}"``."""
    for name, low in lows.items():
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{prefix}{name} must be an int >= {low}, got {v!r}")


def _check_int(name: str, value: Any, low: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
