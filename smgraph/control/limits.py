"""Command limits of a cable-driven hand: 0 <= command <= max_pull and a rate limit.

Commands are cable shortenings in millimetres, as in the dataset stores
(``actions``); ``command[..., f]`` is finger ``f``'s command at one frame. A plan
``[..., H, F]`` holds the commands of the next H frames after a known previous
command ``[..., F]``. :meth:`CommandLimits.project` maps any plan onto a feasible one
(it leaves a feasible plan as it is), so every planner and baseline applies the
same limits the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from softsim.cable import MAX_PULL

__all__ = ["MAX_PULL_MM", "CommandLimits"]

#: A full pull, millimetres of cable shortening (:data:`softsim.cable.MAX_PULL`).
MAX_PULL_MM = MAX_PULL * 1e3


@dataclass(frozen=True)
class CommandLimits:
    """Bounds and rate limit of the cable commands.

    max_pull: the largest command, mm (default :data:`MAX_PULL_MM`, a full pull).
    rate: the largest change of a command from one frame to the next, mm per frame
        (default 1 mm: a full pull in 13 frames, 1.6 s at 8 Hz, the pace of the
        training motions' fastest parts).
    """

    max_pull: float = MAX_PULL_MM
    rate: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_pull", "rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise TypeError(f"CommandLimits.{name} must be a finite number, got {v!r}")
            if v <= 0:
                raise ValueError(f"CommandLimits.{name} must be > 0 mm, got {v}")
        if self.max_pull > MAX_PULL_MM + 1e-9:
            raise ValueError(
                f"CommandLimits.max_pull must be at most a full pull, {MAX_PULL_MM:g} mm "
                f"(softsim.cable.MAX_PULL), got {self.max_pull}"
            )

    def project(self, plan: Tensor, previous: Tensor) -> Tensor:
        """The feasible plan nearest ``plan`` step by step: [..., H, F] with previous [..., F].

        Step h is clipped to ``[0, max_pull]`` intersected with ``previous_h +- rate``,
        where ``previous_h`` is the projected step h-1 (``previous`` for h = 0); a
        feasible plan is returned unchanged. Differentiable almost everywhere
        (the gradient of a clipped entry is zero).
        """
        if plan.ndim < 2 or plan.shape[-1] != previous.shape[-1]:
            raise ValueError(
                f"plan must be [..., H, F] with previous [..., F], got {tuple(plan.shape)} "
                f"and {tuple(previous.shape)}"
            )
        prev = previous.expand(*plan.shape[:-2], plan.shape[-1])
        steps = []
        for h in range(plan.shape[-2]):
            lo = torch.clamp(prev - self.rate, min=0.0)
            hi = torch.clamp(prev + self.rate, max=self.max_pull)
            prev = torch.minimum(torch.maximum(plan[..., h, :], lo), hi)
            steps.append(prev)
        return torch.stack(steps, dim=-2)

    def project_np(self, plan: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """:meth:`project` on NumPy arrays (float64 out)."""
        out = self.project(torch.as_tensor(plan, dtype=torch.float64), torch.as_tensor(
            previous, dtype=torch.float64))  # fmt: skip
        return out.numpy()

    def violation(self, commands: np.ndarray, previous: np.ndarray) -> float:
        """The largest violation (mm, 0 when feasible) of commands [..., T, F] after previous
        [..., F]: below 0, above ``max_pull`` or a step beyond ``rate``."""
        c = np.asarray(commands, dtype=np.float64)
        p = np.asarray(previous, dtype=np.float64)[..., None, :]
        steps = np.abs(np.diff(np.concatenate([p, c], axis=-2), axis=-2))
        return float(max(0.0, -c.min(), c.max() - self.max_pull, steps.max() - self.rate))

    def toward(self, goal: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """One frame's command from ``previous`` [..., F] toward ``goal`` [..., F], limited."""
        g = np.clip(np.asarray(goal, dtype=np.float64), 0.0, self.max_pull)
        p = np.asarray(previous, dtype=np.float64)
        return np.clip(g, p - self.rate, p + self.rate)
