"""Data preparation: normalisation with training-store statistics, windows, loaders for a split.

The :class:`Normaliser` is fitted on the training store once and travels with the
model (inside every checkpoint and as ``normaliser.json``); the same statistics are
applied to every split at evaluation, whatever its number of nodes or fingers.

- Positions: per coordinate (x, y, z), pooled over samples, frames and nodes, so the
  statistics fit any N. ``"minmax"`` maps each coordinate's training range to
  [-1, 1]; ``"standard"`` gives zero mean, unit variance; ``"scalar"`` maps the range
  of all coordinates together to [-1, 1] with one offset and one scale, as the
  authors' ``utils.load_data`` (``loc_max = loc_train.max()``).
- Actions: one offset and one scale pooled over every finger (all cables are the
  same kind of actuator), so they fit any F.
- A store with fewer fingers than the model has action channels (``test_fingers``:
  3 of 4) is zero-padded in *raw* units (an absent finger's cable is not pulled)
  before normalising; a store with more fingers than the model is an error.

Windows (frames of a T = 100 trajectory at 8 Hz): the NRI encoder observes frames
``0 .. encoder_frames-1`` (context ``(0, 50)``); the decoder works on the rest.
Training windows of ``burn_in + prediction_steps`` frames start anywhere in
``[decoder_start, T - window]``; a model whose window does not fit there (the LSTM,
burn-in 50) starts anywhere in ``[0, T - window]``. Validation and evaluation are
deterministic: the first predicted frame is ``t0`` (55) for every model, so every
model is scored on the same target frames.

Node slots (:func:`pad_node_slots`): a hand with fewer nodes than a fixed-size model
takes (``test_fingers``: 9 of 12) is padded to the model's slots as the authors'
data kept 12 slots: the missing finger's nodes sit still at the hand frame's origin
(0 mm), with no edges, and its cable is not pulled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smgraph.config import NORMALISATIONS, TrainConfig
from smgraph.models.base import ModelConfig, ModelInput
from softsim.device import resolve_device as resolve_device_name

NORMALISER_VERSION = 1


@dataclass
class Normaliser:
    """Affine normalisation ``(x - offset) / scale`` fitted on the training store.

    pos_offset, pos_scale: [D] per-coordinate statistics of the positions (mm).
    act_offset, act_scale: statistics of the actions (mm), shared by every finger.
    mode: ``"minmax"`` or ``"standard"`` (how the statistics were computed).
    """

    mode: str
    pos_offset: np.ndarray
    pos_scale: np.ndarray
    act_offset: float
    act_scale: float

    def __post_init__(self) -> None:
        if self.mode not in NORMALISATIONS:
            raise ValueError(f"mode must be one of {list(NORMALISATIONS)}, got {self.mode!r}")
        self.pos_offset = np.asarray(self.pos_offset, dtype=np.float64).reshape(-1)
        self.pos_scale = np.asarray(self.pos_scale, dtype=np.float64).reshape(-1)
        if self.pos_offset.shape != self.pos_scale.shape:
            raise ValueError(
                f"pos_offset {self.pos_offset.shape} and pos_scale {self.pos_scale.shape} differ"
            )
        if not (np.all(np.isfinite(self.pos_scale)) and np.all(self.pos_scale > 0)):
            raise ValueError(f"pos_scale must be finite and > 0, got {self.pos_scale}")
        self.act_offset = float(self.act_offset)
        self.act_scale = float(self.act_scale)
        if not (np.isfinite(self.act_scale) and self.act_scale > 0):
            raise ValueError(f"act_scale must be finite and > 0, got {self.act_scale}")

    @property
    def n_dims(self) -> int:
        """D, the coordinates per node the statistics cover."""
        return int(self.pos_offset.shape[0])

    @classmethod
    def fit(cls, positions: np.ndarray, actions: np.ndarray, mode: str = "minmax") -> Normaliser:
        """Statistics of positions [S, T, N, D] and actions [S, T, F] (raw units).

        A coordinate (or the actions) that never varies gets scale 1, so it maps to 0.
        """
        if mode not in NORMALISATIONS:
            raise ValueError(f"mode must be one of {list(NORMALISATIONS)}, got {mode!r}")
        positions = np.asarray(positions)
        actions = np.asarray(actions)
        if positions.ndim != 4 or positions.shape[0] == 0:
            raise ValueError(f"positions must be [S>0, T, N, D], got {positions.shape}")
        if actions.ndim != 3:
            raise ValueError(f"actions must be [S, T, F], got {actions.shape}")
        pos = positions.reshape(-1, positions.shape[-1]).astype(np.float64)
        act = actions.reshape(-1).astype(np.float64)
        if mode == "scalar":
            lo, hi = pos.min(), pos.max()
            pos_offset = np.full(pos.shape[1], (hi + lo) / 2)
            pos_scale = np.full(pos.shape[1], (hi - lo) / 2)
            if act.size:
                act_offset, act_scale = (act.max() + act.min()) / 2, (act.max() - act.min()) / 2
            else:
                act_offset, act_scale = 0.0, 1.0
        elif mode == "minmax":
            lo, hi = pos.min(axis=0), pos.max(axis=0)
            pos_offset, pos_scale = (hi + lo) / 2, (hi - lo) / 2
            if act.size:
                act_offset, act_scale = (act.max() + act.min()) / 2, (act.max() - act.min()) / 2
            else:
                act_offset, act_scale = 0.0, 1.0
        else:
            pos_offset, pos_scale = pos.mean(axis=0), pos.std(axis=0)
            act_offset, act_scale = (act.mean(), act.std()) if act.size else (0.0, 1.0)
        pos_scale = np.where(pos_scale > 1e-12, pos_scale, 1.0)
        act_scale = act_scale if act_scale > 1e-12 else 1.0
        return cls(mode, pos_offset, pos_scale, act_offset, act_scale)

    def positions(self, x: np.ndarray) -> np.ndarray:
        """Normalise positions [..., D] (float32 out)."""
        x = np.asarray(x)
        if x.shape[-1] != self.n_dims:
            raise ValueError(f"positions have D={x.shape[-1]}, the normaliser has D={self.n_dims}")
        return ((x - self.pos_offset) / self.pos_scale).astype(np.float32)

    def unnormalise_positions(self, x: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Back to millimetres: positions [..., D]."""
        if isinstance(x, torch.Tensor):
            scale = torch.as_tensor(self.pos_scale, dtype=x.dtype, device=x.device)
            offset = torch.as_tensor(self.pos_offset, dtype=x.dtype, device=x.device)
            return x * scale + offset
        return (np.asarray(x) * self.pos_scale + self.pos_offset).astype(np.float32)

    def actions(self, a: np.ndarray) -> np.ndarray:
        """Normalise actions [..., F] (float32 out)."""
        return ((np.asarray(a) - self.act_offset) / self.act_scale).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable statistics."""
        return {
            "version": NORMALISER_VERSION,
            "mode": self.mode,
            "pos_offset": self.pos_offset.tolist(),
            "pos_scale": self.pos_scale.tolist(),
            "act_offset": self.act_offset,
            "act_scale": self.act_scale,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normaliser:
        """Inverse of :meth:`to_dict`."""
        if d.get("version") != NORMALISER_VERSION:
            raise ValueError(
                f"normaliser version {d.get('version')!r}, expected {NORMALISER_VERSION}"
            )
        return cls(d["mode"], d["pos_offset"], d["pos_scale"], d["act_offset"], d["act_scale"])

    def save_json(self, path: str | Path) -> None:
        """Write the statistics as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load_json(cls, path: str | Path) -> Normaliser:
        """Read statistics written by :meth:`save_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))


#: The normalisations every run is scored in, whatever it was trained with: ours
#: (per coordinate) and the authors' (one scalar).
SCORING_MODES = ("minmax", "scalar")


def scoring_normalisers(positions: np.ndarray, actions: np.ndarray) -> dict[str, Normaliser]:
    """The :data:`SCORING_MODES` normalisers of raw training arrays [S, T, N, D], [S, T, F]."""
    return {mode: Normaliser.fit(positions, actions, mode) for mode in SCORING_MODES}


def subset_raw(raw: dict[str, np.ndarray | None], k: int | None) -> dict[str, np.ndarray | None]:
    """The first ``k`` samples of raw split arrays (all of them for ``None``)."""
    if k is None:
        return raw
    n = raw["positions"].shape[0]  # type: ignore[union-attr]
    if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= n:
        raise ValueError(f"train_subset must be an int in [1, {n}] (the store's hands), got {k!r}")
    return {key: (None if v is None else v[:k]) for key, v in raw.items()}


def pad_node_slots(
    raw: dict[str, np.ndarray | None], slots: int
) -> tuple[dict[str, np.ndarray | None], int]:
    """Raw split arrays with the node axis padded to ``slots`` (the authors' 12).

    Padded nodes sit at 0 mm on every frame, have no edges and belong to finger ids
    after the store's own (``node_finger``); they are appended after the real nodes.
    Returns (padded arrays, real node count N). Errors: more nodes than ``slots``.
    """
    pos = raw["positions"]
    assert pos is not None
    s, t, n, d = pos.shape
    if not isinstance(slots, int) or isinstance(slots, bool) or slots < n:
        raise ValueError(f"cannot pad {n} nodes to {slots!r} slots (slots must be >= {n})")
    if slots == n:
        return raw, n
    out = dict(raw)
    out["positions"] = np.concatenate([pos, np.zeros((s, t, slots - n, d), pos.dtype)], axis=2)
    edges = raw.get("edges")
    if edges is not None:
        padded = np.zeros((s, slots, slots), dtype=edges.dtype)
        padded[:, :n, :n] = edges
        out["edges"] = padded
    finger = raw.get("node_finger")
    if finger is not None:
        first = int(np.max(finger)) + 1 if finger.size else 0
        extra = first + np.arange(slots - n) // 3
        out["node_finger"] = np.concatenate(
            [finger, np.broadcast_to(extra, (s, slots - n)).astype(finger.dtype)], axis=1
        )
    return out, n


def match_actions(actions: np.ndarray, n_actions: int) -> tuple[np.ndarray, int]:
    """Fit raw actions [S, T, F] to a model with ``n_actions`` channels.

    Returns (actions [S, T, n_actions], number of zero-padded channels). Fewer fingers
    than channels: the missing channels (the last ones) are zero, "cable not pulled";
    more fingers than channels is a ``ValueError``.
    """
    f = actions.shape[-1]
    if f > n_actions:
        raise ValueError(
            f"the store has {f} action channels (fingers) but the model takes {n_actions}; "
            "a model cannot drop actuation signals"
        )
    if f == n_actions:
        return actions, 0
    pad = np.zeros((*actions.shape[:-1], n_actions - f), dtype=actions.dtype)
    return np.concatenate([actions, pad], axis=-1), n_actions - f


@dataclass
class SplitData:
    """One split in memory, normalised.

    positions: [S, T, N, D] float32 normalised. actions: [S, T, F'] float32 normalised
    (F' = the model's action channels after padding). edges: [S, N, N] uint8 or None.
    raw_fingers: F of the store; padded_actions: channels added by padding.
    """

    name: str
    positions: np.ndarray
    actions: np.ndarray
    edges: np.ndarray | None
    node_finger: np.ndarray | None
    raw_fingers: int
    padded_actions: int

    @property
    def n_samples(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_nodes(self) -> int:
        return int(self.positions.shape[2])

    @property
    def n_actions(self) -> int:
        """F', the action channels after padding."""
        return int(self.actions.shape[-1])

    def train_loader(self, cfg: TrainConfig, burn_in: int) -> Any:
        """The training windows of ``cfg`` over this split: every window in the decoder's
        part, shuffled (dense), or one window a hand at SMG's frames in store order
        (paper); ``burn_in`` is the model's."""
        frames = self.n_frames
        if cfg.protocol == "paper":
            steps = train_steps_for(cfg, frames)
            start = eval_start(frames, burn_in, steps, cfg.eval_t0)
            return self._fixed_loader(cfg, burn_in + steps, cfg.batch_size, start)
        lo, hi = train_window_range(frames, burn_in, cfg.prediction_steps, cfg.decoder_start)
        return make_loader(
            self,
            window=cfg.window,
            batch_size=cfg.batch_size,
            start_min=lo,
            start_max=hi,
            stride=cfg.train_stride,
            context=context_window(cfg, frames),
            shuffle=True,
            permute_nodes=cfg.permute_nodes,
            seed=cfg.seed,
            with_edges=self.edges is not None,
        )

    def valid_loader(self, cfg: TrainConfig, burn_in: int) -> Any:
        """The validation windows of ``cfg``: first predicted frames ``eval_t0, eval_t0 +
        valid_stride, ...`` (dense), or one window a hand to the last frame (paper)."""
        frames = self.n_frames
        if cfg.protocol == "paper":
            steps = valid_steps_for(cfg, frames)
            start = eval_start(frames, burn_in, steps, cfg.eval_t0)
            return self._fixed_loader(cfg, burn_in + steps, cfg.batch_size, start)
        first = eval_start(frames, burn_in, cfg.prediction_steps, cfg.eval_t0)
        return make_loader(
            self,
            window=cfg.window,
            batch_size=max(cfg.batch_size, 64),
            start_min=first,
            start_max=frames - cfg.prediction_steps - burn_in,
            stride=cfg.valid_stride,
            context=context_window(cfg, frames),
            shuffle=False,
            with_edges=self.edges is not None,
        )

    def _fixed_loader(self, cfg: TrainConfig, window: int, batch_size: int, start: int) -> Any:
        """One window a hand at ``start``, store order (SMG's unshuffled DataLoader)."""
        return make_loader(
            self,
            window=window,
            batch_size=batch_size,
            start_min=start,
            start_max=start,
            context=context_window(cfg, self.n_frames),
            shuffle=False,
            with_edges=self.edges is not None,
        )


@dataclass
class TrainingData:
    """What a training run reads: the train and valid splits normalised with the
    training statistics, and the training data's statistics in every scoring
    normalisation (:data:`SCORING_MODES`)."""

    train: SplitData
    valid: SplitData
    normaliser: Normaliser
    scoring: dict[str, Normaliser]

    @classmethod
    def load(cls, cfg: TrainConfig, normaliser: Normaliser | None = None) -> TrainingData:
        """Read ``cfg.data``'s train (its first ``train_subset`` hands) and valid stores;
        ``normaliser``: the statistics of a resumed run (default: fitted on the training
        hands in ``cfg.normalisation``). Supervised NRI without true edges is an error."""
        raw = subset_raw(read_raw(cfg.data, "train"), cfg.train_subset)
        if normaliser is None:
            normaliser = Normaliser.fit(raw["positions"], raw["actions"], cfg.normalisation)
        scoring = scoring_normalisers(raw["positions"], raw["actions"])
        train = prepare_split("train", raw, normaliser)
        del raw
        valid = prepare_split("valid", read_raw(cfg.data, "valid"), normaliser, train.n_actions)
        if cfg.is_nri and cfg.edges == "supervised" and train.edges is None:
            raise ValueError("supervised NRI needs the true edges, the train store has none")
        return cls(train, valid, normaliser, scoring)

    def model_config(self, cfg: TrainConfig) -> ModelConfig:
        """``cfg``'s model on these data's sizes (N and F of the train split, D)."""
        return cfg.model_config(self.train.n_nodes, self.train.n_actions, self.normaliser.n_dims)

    def loaders(self, cfg: TrainConfig, burn_in: int) -> tuple[Any, Any]:
        """(training loader, validation loader) for a model of ``burn_in`` frames."""
        return self.train.train_loader(cfg, burn_in), self.valid.valid_loader(cfg, burn_in)

    def steps(self, cfg: TrainConfig) -> tuple[int, int]:
        """Predicted frames per (training, validation) window."""
        return train_steps_for(cfg, self.train.n_frames), valid_steps_for(cfg, self.valid.n_frames)


def store_path(data: str | Path, split: str) -> Path:
    """``data/<split>.zarr``; a clear error when it does not exist."""
    path = Path(data) / f"{split}.zarr"
    if not path.exists():
        have = sorted(p.stem for p in Path(data).glob("*.zarr")) if Path(data).is_dir() else []
        raise FileNotFoundError(f"no store for split {split!r} at {path} (stores there: {have})")
    return path


def read_raw(data: str | Path, split: str) -> dict[str, np.ndarray | None]:
    """Raw arrays of one split store: positions [S,T,N,D], actions [S,T,F], edges, node_finger."""
    from softsim.store import open_store

    ds = open_store(store_path(data, split))
    edges = getattr(ds, "edges", None)
    finger = getattr(ds, "node_finger", None)
    return {
        "positions": np.asarray(ds.positions, dtype=np.float32),
        "actions": np.asarray(ds.actions, dtype=np.float32),
        "edges": None if edges is None else np.asarray(edges, dtype=np.uint8),
        "node_finger": None if finger is None else np.asarray(finger),
    }


def load_split(
    data: str | Path, split: str, normaliser: Normaliser, n_actions: int | None = None
) -> SplitData:
    """Read a split store and normalise it; actions padded to ``n_actions`` when given."""
    raw = read_raw(data, split)
    return prepare_split(split, raw, normaliser, n_actions)


def prepare_split(
    name: str,
    raw: dict[str, np.ndarray | None],
    normaliser: Normaliser,
    n_actions: int | None = None,
) -> SplitData:
    """Normalise raw arrays (see :func:`read_raw`) into a :class:`SplitData`."""
    positions, actions = raw["positions"], raw["actions"]
    assert positions is not None and actions is not None
    if positions.shape[-1] != normaliser.n_dims:
        raise ValueError(
            f"split {name!r} has D={positions.shape[-1]} coordinates, "
            f"the normaliser was fitted on D={normaliser.n_dims}"
        )
    f = actions.shape[-1]
    padded = 0
    if n_actions is not None:
        try:
            actions, padded = match_actions(actions, n_actions)
        except ValueError as exc:
            raise ValueError(f"split {name!r}: {exc}") from None
    # padded channels hold raw 0 mm ("not pulled"), mapped through the same statistics
    act = normaliser.actions(actions)
    return SplitData(
        name=name,
        positions=np.ascontiguousarray(normaliser.positions(positions)),
        actions=np.ascontiguousarray(act),
        edges=raw["edges"],
        node_finger=raw["node_finger"],
        raw_fingers=f,
        padded_actions=padded,
    )


# -- windows -------------------------------------------------------------------------


def train_window_range(
    frames: int, burn_in: int, steps: int, decoder_start: int
) -> tuple[int, int]:
    """(start_min, start_max) of training windows of ``burn_in + steps`` frames.

    Inside the decoder's part ``[decoder_start, frames)`` when the window fits there,
    otherwise anywhere in the trajectory (the LSTM's 50-frame burn-in).
    """
    length = burn_in + steps
    if length > frames:
        raise ValueError(
            f"window burn_in + prediction_steps = {burn_in} + {steps} = {length} frames "
            f"does not fit trajectories of {frames} frames"
        )
    if decoder_start + length <= frames:
        return decoder_start, frames - length
    return 0, frames - length


def eval_start(frames: int, burn_in: int, steps: int, t0: int) -> int:
    """Start frame of the deterministic window whose first predicted frame is ``t0``."""
    if t0 < burn_in:
        raise ValueError(f"t0={t0} leaves fewer than burn_in={burn_in} frames of history")
    if t0 + steps > frames:
        raise ValueError(
            f"steps must be in [1, {frames - t0}] for t0={t0} and {frames} frames, got {steps}"
        )
    return t0 - burn_in


def train_steps_for(cfg: TrainConfig, frames: int) -> int:
    """Predicted frames per training window on trajectories of ``frames`` frames."""
    if cfg.paper_to_end:
        return frames - cfg.eval_t0
    return cfg.train_steps


def valid_steps_for(cfg: TrainConfig, frames: int) -> int:
    """Predicted frames per validation window: ``prediction_steps`` (dense), the whole
    rest of the trajectory from ``eval_t0`` (paper, as SMG's 49-step validation)."""
    return frames - cfg.eval_t0 if cfg.protocol == "paper" else cfg.prediction_steps


def context_window(cfg: TrainConfig, frames: int) -> tuple[int, int] | None:
    """The encoder's observation ``(0, encoder_frames)`` for NRI models, else None."""
    if not cfg.is_nri:
        return None
    if cfg.encoder_frames > frames:
        raise ValueError(
            f"encoder_frames={cfg.encoder_frames} exceeds the {frames} frames of the store"
        )
    return (0, cfg.encoder_frames)


def make_loader(
    split: SplitData,
    *,
    window: int,
    batch_size: int,
    start_min: int,
    start_max: int,
    stride: int = 1,
    context: tuple[int, int] | None = None,
    shuffle: bool = False,
    permute_nodes: bool = False,
    seed: int = 0,
    with_edges: bool = True,
) -> Any:
    """A native :class:`smgraph.loader.WindowLoader` over a split."""
    from smgraph.loader import WindowLoader

    return WindowLoader(
        split.positions,
        split.actions,
        window=window,
        batch_size=batch_size,
        start_min=start_min,
        start_max=start_max,
        stride=stride,
        context=context,
        edges=split.edges if with_edges else None,
        permute_nodes=permute_nodes,
        shuffle=shuffle,
        drop_last=False,
        seed=seed,
    )


def edge_labels(edges: torch.Tensor, edge_types: int) -> torch.Tensor:
    """Store edges [B, N, N] (0 none, 1 proximal-to-distal, 2 distal-to-proximal) as int64
    labels for ``edge_types`` classes: 2 -> edge present or not, 3 -> as stored."""
    if edge_types == 2:
        return (edges > 0).long()
    if edge_types == 3:
        return edges.long()
    raise ValueError(f"edge_types must be 2 or 3 for labelled edges, got {edge_types}")


def batch_to_input(batch: Any, edge_types: int, device: torch.device | str = "cpu") -> ModelInput:
    """A loader ``Batch`` as a :class:`ModelInput` on ``device``."""
    edges = batch.edges
    return ModelInput(
        positions=batch.positions,
        actions=batch.actions,
        context_positions=batch.context_positions,
        context_actions=batch.context_actions,
        edges=None if edges is None else edge_labels(edges, edge_types),
    ).to(device)


def resolve_device(device: str) -> torch.device:
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (CUDA when torch sees a GPU, else the CPU)
    as a torch device (:func:`softsim.device.resolve_device` with torch's GPU count); a
    GPU torch does not see, or any other name, is a ``ValueError``."""
    return torch.device(resolve_device_name(device, torch.cuda.device_count()))
