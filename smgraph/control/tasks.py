"""Control tasks on a batch of hands: *reach* a pose, *track* a trajectory.

An episode has two parts. Its first ``history`` frames (50 by default, the NRI
encoder's observation window) replay a recorded babbling command (a test split's
trial: the hand moves as in the data, so a model sees a familiar history); then a
controller chooses the commands of ``frames`` more frames. Control frame k
(k = 0 .. frames) is episode frame ``history - 1 + k``; frame 0 is the state control
starts from.

Targets come from the hand's own reachable set: the task simulates the same hand
(same slots, same material) from rest under a random command, and keeps what it
reached.

- *reach*: each finger gets a random constant command ``c*`` (uniform in
  ``[low, high] x max_pull``), approached at the rate limit and held until the hand
  has settled (``settle_frames``); the settled keypoints are the target pose, the same
  for every control frame.
- *track*: each finger gets a smooth command ``c + a sin(2 pi f t + phase)`` (a slow
  sine within the limits, eased in from rest over 3 s); the keypoints it produces over
  the control frames are the reference trajectory.

Either way the generating command is kept as the open-loop reference
(:class:`~smgraph.control.openloop.OpenLoop`). The controlled nodes are the fingertips
unless ``nodes`` says otherwise (e.g. every node: the whole hand's pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smgraph.config import check_int_fields
from smgraph.control.limits import CommandLimits
from smgraph.control.objective import fingertips
from smgraph.control.plant import HandBatch, simulate_hands

__all__ = ["TASKS", "Task", "TaskConfig", "make_task"]

TASKS = ("reach", "track")


@dataclass(frozen=True)
class TaskConfig:
    """How episodes are made.

    frames: control frames per episode (>= 1). history: recorded frames before
    control starts (>= 1). low, high: range of the reach commands, fractions of
    ``max_pull``. settle_frames: frames the reach command is held from rest before its
    pose is kept. track_frequency: range (Hz) of the track sines. seed: seeds the
    random commands.
    """

    frames: int = 40
    history: int = 50
    low: float = 0.15
    high: float = 0.9
    settle_frames: int = 64
    track_frequency: tuple[float, float] = (0.08, 0.2)
    seed: int = 0

    def __post_init__(self) -> None:
        check_int_fields(self, {"frames": 1, "history": 1, "settle_frames": 1}, "TaskConfig.")
        if not 0.0 <= self.low <= self.high <= 1.0:
            raise ValueError(f"TaskConfig needs 0 <= low <= high <= 1, got {self.low}, {self.high}")
        lo, hi = self.track_frequency
        if not 0.0 < lo <= hi:
            raise ValueError(f"TaskConfig.track_frequency must be 0 < low <= high Hz, got {lo, hi}")


@dataclass
class Task:
    """E episodes of one task (see the module docstring).

    name: ``"reach"`` or ``"track"``. hands: the E hands. warmup: [E, history, F] mm,
    the recorded commands of the first frames (``warmup[:, 0]`` is 0: episodes start at
    rest). nodes: int [M] controlled nodes. targets: [E, frames + 1, M, 3] mm, the
    target of every control frame. reference: [E, frames, F] mm, the generating command
    of control frames 1 .. frames. fps: frame rate (Hz).
    """

    name: str
    hands: HandBatch
    warmup: np.ndarray
    nodes: np.ndarray
    targets: np.ndarray
    reference: np.ndarray
    fps: float = 8.0

    def __post_init__(self) -> None:
        if self.name not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {self.name!r}")
        e, f = self.hands.n_episodes, self.hands.n_fingers
        w = np.asarray(self.warmup, dtype=np.float64)
        if w.ndim != 3 or w.shape[0] != e or w.shape[2] != f or w.shape[1] < 1:
            raise ValueError(f"warmup must be [E={e}, history >= 1, F={f}] mm, got {w.shape}")
        if np.abs(w[:, 0]).max() > 1e-6:
            raise ValueError("warmup[:, 0] must be 0 mm: an episode starts at rest")
        self.warmup = w
        t = np.asarray(self.targets, dtype=np.float64)
        m = len(self.nodes)
        if t.ndim != 4 or t.shape[0] != e or t.shape[2:] != (m, 3) or t.shape[1] < 2:
            raise ValueError(f"targets must be [E={e}, frames + 1, M={m}, 3] mm, got {t.shape}")
        self.targets = t
        r = np.asarray(self.reference, dtype=np.float64)
        if r.shape != (e, t.shape[1] - 1, f):
            raise ValueError(
                f"reference must be [E={e}, {t.shape[1] - 1}, F={f}] mm, got {r.shape}"
            )
        self.reference = r

    @property
    def n_episodes(self) -> int:
        return self.hands.n_episodes

    @property
    def frames(self) -> int:
        """Control frames per episode."""
        return int(self.targets.shape[1] - 1)

    @property
    def history(self) -> int:
        return int(self.warmup.shape[1])

    def ahead(self, k: int, horizon: int) -> np.ndarray:
        """Targets of control frames k + 1 .. k + horizon, [E, horizon, M, 3] mm (the last
        target repeats past the episode's end)."""
        idx = np.minimum(np.arange(k + 1, k + 1 + horizon), self.frames)
        return self.targets[:, idx]


def _ramp_to(goal: np.ndarray, frames: int, limits: CommandLimits) -> np.ndarray:
    """Commands [E, frames, F] from 0 toward ``goal`` [E, F] at the rate limit, then held."""
    out = np.zeros((goal.shape[0], frames, goal.shape[1]))
    prev = np.zeros_like(goal)
    for k in range(1, frames):
        prev = limits.toward(goal, prev)
        out[:, k] = prev
    return out


def make_task(
    name: str,
    hands: HandBatch,
    warmup: np.ndarray,
    limits: CommandLimits | None = None,
    config: TaskConfig | None = None,
    nodes: np.ndarray | None = None,
    fps: float = 8.0,
    sim=None,
) -> Task:
    """Episodes of task ``name`` on ``hands`` after the recorded commands ``warmup``
    [E, >= history, F] mm (its first ``config.history`` frames are used); ``sim`` is the
    :class:`softsim.solver.FingerSimulator` that makes the targets (default: the
    dataset's finger)."""
    if name not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {name!r}")
    cfg = config or TaskConfig()
    limits = limits or CommandLimits()
    e, f = hands.n_episodes, hands.n_fingers
    w = np.asarray(warmup, dtype=np.float64)
    if w.ndim != 3 or w.shape[0] != e or w.shape[2] != f or w.shape[1] < cfg.history:
        raise ValueError(
            f"warmup must be [E={e}, >= history={cfg.history}, F={f}] mm, got {w.shape}"
        )
    w = w[:, : cfg.history]
    node_idx = fingertips(f) if nodes is None else np.asarray(nodes, dtype=np.int64)
    rng = np.random.default_rng([cfg.seed, TASKS.index(name)])
    t_c, hist = cfg.frames, cfg.history
    if name == "reach":
        goal = rng.uniform(cfg.low, cfg.high, (e, f)) * limits.max_pull
        cmd = _ramp_to(goal, cfg.settle_frames, limits)
        kp, _ = simulate_hands(hands, cmd, fps, sim)
        pose = kp[:, -1, node_idx]  # [E, M, 3]
        targets = np.repeat(pose[:, None], t_c + 1, axis=1)
        reference = np.repeat(goal[:, None], t_c, axis=1)
    else:
        lo, hi = cfg.track_frequency
        freq = rng.uniform(lo, hi, (e, f))
        phase = rng.uniform(0.0, 2 * math.pi, (e, f))
        mid = rng.uniform(0.4, 0.6, (e, f)) * limits.max_pull
        amp = rng.uniform(0.15, 0.3, (e, f)) * limits.max_pull
        # the sine's rate must stay within the limit
        amp = np.minimum(amp, limits.rate * fps / (2 * math.pi * freq) * 0.9)
        t = np.arange(hist + t_c) / fps
        x = np.clip(t / 3.0, 0.0, 1.0)
        ease = x * x * (3.0 - 2.0 * x)
        wave = mid[:, None] + amp[:, None] * np.sin(
            2 * math.pi * freq[:, None] * t[None, :, None] + phase[:, None]
        )
        cmd = np.clip(ease[None, :, None] * wave, 0.0, limits.max_pull)
        kp, _ = simulate_hands(hands, cmd, fps, sim)
        targets = kp[:, hist - 1 :, node_idx]
        reference = cmd[:, hist:]
    return Task(name, hands, w, node_idx, targets, reference, fps)
