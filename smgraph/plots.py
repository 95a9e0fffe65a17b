"""Evaluation figures (PNG, matplotlib's non-interactive Agg backend), readable without
the code: every line is named in a legend, positions are in millimetres, and nodes carry
their hand names (``"f0 prox"``: finger 0, proximal keypoint).

- :func:`plot_trajectories`: observed, true and predicted keypoint trajectories of one
  sample, one row per node and one column per coordinate.
- :func:`plot_error_per_step`: the distance of the predicted keypoints from the true
  ones (mm) per prediction step, for the model and a reference such as the last
  position, and MSEn_k (the error relative to standing still, the summary's metric).
- :func:`plot_adjacency`: inferred and true edge types of every directed pair, with the
  same node labels on both and the wrong entries marked.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

COORDS = ("x", "y", "z")
PHALANX_NAMES = ("prox", "mid", "dist")
#: Names of the edge types, by the number of types.
EDGE_TYPE_NAMES = {
    2: ("no edge", "edge"),
    3: ("no edge", "prox -> dist", "dist -> prox"),
}
_TRUE, _PRED, _OBS = "black", "tab:red", "0.6"
_EDGE_COLOURS = ("#f2f2f2", "#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b")


def node_names(node_finger: Sequence[int], node_phalanx: Sequence[int]) -> list[str]:
    """``"f{finger} {prox|mid|dist}"`` for every node: [N] x2 -> N names."""
    finger, phalanx = np.asarray(node_finger), np.asarray(node_phalanx)
    if finger.shape != phalanx.shape or finger.ndim != 1:
        raise ValueError(
            f"node_finger and node_phalanx must both be [N], got {finger.shape} and {phalanx.shape}"
        )
    return [
        f"f{int(f)} {PHALANX_NAMES[int(p)] if 0 <= int(p) < 3 else p}"
        for f, p in zip(finger, phalanx, strict=True)
    ]


def plot_trajectories(
    history: np.ndarray,
    truth: np.ndarray,
    prediction: np.ndarray,
    path: str | Path,
    t0: int,
    nodes: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
    title: str = "",
    units: str = "mm",
    fps: float | None = None,
) -> Path:
    """One row per node, one column per coordinate: the observed burn-in, the true and the
    predicted future of one sample.

    history: [N, H, D] burn-in frames t0-H .. t0-1; truth, prediction: [N, S, D] frames
    t0 .. t0+S-1, in ``units``; nodes: the nodes to draw (default up to 4 spread over N);
    names: N node names (default ``"node i"``); fps: frames per second, for the axis label.
    """
    history, truth, prediction = (np.asarray(a) for a in (history, truth, prediction))
    if truth.shape != prediction.shape or truth.ndim != 3:
        raise ValueError(
            f"truth and prediction must both be [N, S, D], got {truth.shape} and {prediction.shape}"
        )
    n, steps, d = truth.shape
    if history.ndim != 3 or history.shape[0] != n or history.shape[2] != d:
        raise ValueError(f"history must be [N={n}, H, D={d}], got {history.shape}")
    if names is not None and len(names) != n:
        raise ValueError(f"names must hold N={n} entries, got {len(names)}")
    if nodes is None:
        nodes = sorted(set(np.linspace(0, n - 1, min(n, 4)).round().astype(int).tolist()))
    nodes = list(nodes)
    if not nodes or any(not 0 <= i < n for i in nodes):
        raise ValueError(f"nodes must be a non-empty list of indices in [0, {n}), got {nodes}")
    label = list(names) if names is not None else [f"node {i}" for i in range(n)]
    h = history.shape[1]
    # the observed line runs into the first true frame so the two join up
    t_hist = np.arange(t0 - h, t0 + 1)
    t_pred = np.arange(t0, t0 + steps)
    fig, axes = plt.subplots(
        len(nodes), d, figsize=(3.1 * d, 1.9 * len(nodes) + 1.0), sharex=True, squeeze=False
    )
    for row, node in enumerate(nodes):
        for c in range(d):
            ax = axes[row, c]
            obs = np.concatenate([history[node, :, c], truth[node, :1, c]])
            ax.plot(t_hist, obs, color=_OBS, lw=2)
            ax.plot(t_pred, truth[node, :, c], color=_TRUE, lw=1.6, marker="o", ms=2.5)
            ax.plot(t_pred, prediction[node, :, c], color=_PRED, lw=1.6, ls="--", marker="x", ms=3)
            ax.axvline(t0 - 0.5, color="0.5", lw=0.8, ls=":")
            coord = COORDS[c] if c < 3 else str(c)
            ax.set_title(f"{label[node]}: {coord}", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.25)
            if c == 0:
                ax.set_ylabel(units, fontsize=8)
    unit = f"frame ({fps:g} per second)" if fps else "frame"
    for ax in axes[-1]:
        ax.set_xlabel(unit, fontsize=8)
    handles = [
        Line2D([], [], color=_OBS, lw=2, label=f"observed ({h} burn-in frames)"),
        Line2D([], [], color=_TRUE, lw=1.6, marker="o", ms=2.5, label="true (simulated)"),
        Line2D([], [], color=_PRED, lw=1.6, ls="--", marker="x", ms=3, label="predicted"),
        Line2D([], [], color="0.5", lw=0.8, ls=":", label="first predicted frame"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title or "true vs predicted keypoint positions", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, path)


def plot_error_per_step(
    distance: Mapping[str, Sequence[float]],
    path: str | Path,
    relative: Mapping[str, Sequence[float]] | None = None,
    title: str = "",
    units: str = "mm",
) -> Path:
    """Prediction error against the step, one line per model.

    distance: per model label, the mean distance [S] between predicted and true
    keypoints at each step (in ``units``); relative: per model label, MSEn_k [S] (the
    squared error over steps 1..k divided by the squared motion over them: 1 is what the
    last position scores), drawn in a second panel with the line at 1 when given.
    """
    if not distance:
        raise ValueError("distance must name at least one model")
    panels = 2 if relative else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 3.8), squeeze=False)
    styles = ({"marker": "o", "ms": 3}, {"marker": "s", "ms": 3, "ls": "--"})

    def draw(ax: plt.Axes, curves: Mapping[str, Sequence[float]]) -> None:
        for i, (name, values) in enumerate(curves.items()):
            v = np.asarray(values, dtype=float)
            ax.plot(np.arange(1, v.size + 1), v, label=name, **styles[min(i, 1)])
        ax.set_xlabel("prediction step k (frames after the last observed one)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        ax.set_ylim(bottom=0)

    ax = axes[0, 0]
    draw(ax, distance)
    ax.set_ylabel(f"mean keypoint distance, {units}", fontsize=8)
    ax.set_title(f"distance of predicted from true keypoints ({units})", fontsize=9)
    ax.legend(fontsize=8)
    if relative:
        ax = axes[0, 1]
        draw(ax, relative)
        ax.axhline(1.0, color="tab:orange", ls="--", lw=1.2, label="last position (= 1)")
        top = max(1.1, *(float(np.max(v)) * 1.1 for v in relative.values()))
        ax.set_ylim(0, top)
        ax.set_ylabel("MSEn_k (1 = standing still)", fontsize=8)
        ax.set_title("squared error over steps 1..k / squared motion", fontsize=9)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_adjacency(
    inferred: np.ndarray,
    true: np.ndarray | None,
    path: str | Path,
    edge_types: int,
    names: Sequence[str] | None = None,
    order: Sequence[int] | None = None,
    title: str = "",
) -> Path:
    """Inferred and true edge-type matrices [N, N] side by side (``[i, j]``: the type of
    the edge from sender i to receiver j), with the same node labels on both; entries of
    the inferred matrix that differ from the true one are marked with a cross.

    names: N node names (default ``"node i"``); order: the order in which the nodes are
    drawn (e.g. sorted by finger when the stored order is shuffled; default as stored).
    """
    inferred = np.asarray(inferred)
    n = inferred.shape[0]
    if inferred.shape != (n, n):
        raise ValueError(f"inferred must be [N, N], got {inferred.shape}")
    if true is not None and np.asarray(true).shape != (n, n):
        raise ValueError(f"true must be [N={n}, N], got {np.asarray(true).shape}")
    if names is not None and len(names) != n:
        raise ValueError(f"names must hold N={n} entries, got {len(names)}")
    idx = np.arange(n) if order is None else np.asarray(order)
    if sorted(idx.tolist()) != list(range(n)):
        raise ValueError(f"order must be a permutation of 0..{n - 1}, got {list(idx)}")
    label = list(names) if names is not None else [f"node {i}" for i in range(n)]
    ticks = [label[i] for i in idx]
    inf = inferred[np.ix_(idx, idx)]
    mats = [("inferred", inf)]
    wrong = None
    if true is not None:
        tru = np.asarray(true)[np.ix_(idx, idx)]
        mats.append(("true", tru))
        off = ~np.eye(n, dtype=bool)
        wrong = (inf != tru) & off
    type_names = EDGE_TYPE_NAMES.get(edge_types, tuple(f"type {k}" for k in range(edge_types)))
    cmap = ListedColormap(_EDGE_COLOURS[:edge_types])
    size = max(3.8, 0.32 * n + 1.6)
    fig, axes = plt.subplots(1, len(mats), figsize=(size * len(mats), size + 0.9), squeeze=False)
    for ax, (name, m) in zip(axes[0], mats, strict=True):
        shown = np.where(np.eye(n, dtype=bool), np.nan, m.astype(float))
        ax.imshow(shown, cmap=cmap, vmin=-0.5, vmax=edge_types - 0.5)
        heading = f"{name} edges"
        if name == "inferred" and wrong is not None:
            heading += f" ({int(wrong.sum())} of {n * (n - 1)} wrong, marked x)"
            ys, xs = np.nonzero(wrong)
            ax.scatter(xs, ys, marker="x", color="tab:red", s=28, linewidths=1.2)
        ax.set_title(heading, fontsize=9)
        if n <= 24:
            ax.set_xticks(range(n), ticks, rotation=90, fontsize=7)
            ax.set_yticks(range(n), ticks, fontsize=7)
        ax.set_xlabel("receiver j", fontsize=8)
        ax.set_ylabel("sender i", fontsize=8)
    legend = [
        Patch(facecolor=_EDGE_COLOURS[k], edgecolor="0.5", label=type_names[k])
        for k in range(edge_types)
    ]
    if wrong is not None:
        legend.append(Line2D([], [], color="tab:red", marker="x", ls="", label="inferred != true"))
    fig.legend(handles=legend, loc="lower center", ncol=len(legend), fontsize=8, frameon=False)
    fig.suptitle(title or "edge types of every directed pair (diagonal blank)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
