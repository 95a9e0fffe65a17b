"""A toy linear hand for the control tests: known dynamics, known optimal commands.

Finger f has one internal state s_f (mm of bend) with first-order dynamics
``s_{t+1} = a s_t + (1 - a) b u_{t+1}``; its node j sits at ``base[f, j] + s_f d[f, j]``
(the proximal node barely moves, the tip most). :class:`ToyDynamics` is the same map
as a differentiable model (its gain ``b`` may differ from the plant's), and
:func:`optimal_plan` the exact minimiser of the tracking cost (no effort, no
smoothness term, limits inactive) by least squares.
"""

from __future__ import annotations

import numpy as np
import torch

from smgraph.control.dynamics import History
from smgraph.control.plant import Observation

FINGER_SPAN = (0.0, 28.0, 57.0)


def geometry(n_fingers: int) -> tuple[np.ndarray, np.ndarray]:
    """base [F, 3, 3] and directions d [F, 3, 3]: per mm of s the tip moves 1 mm inward
    and 0.8 mm up."""
    ang = 2 * np.pi * np.arange(n_fingers) / max(n_fingers, 1)
    radial = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)  # [F, 3]
    base = np.stack([31.0 * radial - np.array([0, 0, 31.0 + span]) for span in FINGER_SPAN], axis=1)
    # inward and up: the tip curls toward the palm, nearer the proximal node
    move = -radial + np.array([0.0, 0.0, 0.8])
    return base, move[:, None, :] * np.array([0.05, 0.5, 1.0])[None, :, None]


class ToyPlant:
    """E toy hands of F fingers (see the module docstring)."""

    def __init__(self, n_episodes: int, n_fingers: int, a: float = 0.6, b: float = 3.0):
        self._e, self._f, self.a, self.b = n_episodes, n_fingers, a, b
        self.base, self.d = geometry(n_fingers)
        self.s = np.zeros((n_episodes, n_fingers))

    @property
    def n_episodes(self) -> int:
        return self._e

    @property
    def n_fingers(self) -> int:
        return self._f

    def keypoints(self, s: np.ndarray) -> np.ndarray:
        kp = self.base[None] + s[..., None, None] * self.d[None]  # [E, F, 3, 3]
        return kp.reshape(s.shape[0], -1, 3)

    def _obs(self) -> Observation:
        return Observation(self.keypoints(self.s), self.s * 0.1)

    def reset(self) -> Observation:
        self.s = np.zeros((self._e, self._f))
        return self._obs()

    def step(self, commands: np.ndarray) -> Observation:
        self.s = self.a * self.s + (1 - self.a) * self.b * np.asarray(commands)
        return self._obs()

    def fork(self, copies: int) -> ToyPlant:
        out = ToyPlant(self._e * copies, self._f, self.a, self.b)
        out.s = np.repeat(self.s, copies, axis=0)
        return out


class ToyDynamics:
    """The toy map as a differentiable :class:`~smgraph.control.dynamics.Dynamics`."""

    differentiable = True

    def __init__(self, n_fingers: int, a: float = 0.6, b: float = 3.0, history_frames: int = 2):
        self.n_fingers, self.a, self.b = n_fingers, a, b
        self.history_frames = history_frames
        base, d = geometry(n_fingers)
        self.base, self.d = torch.as_tensor(base), torch.as_tensor(d)

    def prepare(self, history: History) -> torch.Tensor:
        tip = history.positions[:, -1, 2::3]  # [E, F, 3]
        disp = tip - self.base[:, 2].numpy()
        d = self.d[:, 2].numpy()
        return torch.as_tensor((disp * d).sum(-1) / (d * d).sum(-1))  # s [E, F]

    def rollout(self, s0: torch.Tensor, plans: torch.Tensor) -> torch.Tensor:
        e, k, h, f = plans.shape
        s = s0[:, None].expand(e, k, f).to(plans.dtype)
        out = []
        for i in range(h):
            s = self.a * s + (1 - self.a) * self.b * plans[:, :, i]
            out.append(s)
        st = torch.stack(out, dim=2)  # [E, K, H, F]
        kp = self.base + st[..., None, None] * self.d  # [E, K, H, F, 3, 3]
        return kp.reshape(e, k, h, f * 3, 3)


def optimal_plan(s0: np.ndarray, s_target: np.ndarray, h: int, a: float, b: float) -> np.ndarray:
    """Commands [E, H, F] minimising sum_h (s_h - s*)^2 from s0 [E, F] (unconstrained)."""
    # s_h = a^h s0 + sum_{i <= h} a^(h - i) (1 - a) b u_i: lower-triangular in u
    m = np.array([[a ** (i - j) * (1 - a) * b if j <= i else 0.0 for j in range(h)]
                  for i in range(h)])  # fmt: skip
    free = np.array([a ** (i + 1) for i in range(h)])
    rhs = s_target[:, None, :] - free[None, :, None] * s0[:, None, :]  # [E, H, F]
    return np.einsum("ij,ejf->eif", np.linalg.inv(m), rhs)
