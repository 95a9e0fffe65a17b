"""The interface shared by every dynamics model: inputs, outputs, config, base class.

All tensors are float32 in *normalised* units (see :mod:`smgraph.data`).
Frame convention: ``actions[:, t]`` is the command at frame ``t``, the command
that *produces* the state of frame ``t``. A model predicting frame ``t + 1``
from the state of frame ``t`` reads ``actions[:, t + 1]`` (and, with
``action_frames=2``, also ``actions[:, t]``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

__all__ = [
    "EDGE_SOURCES",
    "MODEL_NAMES",
    "PAPER_MODEL_NAMES",
    "DynamicsModel",
    "ModelConfig",
    "ModelInput",
    "ModelOutput",
]

MODEL_NAMES: tuple[str, ...] = ("last", "linear", "mlp", "lstm", "nri-mlp", "nri-rnn")
#: The authors' baselines as they built them (:mod:`smgraph.models.paper_baselines`).
PAPER_MODEL_NAMES: tuple[str, ...] = ("linear-paper", "mlp-paper", "lstm-paper")
_ALL_NAMES = MODEL_NAMES + PAPER_MODEL_NAMES
_FIXED_N = ("linear", "mlp", "lstm", *PAPER_MODEL_NAMES)
EDGE_SOURCES: tuple[str, ...] = ("inferred", "true")


@dataclass
class ModelInput:
    """One batch of windows.

    positions: [B, N, L, D] node states, L = burn_in + steps (frames t0-burn_in .. t0+steps-1);
        frames from ``burn_in`` on are targets and are never read by a model.
    actions: [B, L, F] actuation of all fingers on the same frames.
    context_positions: [B, N, Lc, D] the encoder's observation window (NRI only).
    context_actions: [B, Lc, F] actions of the observation window (NRI only).
    edges: [B, N, N] int64 true edge labels, ``edges[b, i, j]`` = type of edge i -> j.
    """

    positions: Tensor
    actions: Tensor
    context_positions: Tensor | None = None
    context_actions: Tensor | None = None
    edges: Tensor | None = None

    def to(self, device: torch.device | str) -> ModelInput:
        """Copy of the batch with every tensor on ``device``."""
        return ModelInput(
            *(
                None if t is None else t.to(device)
                for t in (
                    self.positions,
                    self.actions,
                    self.context_positions,
                    self.context_actions,
                    self.edges,
                )
            )
        )


@dataclass
class ModelOutput:
    """Predictions of one batch.

    predictions: [B, N, steps, D] predicted frames t0 .. t0+steps-1 (= positions[:, :, burn_in:]).
    edge_logits: [B, E, K] over the directed pairs of ``graph.fully_connected(N)`` (NRI only).
    edge_prob: [B, E, K] softmax(edge_logits) (NRI only).
    """

    predictions: Tensor
    edge_logits: Tensor | None = None
    edge_prob: Tensor | None = None


@dataclass
class ModelConfig:
    """Typed, JSON-serialisable (``dataclasses.asdict``) model configuration.

    name: one of ``MODEL_NAMES``.
    n_nodes: number of nodes; required by the fixed-size baselines (``linear``, ``mlp``,
        ``lstm``), ignored by the graph models (any N works) and by ``last``.
    n_dims: D, coordinates per node. n_actions: F, actuation signals (fingers).
    edge_types: K, edge types of the NRI. skip_first: NRI decoders send no message
        along edge type 0 ("no edge").
    encoder_hidden / decoder_hidden: hidden widths of the NRI encoder / decoders.
    tau: Gumbel-softmax temperature. dropout: dropout probability (off in eval mode).
    use_velocity: append finite-difference velocity x_t - x_{t-1} (zero at the first
        frame of a window) to the node state fed to the networks.
    burn_in: ground-truth frames consumed before predicting (all models but ``lstm``).
    encoder_frames: Lc, length of the encoder's context window (flattened into features,
        so it is fixed at construction).
    encoder_batchnorm: batch normalisation in the encoder MLPs (as NRI).
    hard_eval: hard (one-hot) inferred edges in eval mode; soft Gumbel samples in training.
    action_frames: 1 = the step t -> t+1 reads actions[:, t+1]; 2 = actions[:, t] and [:, t+1].
    history: frames of recent history fed to ``linear`` and ``mlp`` (<= burn_in).
    baseline_hidden: hidden width of the ``mlp`` and ``lstm`` baselines.
    lstm_layers: stacked LSTM layers. lstm_burn_in: burn-in of the ``lstm`` and
    ``lstm-paper`` baselines.
    output_init: ``"zero"``: the layer that outputs a position change starts at zero,
    so an untrained residual model is the last-position model; ``"torch"``: PyTorch's
    default initialisation there, as SMG's decoders and baselines.
    smg_burn_in: feed the ground truth while ``step <= burn_in`` as SMG's recurrent
    decoders do (``nri-rnn`` and ``lstm-paper`` only): the first target frame is
    input to the second prediction, which is therefore one step ahead too.
    """

    name: str
    n_nodes: int | None = None
    n_dims: int = 3
    n_actions: int = 4
    edge_types: int = 2
    skip_first: bool = False
    encoder_hidden: int = 256
    decoder_hidden: int = 400
    tau: float = 0.5
    dropout: float = 0.0
    use_velocity: bool = False
    burn_in: int = 5
    encoder_frames: int = 50
    encoder_batchnorm: bool = True
    hard_eval: bool = True
    action_frames: int = 1
    history: int = 5
    baseline_hidden: int = 256
    lstm_layers: int = 1
    lstm_burn_in: int = 50
    smg_burn_in: bool = False
    output_init: str = "zero"

    def __post_init__(self) -> None:
        if self.name not in _ALL_NAMES:
            raise ValueError(f"ModelConfig.name must be one of {_ALL_NAMES}, got {self.name!r}")
        if self.n_nodes is not None and (not isinstance(self.n_nodes, int) or self.n_nodes < 2):
            raise ValueError(f"ModelConfig.n_nodes must be None or an int >= 2, got {self.n_nodes}")
        if self.output_init not in ("zero", "torch"):
            raise ValueError(
                f"ModelConfig.output_init must be 'zero' or 'torch', got {self.output_init!r}"
            )
        if self.smg_burn_in and self.name not in ("nri-rnn", "lstm-paper"):
            raise ValueError(
                f"ModelConfig.smg_burn_in applies to nri-rnn and lstm-paper, not {self.name!r}"
            )
        if self.name in PAPER_MODEL_NAMES and (self.use_velocity or self.action_frames != 1):
            raise ValueError(
                f"{self.name!r} is the authors' baseline as built: use_velocity and "
                "action_frames do not apply"
            )
        if self.name in _FIXED_N and self.n_nodes is None:
            raise ValueError(f"ModelConfig.n_nodes is required (int >= 2) for {self.name!r}")
        for field, lo in (
            ("n_dims", 1),
            ("n_actions", 0),
            ("edge_types", 1),
            ("encoder_hidden", 1),
            ("decoder_hidden", 1),
            ("burn_in", 1),
            ("encoder_frames", 1),
            ("history", 1),
            ("baseline_hidden", 1),
            ("lstm_layers", 1),
            ("lstm_burn_in", 1),
        ):
            value = getattr(self, field)
            if not isinstance(value, int) or isinstance(value, bool) or value < lo:
                raise ValueError(f"ModelConfig.{field} must be an int >= {lo}, got {value!r}")
        for field in (
            "skip_first",
            "use_velocity",
            "encoder_batchnorm",
            "hard_eval",
            "smg_burn_in",
        ):
            if not isinstance(getattr(self, field), bool):
                raise TypeError(f"ModelConfig.{field} must be a bool, got {getattr(self, field)!r}")
        if self.skip_first and self.edge_types < 2:
            raise ValueError("ModelConfig.skip_first needs edge_types >= 2")
        if not _is_real(self.tau) or not math.isfinite(self.tau) or not self.tau > 0:
            raise ValueError(f"ModelConfig.tau must be > 0 and finite, got {self.tau!r}")
        if not _is_real(self.dropout) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ModelConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if self.action_frames not in (1, 2):
            raise ValueError(f"ModelConfig.action_frames must be 1 or 2, got {self.action_frames}")
        if self.name in ("linear", "mlp", "linear-paper", "mlp-paper") and (
            self.history > self.burn_in
        ):
            raise ValueError(
                f"ModelConfig.history must be in [1, burn_in={self.burn_in}], got {self.history}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise a ValueError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown ModelConfig fields: {sorted(unknown)}")
        return cls(**data)


def _is_real(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


class DynamicsModel(nn.Module):
    """Base class: predicts ``steps`` future frames after ``burn_in`` ground-truth frames.

    Subclasses set ``name`` and ``burn_in`` and implement :meth:`forward`.
    ``uses_encoder`` is True for models that read the context window and infer edges;
    ``trainable`` is False for models without parameters (``last``).
    """

    name: str = ""
    burn_in: int = 1
    uses_encoder: bool = False
    trainable: bool = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg

    def forward(
        self, inp: ModelInput, steps: int, edge_source: str = "inferred"
    ) -> ModelOutput:  # pragma: no cover - abstract
        raise NotImplementedError

    def check_input(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> None:
        """Validate shapes against the config; raises ValueError / TypeError."""
        if not isinstance(inp, ModelInput):
            raise TypeError(f"inp must be a ModelInput, got {type(inp).__name__}")
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        if edge_source not in EDGE_SOURCES:
            raise ValueError(f"edge_source must be one of {EDGE_SOURCES}, got {edge_source!r}")
        pos, act = inp.positions, inp.actions
        if pos.ndim != 4:
            raise ValueError(f"positions must be [B, N, L, D], got shape {tuple(pos.shape)}")
        b, n, length, d = pos.shape
        if d != self.cfg.n_dims:
            raise ValueError(f"positions last dim must be n_dims={self.cfg.n_dims}, got {d}")
        if n < 2:
            raise ValueError(f"positions must hold >= 2 nodes, got N={n}")
        if length < self.burn_in:
            raise ValueError(
                f"positions must hold >= burn_in={self.burn_in} frames, got L={length}"
            )
        if act.ndim != 3 or act.shape[0] != b or act.shape[2] != self.cfg.n_actions:
            raise ValueError(
                f"actions must be [B={b}, L, F={self.cfg.n_actions}], got {tuple(act.shape)}"
            )
        if act.shape[1] < self.burn_in + steps:
            raise ValueError(
                f"actions must cover burn_in + steps = {self.burn_in + steps} frames, "
                f"got {act.shape[1]}"
            )
        if edge_source == "true" or inp.edges is not None:
            e = inp.edges
            if e is None:
                raise ValueError("edge_source='true' needs inp.edges [B, N, N]")
            if e.shape != (b, n, n):
                raise ValueError(f"edges must be [B={b}, N={n}, N={n}], got {tuple(e.shape)}")


def node_states(positions: Tensor, use_velocity: bool) -> Tensor:
    """Node state features per frame: [B, N, L, D] -> [B, N, L, D] or [B, N, L, 2D].

    With ``use_velocity`` the finite difference v_t = x_t - x_{t-1} is appended;
    v is zero at the first frame of the window (no earlier frame is seen).
    """
    if not use_velocity:
        return positions
    vel = torch.zeros_like(positions)
    vel[:, :, 1:] = positions[:, :, 1:] - positions[:, :, :-1]
    return torch.cat([positions, vel], dim=-1)


def step_actions(actions: Tensor, t: int, action_frames: int) -> Tensor:
    """Actions read by the step that predicts frame t+1 from frame t: [B, L, F] -> [B, A*F].

    ``action_frames=1``: actions[:, t+1] (the command that produces frame t+1);
    ``action_frames=2``: cat(actions[:, t], actions[:, t+1]).
    """
    if action_frames == 1:
        return actions[:, t + 1]
    return actions[:, t : t + 2].flatten(1)


def init_output_layer(layer: nn.Module, cfg: ModelConfig) -> None:
    """:func:`zero_output_layer` unless ``cfg.output_init`` is ``"torch"`` (the layer's
    own default initialisation is kept)."""
    if cfg.output_init == "zero":
        zero_output_layer(layer)


def zero_output_layer(layer: nn.Module) -> None:
    """Zero the layer that outputs a position change, so that a residual model starts as
    the last-position baseline (its error is the motion, MSEn 1) instead of adding a
    random offset of the inputs' scale at every step; the weights still get gradients."""
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
