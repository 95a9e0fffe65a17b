"""Baseline: one PID loop per finger on its cable, from the measured fingertip distance.

The measured quantity of finger f is the distance from its fingertip to its own
proximal keypoint, ``s_f = |tip_f - proximal_f|``: the finger curls toward the palm
when its cable is pulled, so s shrinks monotonically with the pull (about 57 mm
straight). Its setpoint is the distance from the target to the same proximal
keypoint. The error ``e_f = s_f - s*_f`` (mm; positive: pull more) drives an
incremental (velocity-form) PID,

    u_t = u_{t-1} + kp (e_t - e_{t-1}) + ki e_t + kd (e_t - 2 e_{t-1} + e_{t-2}),

then limited to the command bounds and rate. The incremental form starts without a
bump from whatever command the hand holds and does not wind up at a limit (it
builds on the command actually applied). It needs no model and no knowledge of
the material; its gains are tuned once on hands of the training materials
(:func:`tune_pid`: a grid of gains side by side on the same episodes, keeping the set
with the lowest median final error).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from smgraph.control.dynamics import History
from smgraph.control.limits import CommandLimits
from smgraph.control.objective import Objective, check_targets, fingertips
from smgraph.control.plant import HandBatch, Plant
from smgraph.control.tasks import Task

__all__ = ["DEFAULT_GRID", "PID", "PIDGains", "tune_pid"]


@dataclass(frozen=True)
class PIDGains:
    """PID gains, mm of cable per mm of tip-distance error (ki per frame, kd x frame)."""

    kp: float = 0.3
    ki: float = 0.1
    kd: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"PIDGains.{name} must be a finite number >= 0, got {v!r}")


class PID:
    """Per-finger PID on the cables (see the module docstring)."""

    horizon = 1

    def __init__(
        self,
        n_fingers: int,
        gains: PIDGains | Sequence[PIDGains] | None = None,
        limits: CommandLimits | None = None,
        name: str = "pid",
    ) -> None:
        """``gains``: one set for every episode, or one per episode (e.g. to compare
        gains side by side in one batch)."""
        self.gains = gains or PIDGains()
        many = not isinstance(self.gains, PIDGains)
        per = list(self.gains) if many else [self.gains]  # type: ignore[arg-type]
        self._k = np.array([[g.kp, g.ki, g.kd] for g in per])[:, :, None]  # [E or 1, 3, 1]
        self.limits = limits or CommandLimits()
        self.objective = Objective(fingertips(n_fingers), n_fingers)
        self.n_fingers = n_fingers
        self.name = name
        self.reset()

    def reset(self) -> None:
        self._e1: np.ndarray | None = None
        self._e2: np.ndarray | None = None

    def error(self, positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """e [E, F] mm from the latest frame [E, N, 3] and the tip targets [E, F, 3]."""
        f = self.n_fingers
        tips = positions[:, fingertips(f)]
        prox = positions[:, fingertips(f) - 2]
        s = np.linalg.norm(tips - prox, axis=-1)
        s_star = np.linalg.norm(targets - prox, axis=-1)
        return s - s_star

    def act(self, history: History, targets: np.ndarray) -> np.ndarray:
        """The next command [E, F] mm; targets [E, H, F, 3] (the fingertips' targets for
        the next H >= 1 frames; the loop uses the next frame's)."""
        if history.n_fingers != self.n_fingers or history.n_nodes != 3 * self.n_fingers:
            raise ValueError(
                f"the PID was set up for {self.n_fingers} fingers; the history has "
                f"{history.n_fingers} command channels and {history.n_nodes} nodes"
            )
        t = np.asarray(targets)
        latest = history.positions[:, -1].astype(np.float64)
        t = check_targets(t, latest, self.objective, t.shape[1] if t.ndim == 4 else 1)
        e = self.error(latest, t[:, 0])
        if self._k.shape[0] not in (1, e.shape[0]):
            raise ValueError(f"{self._k.shape[0]} gain sets for {e.shape[0]} episodes")
        kp, ki, kd = self._k[:, 0], self._k[:, 1], self._k[:, 2]
        e1 = e if self._e1 is None else self._e1
        e2 = e1 if self._e2 is None else self._e2
        du = kp * (e - e1) + ki * e + kd * (e - 2 * e1 + e2)
        previous = history.commands[:, -1].astype(np.float64)
        u = self.limits.toward(previous + du, previous)
        self._e2, self._e1 = e1, e
        return u


#: The gains :func:`tune_pid` tries by default: kp x ki, kd = 0.
DEFAULT_GRID: tuple[PIDGains, ...] = tuple(
    PIDGains(kp, ki, 0.0) for kp in (0.0, 0.1, 0.3, 0.6) for ki in (0.1, 0.25, 0.5, 1.0)
)


def tune_pid(
    make_plant: Callable[[HandBatch], Plant],
    task: Task,
    grid: Sequence[PIDGains] = DEFAULT_GRID,
    limits: CommandLimits | None = None,
) -> tuple[PIDGains, list[dict[str, float]]]:
    """The gains of ``grid`` with the lowest median final error on ``task``'s episodes.

    All G gain sets run side by side in one batch of G x E hands (``make_plant`` builds
    the plant for a :class:`HandBatch`). Returns the best gains and every set's
    ``{"kp", "ki", "kd", "final_error_median", "mean_error"}``.
    """
    from smgraph.control.episode import run_episodes

    grid = list(grid)
    if not grid:
        raise ValueError("tune_pid needs at least one set of gains")
    g, e = len(grid), task.n_episodes
    idx = np.tile(np.arange(e), g)
    big = Task(
        task.name,
        task.hands.take(idx),
        task.warmup[idx],
        task.nodes,
        task.targets[idx],
        task.reference[idx],
        task.fps,
    )
    pid = PID(task.hands.n_fingers, [gains for gains in grid for _ in range(e)], limits)
    res = run_episodes(make_plant(big.hands), pid, big, limits)
    rows = []
    for i, gains in enumerate(grid):
        err = res.errors[i * e : (i + 1) * e]
        rows.append({
            "kp": gains.kp, "ki": gains.ki, "kd": gains.kd,
            "final_error_median": float(np.median(err[:, -1])),
            "mean_error": float(err[:, 1:].mean()),
        })  # fmt: skip
    best = min(range(g), key=lambda i: (rows[i]["final_error_median"], rows[i]["mean_error"]))
    return grid[best], rows
