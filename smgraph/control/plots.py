"""Figures of control runs: error over time, commands, and an animated episode (GIF).

- :func:`plot_error_over_time`: the controlled nodes' mean distance to their targets at
  every control frame, one line per controller (PNG).
- :func:`plot_commands`: one episode's cable commands under each controller (PNG).
- :func:`episode_gif`: one episode of one controller in 3-D, each finger drawn from its
  base through its three keypoints, the targets as crosses, beside its error curve.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import PillowWriter

from smgraph.control.episode import EpisodeResult
from smgraph.control.tasks import Task
from softsim.hand import N_PHALANGES, HandGeometry, slot_transforms

__all__ = ["episode_gif", "plot_commands", "plot_error_over_time"]


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _colors(n: int) -> list[Any]:
    """n distinct line colours: tab10 up to 10 lines, tab20 up to 20 (a hue's dark and
    light shade side by side), a continuous map beyond."""
    if n <= 10:
        return [f"C{i}" for i in range(n)]
    if n <= 20:
        cmap = plt.get_cmap("tab20")
        return [cmap(i) for i in range(n)]
    cmap = plt.get_cmap("turbo")
    return [cmap(i / (n - 1)) for i in range(n)]


def _legend(ax: plt.Axes, lines: int, fontsize: float = 7) -> None:
    """Inside the axes for a few lines, beside them for many."""
    if lines <= 6:
        ax.legend(fontsize=fontsize, loc="upper right")
    else:
        ax.legend(fontsize=fontsize, loc="upper left", bbox_to_anchor=(1.02, 1.0))


def plot_error_over_time(
    metrics: Sequence[dict[str, Any]], path: str | Path, fps: float = 8.0, title: str = ""
) -> Path:
    """Mean (line) and median (dashed) distance to target per control frame, per controller;
    ``metrics`` are :func:`smgraph.control.episode.episode_metrics` dicts."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    colors = _colors(len(metrics))
    for i, m in enumerate(metrics):
        mean = np.asarray(m["error_over_time_mean"])
        t = np.arange(mean.size) / fps
        color = colors[i]
        ax.plot(t, mean, color=color, label=m["controller"])
        ax.plot(t, m["error_over_time_median"], color=color, ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("time since control started (s)")
    ax.set_ylabel("distance to target (mm)")
    ax.grid(True, which="both", alpha=0.3)
    _legend(ax, len(metrics))
    ax.set_title(title or "controlled nodes' distance to target (mean; dashed: median)", fontsize=9)
    return _save(fig, path)


def plot_commands(
    results: Sequence[EpisodeResult], path: str | Path, episode: int = 0, fps: float = 8.0
) -> Path:
    """One panel per finger: episode ``episode``'s commands (mm) under each controller."""
    f = results[0].commands.shape[2]
    fig, axes = plt.subplots(1, f, figsize=(2.6 * f, 2.8), sharey=True, squeeze=False)
    colors = _colors(len(results))
    for j in range(f):
        ax = axes[0, j]
        for i, r in enumerate(results):
            c = r.commands[episode, r.history - 1 :, j]
            ax.plot(np.arange(c.size) / fps, c, color=colors[i], label=r.controller, lw=1)
        ax.set_title(f"finger {j}", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("cable command (mm)")
    _legend(axes[0, -1], len(results), fontsize=6)
    return _save(fig, path)


def episode_gif(
    result: EpisodeResult,
    task: Task,
    path: str | Path,
    episode: int = 0,
    geometry: HandGeometry | None = None,
    every: int = 1,
) -> int:
    """Animate control frames 0 .. frames of one episode; returns the GIF's frame count.

    Left: the hand (each finger from its base through its keypoints), the controlled
    nodes' targets as crosses (a tracked target moves); right: the mean distance to
    target so far.
    """
    geometry = geometry or task.hands.geometry
    h = result.history
    kp = result.keypoints[episode, h - 1 :]  # [T+1, N, 3]
    tgt = task.targets[episode]  # [T+1, M, 3]
    err = result.errors[episode].mean(-1)  # [T+1]
    f = task.hands.n_fingers
    _, trans = slot_transforms(task.hands.slots[episode], geometry)
    base = trans * 1e3  # [F, 3] mm
    pts = np.concatenate([kp.reshape(-1, 3), tgt.reshape(-1, 3), base])
    lo, hi = pts.min(0), pts.max(0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.1
    fig = plt.figure(figsize=(9.0, 4.2))
    ax = fig.add_axes((0.0, 0.02, 0.5, 0.9), projection="3d")
    ax2 = fig.add_axes((0.6, 0.14, 0.37, 0.74))
    for a, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid, strict=True):
        a(m - half, m + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=20, azim=-60)
    ax.tick_params(labelsize=6)
    for label, axis in (("x", ax.set_xlabel), ("y", ax.set_ylabel), ("z", ax.set_zlabel)):
        axis(f"{label} (mm)", fontsize=7, labelpad=-4)
    lines = [ax.plot([], [], [], "o-", color=f"C{j}", ms=3, lw=2)[0] for j in range(f)]
    cross = ax.plot([], [], [], "x", color="k", ms=7, mew=2, label="target")[0]
    ax.legend(fontsize=7, loc="upper left")
    t = np.arange(err.size) / task.fps
    ax2.plot(t, err, color="0.8")
    (trace,) = ax2.plot([], [], color="C3")
    ax2.set_yscale("log")
    ax2.set_xlim(0, t[-1])
    ax2.set_xlabel("time since control started (s)")
    ax2.set_ylabel("mean distance to target (mm)")
    ax2.grid(True, which="both", alpha=0.3)
    writer = PillowWriter(fps=task.fps / every)
    frames = range(0, err.size, every)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with writer.saving(fig, str(path), dpi=80):
        for k in frames:
            for j in range(f):
                nodes = kp[k, N_PHALANGES * j : N_PHALANGES * (j + 1)]
                chain = np.concatenate([base[j : j + 1], nodes])
                lines[j].set_data(chain[:, 0], chain[:, 1])
                lines[j].set_3d_properties(chain[:, 2])
            cross.set_data(tgt[k, :, 0], tgt[k, :, 1])
            cross.set_3d_properties(tgt[k, :, 2])
            trace.set_data(t[: k + 1], err[: k + 1])
            fig.suptitle(
                f"{result.controller}, {task.name}: t = {t[k]:4.2f} s, "
                f"mean distance to target {err[k]:.2f} mm",
                fontsize=9,
            )
            writer.grab_frame()
    plt.close(fig)
    return len(frames)
