"""Run a controller on a plant through a task's episodes, and score what happened.

:func:`run_episodes` resets the plant (every hand at rest), replays the task's
recorded commands for its ``history`` frames, then asks the controller for one
command per control frame, with the episodes' frames so far and the targets of
the next H frames (H = the controller's ``horizon``). Every command is checked
against the limits before it is applied (a violation is a RuntimeError: it would be
a bug). :func:`episode_metrics` summarises a run: the controlled nodes' distance to
their targets over time and at the end, the cable effort and the planning time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from smgraph.control.dynamics import History
from smgraph.control.limits import CommandLimits
from smgraph.control.plant import Plant
from smgraph.control.tasks import Task

__all__ = ["Controller", "EpisodeResult", "episode_metrics", "run_episodes"]


class Controller(Protocol):
    """Anything with ``horizon``, ``name``, ``reset()`` and ``act(history, targets)``."""

    name: str

    @property
    def horizon(self) -> int: ...

    def reset(self) -> None: ...

    def act(self, history: History, targets: np.ndarray) -> np.ndarray: ...


@dataclass
class EpisodeResult:
    """What happened in a task's E episodes under one controller.

    keypoints: [E, history + frames, N, 3] mm. commands: [E, history + frames, F] mm.
    tension: [E, history + frames, F] N. errors: [E, frames + 1, M] mm, each controlled
    node's distance to its target at control frames 0 .. frames. step_s: [frames]
    seconds each control step took (the controller's ``act`` for all E episodes).
    """

    controller: str
    task: str
    keypoints: np.ndarray
    commands: np.ndarray
    tension: np.ndarray
    errors: np.ndarray
    step_s: np.ndarray
    history: int


def run_episodes(
    plant: Plant,
    controller: Controller,
    task: Task,
    limits: CommandLimits | None = None,
    progress: Any = None,
) -> EpisodeResult:
    """Run ``controller`` on ``plant`` (freshly built for ``task.hands``) through the task."""
    limits = limits or CommandLimits()
    e, f = task.n_episodes, task.hands.n_fingers
    if plant.n_episodes != e or plant.n_fingers != f:
        raise ValueError(
            f"the plant holds {plant.n_episodes} hands of {plant.n_fingers} fingers, the task "
            f"{e} of {f}"
        )
    hist, t_c = task.history, task.frames
    total = hist + t_c
    obs = plant.reset()
    n = obs.keypoints.shape[1]
    kp = np.zeros((e, total, n, 3))
    ten = np.zeros((e, total, f))
    cmd = np.zeros((e, total, f))
    kp[:, 0], ten[:, 0] = obs.keypoints, obs.tension
    for t in range(1, hist):
        obs = plant.step(task.warmup[:, t])
        kp[:, t], ten[:, t] = obs.keypoints, obs.tension
    cmd[:, :hist] = task.warmup
    controller.reset()
    step_s = np.zeros(t_c)
    for k in range(t_c):
        t = hist - 1 + k
        history = History(kp[:, : t + 1], cmd[:, : t + 1])
        targets = task.ahead(k, controller.horizon)
        start = time.perf_counter()
        u = np.asarray(controller.act(history, targets), dtype=np.float64)
        step_s[k] = time.perf_counter() - start
        if u.shape != (e, f):
            raise RuntimeError(f"{controller.name} returned commands {u.shape}, not {(e, f)}")
        bad = limits.violation(u[:, None], cmd[:, t])
        if bad > 1e-6:
            raise RuntimeError(f"{controller.name} broke the command limits by {bad:.3g} mm")
        obs = plant.step(u)
        cmd[:, t + 1], kp[:, t + 1], ten[:, t + 1] = u, obs.keypoints, obs.tension
        if progress is not None:
            progress(k)
    nodes = task.nodes
    errors = np.linalg.norm(kp[:, hist - 1 :, nodes] - task.targets, axis=-1)
    return EpisodeResult(controller.name, task.name, kp, cmd, ten, errors, step_s, hist)


def episode_metrics(result: EpisodeResult) -> dict[str, Any]:
    """Summary of a run (mm, N, ms; over every episode and controlled node).

    ``final_error_median`` / ``_mean`` / ``_p90``: the distance at the last control frame
    (``final_errors`` [E][M]: each node's);
    ``mean_error``: the distance averaged over control frames 1 .. frames (tracking
    quality, or how fast a reach gets there); ``error_over_time_mean`` and ``_median``
    [frames + 1]: per control frame; ``effort_mm``: the mean command over the control
    frames; ``travel_mm``: the mean absolute command change per frame;
    ``tension_n``: the mean cable tension; ``step_ms_*``: controller time per step for
    the whole batch, and per episode (divided by E).
    """
    err = result.errors  # [E, T+1, M]
    h = result.history
    final = err[:, -1].reshape(-1)
    u = result.commands[:, h:]
    du = np.abs(np.diff(result.commands[:, h - 1 :], axis=1))
    e = err.shape[0]
    ms = result.step_s * 1e3
    return {
        "controller": result.controller,
        "task": result.task,
        "episodes": int(e),
        "final_error_median": float(np.median(final)),
        "final_error_mean": float(final.mean()),
        "final_error_p90": float(np.percentile(final, 90)),
        "final_errors": err[:, -1].tolist(),
        "mean_error": float(err[:, 1:].mean()),
        "initial_error_mean": float(err[:, 0].mean()),
        "error_over_time_mean": err.mean(axis=(0, 2)).tolist(),
        "error_over_time_median": np.median(
            err.transpose(1, 0, 2).reshape(err.shape[1], -1), axis=1
        ).tolist(),
        "effort_mm": float(u.mean()),
        "travel_mm": float(du.mean()),
        "tension_n": float(result.tension[:, h:].mean()),
        "step_ms_median": float(np.median(ms)),
        "step_ms_p90": float(np.percentile(ms, 90)),
        "step_ms_per_episode_median": float(np.median(ms) / e),
    }
