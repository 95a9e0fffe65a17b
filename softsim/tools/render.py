"""Pictures of simulated fingers and hands: shaded surfaces, keypoints, cables.

Library:

- :func:`embedded_points` evaluates barycentrically embedded points (keypoints,
  cable points) on deformed vertices.
- :func:`render_frame` draws one frame of one or more fingers (surfaces shaded
  with a Lambert light on a :class:`~mpl_toolkits.mplot3d.art3d.Poly3DCollection`,
  keypoints as dots, the cable as a polyline) and returns the figure.
- :func:`render_trial` writes an animated GIF of a trial with
  :class:`matplotlib.animation.PillowWriter`.
- :func:`plot_keypoint_trajectories` plots node coordinates (and cable signals)
  over time.

Command line (simulates a short trial with :mod:`softsim.solver`, then draws it)::

    python -m softsim.tools.render --out docs/img --frames 24

writes ``finger_frame.png``, ``finger_trial.gif``, ``hand_frame.png``,
``hand_trial.gif`` and ``hand_keypoints.png``. Positions are drawn in
millimetres.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from softsim.device import add_device_argument, warp_device
from softsim.hand import (
    N_PHALANGES,
    PHALANX_NAMES,
    HandGeometry,
    place_fingers,
    slot_transforms,
)

__all__ = [
    "RenderStyle",
    "embedded_points",
    "hand_trial_signals",
    "plot_keypoint_trajectories",
    "render_frame",
    "render_trial",
    "scene_limits",
    "shade_triangles",
]

MM = 1000.0  # metres -> millimetres for display


@dataclass(frozen=True)
class RenderStyle:
    """How pictures look.

    Attributes:
        elev, azim: camera elevation and azimuth, degrees.
        size: figure width and height, inches (> 0).
        dpi: dots per inch (>= 20).
        finger_colors: surface colour of each finger, cycled.
        keypoint_colors: dot colour of proximal, middle, distal keypoints.
        cable_color: colour of the cable polyline.
        light: direction the light comes from (need not be unit length).
        ambient: the unlit share of the surface brightness, in [0, 1].
    """

    elev: float = 18.0
    azim: float = -62.0
    size: tuple[float, float] = (4.8, 4.8)
    dpi: int = 90
    finger_colors: tuple[str, ...] = ("#e3a96f", "#8fb8de", "#9bd19b", "#d99bd9", "#e6d27a")
    keypoint_colors: tuple[str, str, str] = ("#1f4e9c", "#c0392b", "#111111")
    cable_color: str = "#2c7a2c"
    light: tuple[float, float, float] = (0.4, -0.8, 0.6)
    ambient: float = 0.35

    def __post_init__(self) -> None:
        if len(self.size) != 2 or min(self.size) <= 0:
            raise ValueError(f"size must be (width, height) in inches > 0, got {self.size}")
        if self.dpi < 20:
            raise ValueError(f"dpi must be >= 20, got {self.dpi}")
        if not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {self.ambient}")
        if not self.finger_colors:
            raise ValueError("finger_colors must name at least one colour")
        if len(self.keypoint_colors) != N_PHALANGES:
            raise ValueError(f"keypoint_colors must name 3 colours, got {self.keypoint_colors}")
        if float(np.linalg.norm(self.light)) == 0.0:
            raise ValueError("light must be a non-zero direction")


def embedded_points(
    vertices: np.ndarray, tets: np.ndarray, point_tets: np.ndarray, point_bary: np.ndarray
) -> np.ndarray:
    """Positions of points embedded barycentrically in tetrahedra.

    Args:
        vertices: float [..., V, 3] (any leading dims, e.g. [B, T, V, 3]).
        tets: int [E, 4] vertex indices.
        point_tets: int [P] tetrahedron of each point.
        point_bary: float [P, 4] barycentric weights.

    Returns:
        float [..., P, 3].
    """
    v = np.asarray(vertices)
    if v.ndim < 2 or v.shape[-1] != 3:
        raise ValueError(f"vertices must have shape [..., V, 3], got {v.shape}")
    tets = np.asarray(tets)
    point_tets = np.asarray(point_tets).reshape(-1)
    point_bary = np.asarray(point_bary, dtype=np.float64).reshape(-1, 4)
    if point_bary.shape[0] != point_tets.shape[0]:
        raise ValueError(
            f"point_bary has {point_bary.shape[0]} rows but point_tets has {point_tets.shape[0]}"
        )
    corners = tets[point_tets]  # [P, 4]
    gathered = v[..., corners, :]  # [..., P, 4, 3]
    return np.einsum("...pkc,pk->...pc", gathered, point_bary).astype(v.dtype, copy=False)


def shade_triangles(
    tri_xyz: np.ndarray, color: str, light: Sequence[float], ambient: float = 0.35
) -> np.ndarray:
    """Lambert-shaded RGBA colours of triangles, two-sided.

    Args:
        tri_xyz: float [K, 3, 3] triangle corners.
        color: base colour (any matplotlib colour).
        light: direction the light comes from, [3].
        ambient: unlit share of the brightness in [0, 1].

    Returns:
        float64 [K, 4] RGBA in [0, 1].
    """
    tri = np.asarray(tri_xyz, dtype=np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=-1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    direction = np.asarray(light, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    lambert = np.abs(normal @ direction)  # two-sided: triangle winding does not matter
    brightness = ambient + (1.0 - ambient) * lambert
    rgba = np.ones((tri.shape[0], 4))
    rgba[:, :3] = np.clip(np.asarray(to_rgb(color))[None, :] * brightness[:, None], 0.0, 1.0)
    return rgba


def scene_limits(*point_sets: np.ndarray | None, margin: float = 0.08) -> np.ndarray:
    """Cubic axis limits [3, 2] enclosing every point of every set (any shape [..., 3])."""
    pts = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in point_sets if p is not None]
    if not pts:
        raise ValueError("scene_limits needs at least one point set")
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * float((hi - lo).max()) * (1.0 + margin)
    half = max(half, 1e-9)
    return np.stack([centre - half, centre + half], axis=-1)


def _check_scene(vertices, triangles, keypoints, cable, time_dims: int):
    """Validate a scene: vertices [F, (T,) V, 3] etc. Returns arrays in float64."""
    lead = "[F, T, V, 3]" if time_dims else "[F, V, 3]"
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 3 + time_dims or v.shape[-1] != 3:
        raise ValueError(f"vertices must have shape {lead}, got {v.shape}")
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise ValueError(f"triangles must be int [K, 3], got {tri.dtype} {tri.shape}")
    if tri.size and (tri.min() < 0 or tri.max() >= v.shape[-2]):
        raise ValueError(f"triangles index vertices outside [0, {v.shape[-2] - 1}]")
    out = [v, tri]
    for name, arr, inner in (("keypoints", keypoints, N_PHALANGES), ("cable", cable, None)):
        if arr is None:
            out.append(None)
            continue
        a = np.asarray(arr, dtype=np.float64)
        want = v.shape[: 1 + time_dims]
        if a.ndim != 3 + time_dims or a.shape[-1] != 3 or a.shape[: 1 + time_dims] != want:
            raise ValueError(f"{name} must have shape {(*want, '*', 3)}, got {a.shape}")
        if inner is not None and a.shape[-2] != inner:
            raise ValueError(f"{name} must hold 3 points per finger, got {a.shape[-2]}")
        out.append(a)
    return out


class _Scene:
    """The artists of one axes, updated in place frame after frame.

    All fingers' triangles share one collection so that mplot3d depth-sorts them
    together; the cable and the keypoints are drawn over the surfaces (the axes'
    computed z-order is off) because they lie inside the finger.
    """

    def __init__(self, ax, n_fingers: int, triangles: np.ndarray, style: RenderStyle):
        self.ax, self.triangles, self.style = ax, triangles, style
        self.colors = [style.finger_colors[f % len(style.finger_colors)] for f in range(n_fingers)]
        ax.computed_zorder = False
        self.poly = Poly3DCollection(
            np.zeros((n_fingers * len(triangles), 3, 3)), linewidths=0.0, zorder=1
        )
        self.poly.set_edgecolor("none")
        ax.add_collection3d(self.poly)
        self.cables: list = []
        self.dots: list = []

    def update(self, vertices_mm, keypoints_mm, cable_mm) -> None:
        tri_xyz = vertices_mm[:, self.triangles]  # [F, K, 3, 3]
        shades = [
            shade_triangles(tri_xyz[f], color, self.style.light, self.style.ambient)
            for f, color in enumerate(self.colors)
        ]
        self.poly.set_verts(tri_xyz.reshape(-1, 3, 3))
        self.poly.set_facecolor(np.concatenate(shades))
        if cable_mm is not None:
            if not self.cables:
                for c in cable_mm:
                    (line,) = self.ax.plot(*c.T, color=self.style.cable_color, lw=1.4, zorder=5)
                    self.cables.append(line)
            for line, c in zip(self.cables, cable_mm, strict=True):
                line.set_data_3d(c[:, 0], c[:, 1], c[:, 2])
        if keypoints_mm is not None:
            if not self.dots:
                for p in range(N_PHALANGES):
                    pts = keypoints_mm[:, p]
                    dots = self.ax.scatter(
                        pts[:, 0],
                        pts[:, 1],
                        pts[:, 2],
                        s=20,
                        color=self.style.keypoint_colors[p],
                        depthshade=False,
                        label=PHALANX_NAMES[p],
                        zorder=6,
                    )
                    self.dots.append(dots)
            for p, dots in enumerate(self.dots):
                pts = keypoints_mm[:, p]
                dots._offsets3d = (pts[:, 0], pts[:, 1], pts[:, 2])


def _new_axes(style: RenderStyle, limits_mm: np.ndarray, title: str | None):
    fig = Figure(figsize=style.size, dpi=style.dpi)  # no pyplot: no global state, any backend
    ax = fig.add_subplot(projection="3d")
    ax.set_xlim(*limits_mm[0])
    ax.set_ylim(*limits_mm[1])
    ax.set_zlim(*limits_mm[2])
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.view_init(elev=style.elev, azim=style.azim)
    ax.set_xlabel("x (mm)", labelpad=-6, fontsize=8)
    ax.set_ylabel("y (mm)", labelpad=-6, fontsize=8)
    ax.set_zlabel("z (mm)", labelpad=-6, fontsize=8)
    ax.tick_params(labelsize=6, pad=-2)
    if title:
        ax.set_title(title, fontsize=9)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.95)
    return fig, ax


def render_frame(
    vertices: np.ndarray,
    triangles: np.ndarray,
    keypoints: np.ndarray | None = None,
    cable: np.ndarray | None = None,
    *,
    limits: np.ndarray | None = None,
    title: str | None = None,
    style: RenderStyle | None = None,
) -> Figure:
    """Draw one frame of F fingers.

    Args:
        vertices: float [F, V, 3] deformed vertices, metres (finger or hand frame).
        triangles: int [K, 3] surface triangles (shared by all fingers).
        keypoints: float [F, 3, 3] keypoints (proximal, middle, distal), metres, or None.
        cable: float [F, C, 3] cable points in routing order, metres, or None.
        limits: axis limits [3, 2] in metres (default: fit this frame).
        title: figure title.
        style: :class:`RenderStyle`.

    Returns:
        A :class:`matplotlib.figure.Figure` not managed by pyplot (save it with
        ``fig.savefig(path)``; it is freed when no longer referenced).
    """
    style = RenderStyle() if style is None else style
    v, tri, kp, cb = _check_scene(vertices, triangles, keypoints, cable, time_dims=0)
    lim = scene_limits(v, kp, cb) if limits is None else np.asarray(limits, dtype=np.float64)
    fig, ax = _new_axes(style, lim * MM, title)
    scene = _Scene(ax, v.shape[0], tri, style)
    scene.update(v * MM, None if kp is None else kp * MM, None if cb is None else cb * MM)
    return fig


def render_trial(
    path: str | Path,
    vertices: np.ndarray,
    triangles: np.ndarray,
    keypoints: np.ndarray | None = None,
    cable: np.ndarray | None = None,
    *,
    fps: float = 8.0,
    every: int = 1,
    title: str | None = None,
    style: RenderStyle | None = None,
) -> int:
    """Write an animated GIF of a trial of F fingers (fixed camera and limits).

    Args:
        path: output ``.gif`` file.
        vertices: float [F, T, V, 3], metres.
        triangles: int [K, 3].
        keypoints: float [F, T, 3, 3] or None.
        cable: float [F, T, C, 3] or None.
        fps: frame rate of the trial, Hz; the GIF plays in real time.
        every: draw every ``every``-th frame (>= 1).
        title: title prefix; the time in seconds is appended.
        style: :class:`RenderStyle`.

    Returns:
        The number of GIF frames written.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    style = RenderStyle() if style is None else style
    v, tri, kp, cb = _check_scene(vertices, triangles, keypoints, cable, time_dims=1)
    lim = scene_limits(v, kp, cb)
    fig, ax = _new_axes(style, lim * MM, title)
    scene = _Scene(ax, v.shape[0], tri, style)
    frames = range(0, v.shape[1], every)
    writer = PillowWriter(fps=fps / every)
    with writer.saving(fig, str(path), dpi=style.dpi):
        for t in frames:
            scene.update(
                v[:, t] * MM,
                None if kp is None else kp[:, t] * MM,
                None if cb is None else cb[:, t] * MM,
            )
            if title:
                ax.set_title(f"{title}  t = {t / fps:5.2f} s", fontsize=9)
            writer.grab_frame()
    return len(frames)


def plot_keypoint_trajectories(
    nodes: np.ndarray,
    fps: float = 8.0,
    actions: np.ndarray | None = None,
    *,
    title: str | None = None,
    style: RenderStyle | None = None,
) -> Figure:
    """Node coordinates over time, one panel per axis (and the cable signals).

    Args:
        nodes: float [T, N, 3] positions, metres, node = 3 * finger + phalanx.
        fps: frame rate, Hz.
        actions: float [T, F] cable shortening, metres, or None.
        title: figure title.
        style: :class:`RenderStyle` (colours: finger colour, line style per phalanx).

    Returns:
        The matplotlib figure.
    """
    style = RenderStyle() if style is None else style
    x = np.asarray(nodes, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 3 or x.shape[1] % N_PHALANGES:
        raise ValueError(f"nodes must have shape [T, N, 3] with N a multiple of 3, got {x.shape}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    n_fingers = x.shape[1] // N_PHALANGES
    if actions is not None:
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (x.shape[0], n_fingers):
            raise ValueError(
                f"actions must have shape [T, F] = {(x.shape[0], n_fingers)}, got {actions.shape}"
            )
    t = np.arange(x.shape[0]) / fps
    panels = 3 + (actions is not None)
    fig = Figure(figsize=(6.4, 1.6 * panels + 0.6), dpi=style.dpi)
    axes = fig.subplots(panels, 1, sharex=True)
    dashes = ("-", "--", ":")
    for n in range(x.shape[1]):
        f, p = divmod(n, N_PHALANGES)
        color = style.finger_colors[f % len(style.finger_colors)]
        for a in range(3):
            label = f"finger {f} {PHALANX_NAMES[p]}" if a == 0 else None
            axes[a].plot(t, x[:, n, a] * MM, dashes[p], color=color, lw=1.3, label=label)
    for a, name in enumerate("xyz"):
        axes[a].set_ylabel(f"{name} (mm)", fontsize=8)
    if actions is not None:
        for f in range(n_fingers):
            color = style.finger_colors[f % len(style.finger_colors)]
            axes[3].plot(t, actions[:, f] * MM, color=color, lw=1.3)
        axes[3].set_ylabel("cable (mm)", fontsize=8)
    axes[-1].set_xlabel("time (s)", fontsize=8)
    for ax in axes:
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    # Two short legends instead of one entry per node: colour = finger, dashes = phalanx.
    handles = [
        Line2D([], [], color=style.finger_colors[f % len(style.finger_colors)], lw=2)
        for f in range(n_fingers)
    ] + [Line2D([], [], color="0.3", ls=dashes[p], lw=1.3) for p in range(N_PHALANGES)]
    labels = [f"finger {f}" for f in range(n_fingers)] + list(PHALANX_NAMES)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 1.0))
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7, frameon=False)
    return fig


def hand_trial_signals(
    n_fingers: int, n_frames: int, fps: float, period: float, max_pull: float
) -> np.ndarray:
    """Cable shortening of a demonstration trial, metres, float64 [F, T].

    Finger ``f`` closes and opens with period ``period / (1 + 0.35 f)`` seconds:
    ``max_pull * sin(pi t / period_f) ** 2``, so every finger starts at rest and
    finger 0 reaches the full pull at ``period / 2``.
    """
    if n_fingers < 1:
        raise ValueError(f"n_fingers must be >= 1, got {n_fingers}")
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    for name, value in (("fps", fps), ("period", period), ("max_pull", max_pull)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value}")
    t = np.arange(n_frames) / fps
    periods = period / (1.0 + 0.35 * np.arange(n_fingers))
    return max_pull * np.sin(np.pi * t[None, :] / periods[:, None]) ** 2


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.tools.render --help``)."""
    p = argparse.ArgumentParser(
        prog="python -m softsim.tools.render",
        description="Simulate a short trial and draw a finger and a hand (PNG, GIF).",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--frames", type=int, default=24, help="frames of the trial (>= 2)")
    p.add_argument("--fps", type=float, default=8.0, help="frame rate, Hz")
    p.add_argument("--youngs", type=float, default=6e5, help="Young's modulus, Pa")
    p.add_argument("--poisson", type=float, default=0.45, help="Poisson ratio")
    p.add_argument("--slots", default="0,3,6,9", help="hand slots, comma-separated")
    p.add_argument(
        "--max-pull", type=float, default=None, help="full pull, metres (softsim.cable.MAX_PULL)"
    )
    p.add_argument(
        "--period",
        type=float,
        default=None,
        help="close-open period of finger 0, s (default: trial)",
    )
    p.add_argument("--resolution", type=int, default=None, help="finger mesh resolution")
    p.add_argument("--every", type=int, default=1, help="draw every n-th frame in the GIFs")
    p.add_argument("--dpi", type=int, default=RenderStyle.dpi, help="dots per inch")
    add_device_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.frames < 2:
        parser.error(f"--frames must be >= 2, got {args.frames}")
    if args.every < 1:
        parser.error(f"--every must be >= 1, got {args.every}")
    geometry = HandGeometry()
    try:
        slots = _ints(args.slots)
        if not slots:
            raise ValueError("--slots needs at least one slot")
        slot_transforms(slots, geometry)  # validate before simulating
        style = RenderStyle(dpi=args.dpi)
    except (TypeError, ValueError) as err:
        parser.error(str(err))

    from softsim.cable import MAX_PULL
    from softsim.mesh import FingerGeometry, finger_mesh
    from softsim.solver import FingerSimulator, SimConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pull = MAX_PULL if args.max_pull is None else args.max_pull
    period = args.period if args.period is not None else args.frames / args.fps
    cable = hand_trial_signals(len(slots), args.frames, args.fps, period, pull)
    mesh_kwargs = {} if args.resolution is None else {"resolution": args.resolution}
    mesh = finger_mesh(FingerGeometry(), **mesh_kwargs)
    sim = FingerSimulator(mesh, SimConfig(), device=warp_device(args.device))
    start = time.perf_counter()
    res = sim.run(
        np.full(len(slots), args.youngs),
        np.full(len(slots), args.poisson),
        cable,
        fps=args.fps,
        record_vertices=True,
    )
    sim_s = time.perf_counter() - start
    verts = np.asarray(res.vertices, dtype=np.float64)  # [F, T, V, 3] finger frames
    kp = np.asarray(res.keypoints, dtype=np.float64)  # [F, T, 3, 3]
    cab = embedded_points(verts, mesh.tets, mesh.cable_tets, mesh.cable_bary)  # [F, T, C, 3]
    exit_point = getattr(mesh, "cable_exit", None)  # fixed point where the cable leaves the base
    if exit_point is not None:
        fixed = np.broadcast_to(np.asarray(exit_point, dtype=np.float64), (*cab.shape[:2], 1, 3))
        cab = np.concatenate([fixed, cab], axis=2)
    tri = np.asarray(mesh.surface_triangles)

    start = time.perf_counter()
    # One finger (finger 0) in its own frame, viewed from the side so the bend shows.
    finger_style = RenderStyle(elev=12.0, azim=-78.0, dpi=args.dpi)
    peak = int(np.argmax(cable[0]))
    lim = scene_limits(verts[:1], cab[:1])
    fig = render_frame(
        verts[:1, peak],
        tri,
        kp[:1, peak],
        cab[:1, peak],
        limits=lim,
        title=f"finger, cable {cable[0, peak] * MM:.1f} mm, t = {peak / args.fps:.2f} s",
        style=finger_style,
    )
    fig.savefig(out / "finger_frame.png", dpi=args.dpi)
    render_trial(
        out / "finger_trial.gif",
        verts[:1],
        tri,
        kp[:1],
        cab[:1],
        fps=args.fps,
        every=args.every,
        title="finger",
        style=finger_style,
    )

    # The hand: every finger placed on its slot.
    hv = place_fingers(verts, slots, geometry)
    hk = place_fingers(kp, slots, geometry)
    hc = place_fingers(cab, slots, geometry)
    name = ",".join(str(s) for s in slots)
    fig = render_frame(
        hv[:, peak],
        tri,
        hk[:, peak],
        hc[:, peak],
        limits=scene_limits(hv, hc),
        title=f"hand, slots {name}, t = {peak / args.fps:.2f} s",
        style=style,
    )
    fig.savefig(out / "hand_frame.png", dpi=args.dpi)
    render_trial(
        out / "hand_trial.gif",
        hv,
        tri,
        hk,
        hc,
        fps=args.fps,
        every=args.every,
        title=f"hand {name}",
        style=style,
    )
    nodes = hk.transpose(1, 0, 2, 3).reshape(args.frames, -1, 3)
    fig = plot_keypoint_trajectories(
        nodes, args.fps, cable.T, title=f"hand keypoints, slots {name}", style=style
    )
    fig.savefig(out / "hand_keypoints.png", dpi=args.dpi)
    draw_s = time.perf_counter() - start
    print(
        f"simulated {len(slots)} fingers x {args.frames} frames ({mesh.tets.shape[0]} tets) "
        f"in {sim_s:.1f} s, drew in {draw_s:.1f} s; wrote {out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
