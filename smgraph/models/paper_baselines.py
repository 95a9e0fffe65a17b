"""The authors' baselines as they built them (``joaodalmeida/SMG``), beside our own.

* ``linear-paper`` and ``mlp-paper`` (``models/linear_baseline.py``, classes
  ``LinearRegression`` and ``MLP_baseline``): one joint map over all N nodes,
  input [positions of the last ``history`` = 5 frames of every node (node-major);
  actions of 6 frames] [B, N*5*D + 6*F], output the *absolute* positions of every
  node at the next frame [B, N*D] (no residual). The MLP is Linear-ReLU-Linear-ReLU-
  Linear with ``baseline_hidden`` (256) units; PyTorch's default initialisation.
* ``lstm-paper`` (``models/lstm_baseline.py``, ``RecurrentBaseline``): a per-node
  two-layer ReLU MLP (``baseline_hidden`` units) on [x_t; actions], the N node
  embeddings concatenated into one vector feeding a 2-layer LSTM of width
  N * ``baseline_hidden`` (12 x 256 = 3072), then Linear-ReLU-Linear to N*D and a
  residual ``x_t +``. Linear layers: Xavier-normal weights, bias 0.1 (its
  ``init_weights``). With ``smg_burn_in`` the truth is fed while ``step <= burn_in``.

Action frames in our convention (``actions[:, t]`` produces frame t; the step
predicting frame t+1 reads ``actions[:, t+1]``): SMG's scripts feed the action
stored at the input frame, and its decoders pair the state of frame t with the
action stored at t, so SMG's action of frame t is the one that drives t -> t+1,
ours at t+1. The linear/MLP read SMG's actions of frames t-5..t (``action =
data[:, 0, u+45 : u+51, 3:]`` for the prediction of frame 51+u), ours t-4..t+1.

Not reproduced: SMG's rolled-out steps pair a predicted state with the action of
the previous frame (``torch.cat([output, inputs[:, :, step, 3:]])``), and its
LSTM script freezes every parameter after building the optimiser
(``param.requires_grad = False``, ``models/lstm_baseline.py`` line 215), so the
published LSTM cannot come from that script as committed; ours is trained.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from smgraph.models.base import ModelConfig, ModelInput, ModelOutput
from smgraph.models.baselines import _FixedN

__all__ = ["LSTMPaper", "LinearPaper", "MLPPaper"]

#: SMG's ``--num-layers`` of the LSTM baseline (``models/lstm_baseline.py`` line 42).
PAPER_LSTM_LAYERS = 2


def _joint_input(traj: Tensor, actions: Tensor, t: int, history: int) -> Tensor:
    """[positions of frames t-history+1..t of all nodes; actions t-history+1..t+1]:
    traj [B, N, >t, D], actions [B, L, F] -> [B, N*history*D + (history+1)*F]."""
    b = traj.shape[0]
    ctx = traj[:, :, t - history + 1 : t + 1].reshape(b, -1)  # node-major, as SMG's view
    act = actions[:, t - history + 1 : t + 2].reshape(b, -1)  # frame-major
    return torch.cat([ctx, act], dim=-1)


class _JointPaper(_FixedN):
    """Shared rollout of ``linear-paper`` and ``mlp-paper``: ``self.net`` maps the joint
    input to the absolute positions of the next frame, fed back autoregressively."""

    net: nn.Module

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.burn_in = cfg.burn_in
        if cfg.history > cfg.burn_in:
            raise ValueError(f"history={cfg.history} exceeds burn_in={cfg.burn_in}")
        self.n_in = self.n_nodes * cfg.history * cfg.n_dims + (cfg.history + 1) * cfg.n_actions
        self.n_out = self.n_nodes * cfg.n_dims

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        cfg = self.cfg
        traj = inp.positions[:, :, : self.burn_in]
        b, n, _, d = traj.shape
        preds = []
        for s in range(steps):
            t = self.burn_in - 1 + s
            x = self.net(_joint_input(traj, inp.actions, t, cfg.history)).view(b, n, d)
            preds.append(x)
            traj = torch.cat([traj, x.unsqueeze(2)], dim=2)
        return ModelOutput(predictions=torch.stack(preds, dim=2))


class LinearPaper(_JointPaper):
    """SMG's ``LinearRegression``: one ``nn.Linear(N*5*D + 6*F, N*D)``."""

    name = "linear-paper"

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.net = nn.Linear(self.n_in, self.n_out)


class MLPPaper(_JointPaper):
    """SMG's ``MLP_baseline``: Linear-ReLU-Linear-ReLU-Linear, ``baseline_hidden`` units."""

    name = "mlp-paper"

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        h = cfg.baseline_hidden
        self.net = nn.Sequential(
            nn.Linear(self.n_in, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, self.n_out),
        )


class LSTMPaper(_FixedN):
    """SMG's ``RecurrentBaseline``: per-node MLP -> 2-layer LSTM of width N*H -> MLP,
    residual; warmed up on ``lstm_burn_in`` ground-truth frames."""

    name = "lstm-paper"

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.burn_in = cfg.lstm_burn_in
        self.smg_burn_in = cfg.smg_burn_in
        h, n = cfg.baseline_hidden, self.n_nodes
        self.fc1_1 = nn.Linear(cfg.n_dims + cfg.n_actions, h)
        self.fc1_2 = nn.Linear(h, h)
        self.rnn = nn.LSTM(n * h, n * h, cfg.lstm_layers)
        self.fc2_1 = nn.Linear(n * h, n * h)
        self.fc2_2 = nn.Linear(n * h, n * cfg.n_dims)
        self.drop = nn.Dropout(cfg.dropout)
        for m in (self.fc1_1, self.fc1_2, self.fc2_1, self.fc2_2):
            nn.init.xavier_normal_(m.weight)
            nn.init.constant_(m.bias, 0.1)

    def _steps(self, x: Tensor, a: Tensor, state: tuple[Tensor, Tensor] | None):
        """T steps whose inputs are known in advance, in one LSTM call: x [B, N, T, D],
        a [B, T, F] -> (x_next [B, N, T, D], state)."""
        b, n, t, d = x.shape
        ins = torch.cat([x, a.unsqueeze(1).expand(b, n, t, a.shape[-1])], dim=-1)
        h = torch.relu(self.fc1_1(ins))
        h = torch.relu(self.fc1_2(self.drop(h)))  # [B, N, T, H]
        h = h.permute(2, 0, 1, 3).reshape(t, b, -1)  # [T, B, N*H], node-major as SMG's
        h, state = self.rnn(h, state)
        h = self.fc2_2(torch.relu(self.fc2_1(h)))  # [T, B, N*D]
        return x + h.view(t, b, n, d).permute(1, 2, 0, 3), state

    def _step(self, x: Tensor, a: Tensor, state: tuple[Tensor, Tensor] | None):
        """x [B, N, D], a [B, F] -> (x_next [B, N, D], state)."""
        nxt, state = self._steps(x.unsqueeze(2), a.unsqueeze(1), state)
        return nxt[:, :, 0], state

    def rollout_frame_by_frame(self, inp: ModelInput, steps: int) -> Tensor:
        """The rollout one frame at a time, the truth fed as in :meth:`forward`
        ([B, N, steps, D]): what :meth:`forward`'s one-sequence burn-in equals to
        rounding (tested), and the baseline of ``scripts/bench_lstm_paper.py``."""
        bi = self.burn_in
        truth_until = bi + 1 if self.smg_burn_in else bi
        state, preds = None, []
        for t in range(bi - 1 + steps):
            x = inp.positions[:, :, t] if t < truth_until else preds[-1]
            nxt, state = self._step(x, inp.actions[:, t + 1], state)
            if t >= bi - 1:
                preds.append(nxt)
        return torch.stack(preds, dim=2)

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        bi = self.burn_in
        truth_until = bi + 1 if self.smg_burn_in else bi  # frames fed as ground truth
        if self.smg_burn_in and steps > 1 and inp.positions.shape[2] < bi + 1:
            raise ValueError(
                f"smg_burn_in feeds frame burn_in={bi} as truth: positions must hold "
                f">= {bi + 1} frames, got {inp.positions.shape[2]}"
            )
        pos, acts = inp.positions, inp.actions
        total = bi - 1 + steps
        # the steps fed with the truth run as one sequence (one LSTM call, and one weight
        # gradient in the backward pass instead of one per frame), then the rollout
        known = min(truth_until, total)
        nxt, state = self._steps(pos[:, :, :known], acts[:, 1 : known + 1], None)
        preds = list(nxt[:, :, bi - 1 :].unbind(2))
        for t in range(known, total):
            nxt1, state = self._step(preds[-1], acts[:, t + 1], state)
            preds.append(nxt1)
        return ModelOutput(predictions=torch.stack(preds, dim=2))
