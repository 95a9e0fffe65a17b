"""Baselines without a graph: last position, linear, MLP and LSTM.

All predict autoregressively with a residual update x_{t+1} = x_t + delta, the
step from frame t to t+1 reading the actions of frame t+1 (``step_actions``).
``linear``, ``mlp`` and ``lstm`` have per-node weights and need the N they were
built for; a batch with another N raises a ValueError.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from smgraph.models.base import (
    DynamicsModel,
    ModelConfig,
    ModelInput,
    ModelOutput,
    init_output_layer,
    node_states,
    step_actions,
)

__all__ = ["LSTMBaseline", "LSTMRolloutStart", "LastPosition", "LinearBaseline", "MLPBaseline"]


@dataclass
class LSTMRolloutStart:
    """The shared beginning of LSTM rollouts (:meth:`LSTMBaseline.start_rollout`): the last
    burn-in frame x [B, N, D], the one before (or None), the LSTM state (h, c) [layers, B, H]
    after the warm-up (or None for a burn-in of one frame)."""

    x: Tensor
    prev: Tensor | None
    state: tuple[Tensor, Tensor] | None


def _recent_states(traj: Tensor, t: int, history: int, use_velocity: bool) -> Tensor:
    """States of frames t-history+1 .. t of ``traj`` [B, N, T, D] -> [B, N, history, S].

    Velocity uses one earlier frame when the window holds it (zero at window frame 0).
    """
    lo = max(0, t - history)
    states = node_states(traj[:, :, lo : t + 1], use_velocity)
    return states[:, :, -history:]


class _FixedN(DynamicsModel):
    """A baseline whose weights are tied to ``cfg.n_nodes``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        if not isinstance(cfg.n_nodes, int) or cfg.n_nodes < 2:
            raise ValueError(f"{cfg.name!r} needs ModelConfig.n_nodes >= 2, got {cfg.n_nodes}")
        self.n_nodes: int = cfg.n_nodes

    def check_input(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> None:
        super().check_input(inp, steps, edge_source)
        if edge_source != "inferred":
            raise ValueError(f"{self.name!r} uses no edges; edge_source must be 'inferred'")
        n = inp.positions.shape[1]
        if n != self.n_nodes:
            raise ValueError(
                f"{self.name!r} was built for n_nodes={self.n_nodes} and cannot take N={n} "
                "nodes; use a graph model (nri-mlp, nri-rnn) for another number of nodes"
            )


class LastPosition(DynamicsModel):
    """No learning: repeats the last observed frame (positions[:, :, burn_in-1])."""

    name = "last"
    trainable = False

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.burn_in = cfg.burn_in

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        last = inp.positions[:, :, self.burn_in - 1 : self.burn_in]
        return ModelOutput(predictions=last.expand(-1, -1, steps, -1).clone())


class LinearBaseline(_FixedN):
    """Per-node linear map: delta_i = W_i [states of the last ``history`` frames of node i;
    actions] + b_i, weights W [N, history * S + A * F, D]."""

    name = "linear"

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.burn_in = cfg.burn_in
        s = cfg.n_dims * (2 if cfg.use_velocity else 1)
        n_in = cfg.history * s + cfg.action_frames * cfg.n_actions
        # zero: the model starts as the last-position baseline and learns the motion
        self.weight = nn.Parameter(torch.zeros(self.n_nodes, n_in, cfg.n_dims))
        self.bias = nn.Parameter(torch.zeros(self.n_nodes, cfg.n_dims))
        if cfg.output_init == "torch":  # nn.Linear's default bounds
            bound = n_in**-0.5
            nn.init.uniform_(self.weight, -bound, bound)
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        cfg = self.cfg
        traj = inp.positions[:, :, : self.burn_in]
        b, n = traj.shape[:2]
        preds = []
        for s in range(steps):
            t = self.burn_in - 1 + s
            hist = _recent_states(traj, t, cfg.history, cfg.use_velocity).reshape(b, n, -1)
            a = step_actions(inp.actions, t, cfg.action_frames).unsqueeze(1).expand(b, n, -1)
            feats = torch.cat([hist, a], dim=-1)  # [B, N, n_in]
            delta = torch.einsum("bni,nid->bnd", feats, self.weight) + self.bias
            x = traj[:, :, t] + delta
            preds.append(x)
            traj = torch.cat([traj, x.unsqueeze(2)], dim=2)
        return ModelOutput(predictions=torch.stack(preds, dim=2))


class MLPBaseline(_FixedN):
    """MLP on the flattened vector of all N nodes: [states of the last ``history`` frames
    of every node; actions] [B, N * history * S + A * F] -> delta [B, N * D]."""

    name = "mlp"

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.burn_in = cfg.burn_in
        s = cfg.n_dims * (2 if cfg.use_velocity else 1)
        n_in = self.n_nodes * cfg.history * s + cfg.action_frames * cfg.n_actions
        h = cfg.baseline_hidden
        self.net = nn.Sequential(
            nn.Linear(n_in, h),
            nn.ReLU(),
            nn.Dropout(cfg.dropout),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Dropout(cfg.dropout),
            nn.Linear(h, self.n_nodes * cfg.n_dims),
        )
        init_output_layer(self.net[-1], cfg)

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        cfg = self.cfg
        traj = inp.positions[:, :, : self.burn_in]
        b, n, _, d = traj.shape
        preds = []
        for s in range(steps):
            t = self.burn_in - 1 + s
            hist = _recent_states(traj, t, cfg.history, cfg.use_velocity).reshape(b, -1)
            a = step_actions(inp.actions, t, cfg.action_frames)
            delta = self.net(torch.cat([hist, a], dim=-1)).view(b, n, d)
            x = traj[:, :, t] + delta
            preds.append(x)
            traj = torch.cat([traj, x.unsqueeze(2)], dim=2)
        return ModelOutput(predictions=torch.stack(preds, dim=2))


class LSTMBaseline(_FixedN):
    """LSTM on the flattened vector [states of all N nodes at frame t; actions of the step]
    [B, N * S + A * F] -> delta [B, N * D]; the hidden state is warmed up on the
    ``lstm_burn_in`` ground-truth frames, then the rollout is autoregressive."""

    name = "lstm"

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.burn_in = cfg.lstm_burn_in
        s = cfg.n_dims * (2 if cfg.use_velocity else 1)
        n_in = self.n_nodes * s + cfg.action_frames * cfg.n_actions
        self.lstm = nn.LSTM(
            n_in,
            cfg.baseline_hidden,
            num_layers=cfg.lstm_layers,
            batch_first=True,
            dropout=cfg.dropout if cfg.lstm_layers > 1 else 0.0,
        )
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(cfg.baseline_hidden, self.n_nodes * cfg.n_dims)
        init_output_layer(self.out, cfg)

    def _step_inputs(self, states: Tensor, actions: Tensor, t0: int) -> Tensor:
        """[B, N, T, S] states of frames t0.. and actions -> LSTM inputs [B, T, N*S + A*F]."""
        b, _, length, _ = states.shape
        flat = states.permute(0, 2, 1, 3).reshape(b, length, -1)
        acts = torch.stack(
            [step_actions(actions, t0 + i, self.cfg.action_frames) for i in range(length)], dim=1
        )
        return torch.cat([flat, acts], dim=-1)

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        start = self.start_rollout(inp, edge_source)
        return ModelOutput(predictions=self.continue_rollout(start, inp.actions, steps))

    def start_rollout(self, inp: ModelInput, edge_source: str = "inferred") -> LSTMRolloutStart:
        """The LSTM state after the teacher-forced warm-up on frames 0 .. burn_in - 2 and the
        last two burn-in frames: what every rollout after this burn-in shares.
        ``inp.positions`` [B, N, >= burn_in, D], ``inp.actions`` [B, >= burn_in, F]."""
        if edge_source != "inferred":
            raise ValueError(f"{self.name!r} uses no edges; edge_source must be 'inferred'")
        bi = self.burn_in
        pos = inp.positions
        if pos.ndim != 4 or pos.shape[2] < bi or inp.actions.ndim != 3 or inp.actions.shape[1] < bi:
            raise ValueError(
                f"start_rollout needs positions [B, N, >= {bi}, D] and actions [B, >= {bi}, F], "
                f"got {tuple(pos.shape)} and {tuple(inp.actions.shape)}"
            )
        if pos.shape[1] != self.n_nodes:
            raise ValueError(
                f"{self.name!r} was built for n_nodes={self.n_nodes}, got N={pos.shape[1]}"
            )
        pos = pos[:, :, :bi]
        states = node_states(pos, self.cfg.use_velocity)  # [B, N, bi, S]
        state = None
        if bi > 1:  # teacher-forced warm-up on frames 0 .. bi-2
            _, state = self.lstm(self._step_inputs(states[:, :, : bi - 1], inp.actions, 0))
        prev = pos[:, :, bi - 2] if bi >= 2 else None
        return LSTMRolloutStart(pos[:, :, bi - 1], prev, state)

    def continue_rollout(
        self, start: LSTMRolloutStart, actions: Tensor, steps: int, repeats: int = 1
    ) -> Tensor:
        """Predictions [B * repeats, N, steps, D] of ``repeats`` action sequences per sample
        of :meth:`start_rollout` (row ``b * repeats + r``); ``actions`` [B * repeats,
        >= burn_in + steps, F] (frames from burn_in - 1 on are read). Differentiable."""
        cfg = self.cfg
        bi = self.burn_in
        r = repeats
        b, n, d = start.x.shape
        if actions.ndim != 3 or actions.shape[0] != b * r or actions.shape[1] < bi + steps:
            raise ValueError(
                f"actions must be [B * repeats = {b * r}, >= burn_in + steps = {bi + steps}, F], "
                f"got {tuple(actions.shape)}"
            )
        x = start.x.repeat_interleave(r, 0) if r > 1 else start.x
        prev = start.prev
        if prev is not None and r > 1:
            prev = prev.repeat_interleave(r, 0)
        state = start.state
        if state is not None and r > 1:
            state = tuple(s.repeat_interleave(r, 1) for s in state)
        b = b * r
        preds = []
        for s in range(steps):
            t = bi - 1 + s
            st = x
            if cfg.use_velocity:
                vel = torch.zeros_like(x) if prev is None else x - prev
                st = torch.cat([x, vel], dim=-1)
            u = self._step_inputs(st.unsqueeze(2), actions, t)
            h, state = self.lstm(u, state)
            delta = self.out(self.drop(h[:, -1])).view(b, n, d)
            prev, x = x, x + delta
            preds.append(x)
        return torch.stack(preds, dim=2)
