"""Evaluation figures (PNG, matplotlib's non-interactive Agg backend).

- :func:`plot_trajectories`: predicted vs. true keypoint trajectories of one sample.
- :func:`plot_error_per_step`: MSE against the prediction step.
- :func:`plot_adjacency`: inferred vs. true adjacency (edge type of every i -> j).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

COORDS = ("x", "y", "z")


def plot_trajectories(
    history: np.ndarray,
    truth: np.ndarray,
    prediction: np.ndarray,
    path: str | Path,
    t0: int,
    nodes: Sequence[int] | None = None,
    title: str = "",
) -> Path:
    """One panel per coordinate: observed history, true and predicted future of some nodes.

    history: [N, H, D] burn-in frames (t0-H .. t0-1); truth, prediction: [N, S, D]
    frames t0 .. t0+S-1; nodes: which nodes to draw (default: up to 4 spread over N).
    """
    history, truth, prediction = (np.asarray(a) for a in (history, truth, prediction))
    if truth.shape != prediction.shape or truth.ndim != 3:
        raise ValueError(
            f"truth and prediction must both be [N, S, D], got {truth.shape} and {prediction.shape}"
        )
    n, steps, d = truth.shape
    if nodes is None:
        nodes = sorted(set(np.linspace(0, n - 1, min(n, 4)).round().astype(int).tolist()))
    h = history.shape[1]
    t_hist = np.arange(t0 - h, t0)
    t_pred = np.arange(t0, t0 + steps)
    fig, axes = plt.subplots(d, 1, figsize=(7, 2.2 * d), sharex=True, squeeze=False)
    colors = plt.get_cmap("tab10")
    for c in range(d):
        ax = axes[c, 0]
        for k, node in enumerate(nodes):
            col = colors(k % 10)
            ax.plot(t_hist, history[node, :, c], color=col, lw=1, alpha=0.6)
            ax.plot(t_pred, truth[node, :, c], color=col, lw=1.5, label=f"node {node} true")
            ax.plot(t_pred, prediction[node, :, c], color=col, lw=1.5, ls="--", label="predicted")
        ax.axvline(t0 - 0.5, color="0.5", lw=0.8, ls=":")
        ax.set_ylabel(f"{COORDS[c] if c < 3 else c} (normalised)")
    axes[-1, 0].set_xlabel("frame")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[0, 0].legend(handles[:4], labels[:4], fontsize=7, loc="best")
    fig.suptitle(title or "true (solid) vs predicted (dashed) keypoints")
    fig.tight_layout()
    return _save(fig, path)


def plot_error_per_step(
    mse_per_step: Sequence[float], path: str | Path, label: str = "", cumulative: bool = True
) -> Path:
    """MSE of each prediction step (and, if ``cumulative``, MSE_k = mean of steps 1..k)."""
    err = np.asarray(mse_per_step, dtype=float)
    k = np.arange(1, err.size + 1)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(k, err, marker="o", ms=3, label=f"{label} per step".strip())
    if cumulative:
        ax.plot(k, np.cumsum(err) / k, ls="--", label=f"{label} MSE_k".strip())
    ax.set_xlabel("prediction step k")
    ax.set_ylabel("MSE (normalised units)")
    ax.set_yscale("log" if np.all(err > 0) else "linear")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_adjacency(
    inferred: np.ndarray, true: np.ndarray | None, path: str | Path, edge_types: int
) -> Path:
    """Side-by-side edge-type matrices [N, N] (``[i, j]`` is the type of edge i -> j)."""
    mats = [("inferred", np.asarray(inferred))]
    if true is not None:
        mats.append(("true", np.asarray(true)))
    fig, axes = plt.subplots(1, len(mats), figsize=(3.6 * len(mats), 3.4), squeeze=False)
    cmap = plt.get_cmap("viridis", edge_types)
    for ax, (name, m) in zip(axes[0], mats, strict=True):
        im = ax.imshow(m, cmap=cmap, vmin=-0.5, vmax=edge_types - 0.5)
        ax.set_title(f"{name} edges")
        n = m.shape[0]
        ticks = range(n) if n <= 16 else range(0, n, max(1, n // 8))
        ax.set_xticks(list(ticks))
        ax.set_yticks(list(ticks))
        ax.tick_params(labelsize=7)
        ax.set_xlabel("receiver j")
        ax.set_ylabel("sender i")
    fig.colorbar(im, ax=axes[0].tolist(), ticks=range(edge_types), shrink=0.8, label="edge type")
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
