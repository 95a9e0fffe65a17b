"""What a planner predicts with: a trained smgraph model, in millimetres, batched over plans.

A :class:`Dynamics` reads an episode batch's :class:`History` (the last frames of
keypoints and commands) once per control step (:meth:`Dynamics.prepare`) and then
predicts the keypoints that candidate plans produce (:meth:`Dynamics.rollout`):
plans ``[E, K, H, F]`` (K candidates per episode, H frames, mm) -> keypoints
``[E, K, H, N, 3]`` mm. :class:`LearnedDynamics` does this with any trained model
(``nri-rnn``, ``nri-mlp``, ``mlp``, ``lstm``, ``linear``, ``last``) and the
:class:`~smgraph.data.Normaliser` stored with it; its rollout is differentiable in the
plans (the gradient planner's path).

For the NRI models the edges are inferred once per control step from the history
(the encoder reads the last ``encoder_frames`` frames, in eval mode: the one-hot
argmax) and the K candidates of an episode are decoded with those edges; this is the
model's own eval-mode prediction, without running the encoder K times. Models with
``start_rollout`` (``nri-rnn``, ``nri-mlp``, ``lstm``) also run their burn-in (the GRU's
or LSTM's warm-up on the history) once per episode and step: the K candidates continue
from it (``continue_rollout``, the same predictions as the model's forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from smgraph.config import FIXED_NODE_MODELS
from smgraph.data import Normaliser
from smgraph.graph import fully_connected, labels_to_edges
from smgraph.models.base import DynamicsModel, ModelInput

__all__ = ["Dynamics", "History", "LearnedDynamics", "load_dynamics"]


@dataclass
class History:
    """The last L frames of E episodes.

    positions: [E, L, N, 3] keypoints, mm, hand frame (node ``3 f + phalanx``).
    commands: [E, L, F] cable commands, mm; ``commands[:, t]`` produced ``positions[:, t]``.
    """

    positions: np.ndarray
    commands: np.ndarray

    def __post_init__(self) -> None:
        p, c = np.asarray(self.positions), np.asarray(self.commands)
        if p.ndim != 4 or p.shape[-1] != 3:
            raise ValueError(f"History.positions must be [E, L, N, 3] mm, got {p.shape}")
        if c.ndim != 3 or c.shape[:2] != p.shape[:2]:
            raise ValueError(
                f"History.commands must be [E={p.shape[0]}, L={p.shape[1]}, F] mm, got {c.shape}"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(c))):
            raise ValueError("History holds non-finite positions or commands")

    @property
    def n_episodes(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_nodes(self) -> int:
        return int(self.positions.shape[2])

    @property
    def n_fingers(self) -> int:
        return int(self.commands.shape[2])

    def last(self, frames: int) -> History:
        """The last ``frames`` frames (a ValueError when fewer are held)."""
        if frames > self.n_frames:
            raise ValueError(f"the history holds {self.n_frames} frames, {frames} are needed")
        return History(self.positions[:, -frames:], self.commands[:, -frames:])


@runtime_checkable
class Dynamics(Protocol):
    """A predictor of keypoints under candidate plans (see the module docstring)."""

    #: frames of history :meth:`prepare` reads
    history_frames: int
    #: whether :meth:`rollout` propagates gradients to the plans
    differentiable: bool

    def prepare(self, history: History) -> Any:
        """Per-step context of the E episodes (e.g. the normalised burn-in, the edges)."""
        ...

    def rollout(self, context: Any, plans: Tensor) -> Tensor:
        """Keypoints [E, K, H, N, 3] mm produced by plans [E, K, H, F] mm."""
        ...


@dataclass
class _Context:
    positions: Tensor  # [E, N, burn_in, D] normalised
    actions: Tensor  # [E, burn_in, A] normalised (model channels)
    edges: Tensor | None  # [E, N, N] int64 labels (NRI, hard edges)
    context_positions: Tensor | None  # [E, N, Lc, D] (NRI, soft edges)
    context_actions: Tensor | None
    n_fingers: int
    start: Any = None  # the model's start_rollout for the E episodes, where it has one


class LearnedDynamics:
    """A trained :class:`~smgraph.models.base.DynamicsModel` as a :class:`Dynamics`.

    model: the model (put in eval mode here). normaliser: the statistics it was trained
    with. n_nodes, n_fingers: the hand it will control; a fixed-size model
    (``linear``, ``mlp``, ``lstm``) built for another node count, or a hand with more
    fingers than the model has action channels, is a ValueError. A hand with fewer
    fingers gets the missing channels at 0 mm ("not pulled", as
    :func:`smgraph.data.match_actions`). name: a label for tables.
    """

    differentiable = True

    def __init__(
        self,
        model: DynamicsModel,
        normaliser: Normaliser,
        n_nodes: int,
        n_fingers: int,
        name: str | None = None,
    ) -> None:
        if not isinstance(model, DynamicsModel):
            raise TypeError(f"model must be a DynamicsModel, got {type(model).__name__}")
        cfg = model.cfg
        if cfg.n_dims != 3:
            raise ValueError(f"the model predicts {cfg.n_dims}-D nodes; control needs 3-D")
        if n_nodes != 3 * n_fingers:
            raise ValueError(
                f"a hand of {n_fingers} fingers has {3 * n_fingers} nodes (3 per finger), "
                f"got n_nodes={n_nodes}"
            )
        if cfg.name in FIXED_NODE_MODELS and cfg.n_nodes != n_nodes:
            raise ValueError(
                f"model {cfg.name!r} was built for n_nodes={cfg.n_nodes} (its input is the "
                f"flattened node vector) and cannot control a hand of {n_nodes} nodes "
                f"({n_fingers} fingers); use a graph model (nri-rnn, nri-mlp)"
            )
        if n_fingers > cfg.n_actions:
            raise ValueError(
                f"the hand has {n_fingers} fingers but the model takes {cfg.n_actions} "
                "action channels; a model cannot control cables it has never seen"
            )
        self.model = model.eval()
        self.normaliser = normaliser
        self.n_nodes, self.n_fingers = n_nodes, n_fingers
        self.name = name or cfg.name
        self.burn_in = int(model.burn_in)
        self.uses_encoder = bool(model.uses_encoder)
        self.encoder_frames = int(cfg.encoder_frames) if self.uses_encoder else 0
        self.hard_edges = bool(getattr(cfg, "hard_eval", True))
        self.history_frames = max(self.burn_in, self.encoder_frames)
        #: the burn-in is run once per episode and step, not once per candidate
        self.shared_burn_in = callable(getattr(model, "start_rollout", None))
        self.n_actions = int(cfg.n_actions)
        self._senders, self._receivers = fully_connected(n_nodes)
        self._pos_scale = torch.as_tensor(normaliser.pos_scale, dtype=torch.float32)
        self._pos_offset = torch.as_tensor(normaliser.pos_offset, dtype=torch.float32)

    # -- normalisation (torch, differentiable) ------------------------------------------
    def _norm_pos(self, x_mm: np.ndarray) -> Tensor:
        return torch.from_numpy(self.normaliser.positions(x_mm))

    def _norm_act(self, a_mm: Tensor) -> Tensor:
        """Commands [..., F] mm -> normalised model actions [..., A] (missing channels 0 mm)."""
        pad = self.n_actions - a_mm.shape[-1]
        if pad:
            a_mm = torch.cat([a_mm, a_mm.new_zeros((*a_mm.shape[:-1], pad))], dim=-1)
        return (a_mm - self.normaliser.act_offset) / self.normaliser.act_scale

    def _unnorm_pos(self, x: Tensor) -> Tensor:
        return x * self._pos_scale + self._pos_offset

    # -- Dynamics ------------------------------------------------------------------------
    def check_history(self, history: History) -> None:
        """ValueError unless the history fits this hand and holds enough frames."""
        if history.n_nodes != self.n_nodes:
            raise ValueError(
                f"the history has {history.n_nodes} nodes, this controller was set up for "
                f"{self.n_nodes} ({self.n_fingers} fingers)"
            )
        if history.n_fingers != self.n_fingers:
            raise ValueError(
                f"the history has {history.n_fingers} command channels, the hand has "
                f"{self.n_fingers} fingers"
            )
        if history.n_frames < self.history_frames:
            raise ValueError(
                f"model {self.name!r} reads {self.history_frames} frames of history, "
                f"got {history.n_frames}"
            )

    @torch.no_grad()
    def prepare(self, history: History) -> _Context:
        self.check_history(history)
        bi = self.burn_in
        pos = self._norm_pos(history.positions[:, -bi:]).permute(0, 2, 1, 3).contiguous()
        act = self._norm_act(torch.as_tensor(history.commands[:, -bi:], dtype=torch.float32))
        edges = cpos = cact = None
        if self.uses_encoder:
            lc = self.encoder_frames
            cpos = self._norm_pos(history.positions[:, -lc:]).permute(0, 2, 1, 3).contiguous()
            cact = self._norm_act(torch.as_tensor(history.commands[:, -lc:], dtype=torch.float32))
            if self.hard_edges:
                logits = self.model.encode(cpos, cact)  # type: ignore[operator]
                labels = logits.argmax(-1)
                edges = labels_to_edges(labels, self._senders, self._receivers, self.n_nodes)
                cpos = cact = None
        ctx = _Context(pos, act, edges, cpos, cact, history.n_fingers)
        if self.shared_burn_in and (edges is not None or not self.uses_encoder):
            source = "true" if edges is not None else "inferred"
            ctx.start = self.model.start_rollout(  # type: ignore[operator]
                ModelInput(pos, act, edges=edges), source
            )
        return ctx

    def rollout(self, context: _Context, plans: Tensor) -> Tensor:
        if plans.ndim != 4 or plans.shape[-1] != context.n_fingers:
            raise ValueError(
                f"plans must be [E, K, H, F={context.n_fingers}] mm, got {tuple(plans.shape)}"
            )
        e, k, h, _ = plans.shape
        if context.positions.shape[0] != e:
            raise ValueError(f"plans hold {e} episodes, the context {context.positions.shape[0]}")
        bi = self.burn_in
        n = self.n_nodes
        plan_act = self._norm_act(plans.to(torch.float32))  # [E, K, H, A]
        hist_act = context.actions[:, None].expand(e, k, bi, self.n_actions)
        actions = torch.cat([hist_act, plan_act], dim=2).reshape(e * k, bi + h, self.n_actions)
        pos = context.positions[:, None].expand(e, k, n, bi, 3).reshape(e * k, n, bi, 3)

        def rep(t: Tensor | None) -> Tensor | None:
            if t is None:
                return None
            return t[:, None].expand(e, k, *t.shape[1:]).reshape(e * k, *t.shape[1:])

        if context.start is not None:
            pred = self.model.continue_rollout(  # type: ignore[operator]
                context.start, actions, h, repeats=k
            )
            return self._unnorm_pos(pred).view(e, k, n, h, 3).transpose(2, 3)
        inp = ModelInput(
            positions=pos,
            actions=actions,
            context_positions=rep(context.context_positions),
            context_actions=rep(context.context_actions),
            edges=rep(context.edges),
        )
        source = "true" if context.edges is not None else "inferred"
        out = self.model(inp, h, edge_source=source)
        pred = self._unnorm_pos(out.predictions)  # [E*K, N, H, 3]
        return pred.view(e, k, n, h, 3).transpose(2, 3)


def load_dynamics(
    run_dir: str | Path, n_nodes: int, n_fingers: int, checkpoint: str | None = None
) -> LearnedDynamics:
    """The best checkpoint of a training run (``python -m smgraph.train``) as a
    :class:`LearnedDynamics` for a hand of ``n_fingers`` fingers, on the CPU."""
    from smgraph.evaluate import load_run
    from smgraph.train import BEST_FILE

    cfg, _, normaliser, model, _ = load_run(run_dir, checkpoint or BEST_FILE, "cpu")
    label = cfg.model
    if cfg.is_nri:
        label = f"{cfg.model} ({cfg.edges})"
    return LearnedDynamics(model, normaliser, n_nodes, n_fingers, name=label)
