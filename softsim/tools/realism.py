"""Realism check: keypoint statistics of simulated trials against the authors' SOFA data.

The statistics describe what the published SOFA hand data looks like (positions
in millimetres; see ``DESIGN.md`` section 2):

- spacing of neighbouring keypoints of a finger (proximal-middle, middle-distal),
- sweep of each keypoint over a trial: the largest distance between any two of
  its positions in the trial (the diameter of its trajectory),
- distance of the proximal keypoints from the palm axis (the hand's z axis),
- frame-to-frame motion: the distance a keypoint moves between consecutive frames.

The functions are unit-agnostic (the result has the unit of the input); the
report and the command line use millimetres.

``python -m softsim.tools.realism --json out.json`` simulates a few full-pull trials
with :mod:`softsim.solver`, places them on the hand and prints a markdown table
of ours against the original; ``--store data/train.zarr`` measures a generated
dataset instead.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from softsim.device import add_device_argument, warp_device
from softsim.hand import N_PHALANGES, PHALANX_NAMES, HandGeometry, hand_nodes

__all__ = [
    "ORIGINAL",
    "RealismStats",
    "Reference",
    "axis_distance",
    "finger_keypoints",
    "frame_motion",
    "full_pull_signal",
    "keypoint_spacing",
    "markdown_table",
    "realism_statistics",
    "simulate_full_pulls",
    "sort_nodes",
    "store_nodes",
    "sweep_range",
]


@dataclass(frozen=True)
class Reference:
    """A value of the original data: the range ``[low, high]`` (equal for "about x"), mm."""

    low: float
    high: float

    def __str__(self) -> str:
        if self.low == self.high:
            return f"~{self.low:g}"
        return f"{self.low:g}-{self.high:g}"

    def contains(self, value: float, tolerance: float = 0.0) -> bool:
        """Whether ``value`` lies in the range widened by ``tolerance`` (a fraction) each side."""
        return self.low * (1.0 - tolerance) <= value <= self.high * (1.0 + tolerance)


ORIGINAL: dict[str, Reference] = {
    "spacing_proximal_middle": Reference(27.0, 30.0),
    "spacing_middle_distal": Reference(27.0, 30.0),
    "sweep_proximal": Reference(5.0, 5.0),
    "sweep_middle": Reference(18.0, 20.0),
    "sweep_distal": Reference(40.0, 45.0),
    "proximal_axis_distance": Reference(31.0, 31.0),
    "motion_median": Reference(0.3, 0.3),
    "motion_p95": Reference(1.7, 1.7),
    "motion_max": Reference(4.7, 4.7),
}
"""The original SOFA data's statistics, millimetres (ranges as ``DESIGN.md`` gives them)."""

_LABELS = {
    "spacing_proximal_middle": "keypoint spacing, proximal-middle",
    "spacing_middle_distal": "keypoint spacing, middle-distal",
    "sweep_proximal": "sweep over a trial, proximal",
    "sweep_middle": "sweep over a trial, middle",
    "sweep_distal": "sweep over a trial, distal",
    "proximal_axis_distance": "proximal keypoint to palm axis",
    "motion_median": "frame-to-frame motion, median",
    "motion_p95": "frame-to-frame motion, 95th percentile",
    "motion_max": "frame-to-frame motion, max",
}


def _check_xyz(name: str, arr: np.ndarray, min_ndim: int) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim < min_ndim or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have at least {min_ndim} dims ending in 3, got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise TypeError(f"{name} must be floating point, got dtype {arr.dtype}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr.astype(np.float64, copy=False)


def keypoint_spacing(keypoints: np.ndarray) -> np.ndarray:
    """Distance between neighbouring keypoints of a finger.

    Args:
        keypoints: float [..., 3, 3] (..., phalanx proximal/middle/distal, xyz).

    Returns:
        float64 [..., 2]: proximal-middle, middle-distal.
    """
    kp = _check_xyz("keypoints", keypoints, 2)
    if kp.shape[-2] != N_PHALANGES:
        raise ValueError(f"keypoints must have shape [..., 3, 3], got {kp.shape}")
    return np.linalg.norm(np.diff(kp, axis=-2), axis=-1)


def sweep_range(trajectories: np.ndarray, time_axis: int = 1) -> np.ndarray:
    """Diameter of each point's trajectory: the largest distance between two of its positions.

    Args:
        trajectories: float [..., T, ..., 3] with time on ``time_axis`` (default 1,
            e.g. [S, T, N, 3]).
        time_axis: the axis of the frames (not the last).

    Returns:
        float64, the input's shape without the time and xyz axes, e.g. [S, N].
    """
    tr = _check_xyz("trajectories", trajectories, 2)
    axis = time_axis % tr.ndim
    if axis == tr.ndim - 1:
        raise ValueError("time_axis must not be the xyz axis (the last one)")
    tr = np.moveaxis(tr, axis, 0)  # [T, ..., 3]
    best = np.zeros(tr.shape[1:-1])
    for t in range(tr.shape[0]):  # O(T^2) distances, O(T) memory
        best = np.maximum(best, np.linalg.norm(tr - tr[t], axis=-1).max(axis=0))
    return best


def axis_distance(points: np.ndarray) -> np.ndarray:
    """Distance of hand-frame points [..., 3] from the palm axis (the z axis): float64 [...]."""
    p = _check_xyz("points", points, 1)
    return np.hypot(p[..., 0], p[..., 1])


def frame_motion(trajectories: np.ndarray, time_axis: int = 1) -> np.ndarray:
    """Distance each point moves between consecutive frames.

    Args:
        trajectories: float [..., T, ..., 3] with time on ``time_axis`` (default 1).

    Returns:
        float64, the input's shape with T-1 frames and without xyz, e.g. [S, T-1, N].
    """
    tr = _check_xyz("trajectories", trajectories, 2)
    axis = time_axis % tr.ndim
    if axis == tr.ndim - 1:
        raise ValueError("time_axis must not be the xyz axis (the last one)")
    if tr.shape[axis] < 2:
        raise ValueError(f"trajectories need at least 2 frames, got {tr.shape[axis]}")
    return np.linalg.norm(np.diff(tr, axis=axis), axis=-1)


def finger_keypoints(nodes: np.ndarray) -> np.ndarray:
    """Hand nodes [S, T, N, 3] (node = 3 * finger + phalanx) as [S, T, F, 3, 3]."""
    arr = np.asarray(nodes)
    if arr.ndim != 4 or arr.shape[-1] != 3 or arr.shape[2] % N_PHALANGES:
        raise ValueError(
            f"nodes must have shape [S, T, N, 3] with N a multiple of 3, got {arr.shape}"
        )
    s, t, n, _ = arr.shape
    return arr.reshape(s, t, n // N_PHALANGES, N_PHALANGES, 3)


def sort_nodes(nodes: np.ndarray, node_finger: np.ndarray, node_phalanx: np.ndarray) -> np.ndarray:
    """Reorder each sample's nodes to the canonical ``node = 3 * finger + phalanx``.

    Args:
        nodes: float [S, T, N, 3] in any node order (e.g. a shuffled split).
        node_finger: int [S, N] finger of each node.
        node_phalanx: int [S, N] phalanx of each node.

    Returns:
        float [S, T, N, 3] in canonical order.
    """
    arr = np.asarray(nodes)
    finger, phalanx = np.asarray(node_finger), np.asarray(node_phalanx)
    if arr.ndim != 4 or finger.shape != (arr.shape[0], arr.shape[2]):
        raise ValueError(
            f"node_finger must have shape [S, N] = {(arr.shape[0], arr.shape[2])} for nodes "
            f"{arr.shape}, got {finger.shape}"
        )
    if phalanx.shape != finger.shape:
        raise ValueError(f"node_phalanx must have shape {finger.shape}, got {phalanx.shape}")
    order = np.lexsort((phalanx, finger), axis=-1)  # [S, N]
    return np.take_along_axis(arr, order[:, None, :, None], axis=2)


def store_nodes(path: str) -> np.ndarray:
    """Positions [S, T, N, 3] (mm) of a dataset store, nodes in canonical order."""
    from softsim.store import open_store

    ds = open_store(path)
    return sort_nodes(ds.positions, ds.node_finger, ds.node_phalanx)


@dataclass(frozen=True)
class RealismStats:
    """Keypoint statistics of a set of hand trials (unit of the input, mm in reports).

    Spacing and axis distance are means over samples, frames and fingers; sweeps
    are means over samples and fingers; ``*_min``/``*_max`` give the spread;
    ``proximal_axis_distance_rest`` is the mean over samples and fingers at frame 0
    (the rest state when a trial starts unactuated).
    """

    spacing_proximal_middle: float
    spacing_middle_distal: float
    spacing_min: float
    spacing_max: float
    sweep_proximal: float
    sweep_middle: float
    sweep_distal: float
    sweep_distal_min: float
    sweep_distal_max: float
    proximal_axis_distance: float
    proximal_axis_distance_min: float
    proximal_axis_distance_max: float
    proximal_axis_distance_rest: float
    motion_median: float
    motion_p95: float
    motion_max: float
    n_samples: int
    n_frames: int
    n_fingers: int

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def realism_statistics(nodes: np.ndarray) -> RealismStats:
    """All realism statistics of hand trials.

    Args:
        nodes: float [S, T, N, 3] hand-frame node positions, node = 3 * finger + phalanx
            (as stored in the datasets), T >= 2.

    Returns:
        :class:`RealismStats` in the unit of ``nodes``.
    """
    kp = _check_xyz("nodes", finger_keypoints(nodes), 5)  # [S, T, F, 3, 3]
    s, t, f = kp.shape[:3]
    if t < 2:
        raise ValueError(f"nodes need at least 2 frames, got {t}")
    spacing = keypoint_spacing(kp)  # [S, T, F, 2]
    sweep = sweep_range(kp.reshape(s, t, f * N_PHALANGES, 3)).reshape(s, f, N_PHALANGES)
    radial = axis_distance(kp[..., 0, :])  # [S, T, F]
    motion = frame_motion(kp.reshape(s, t, f * N_PHALANGES, 3))  # [S, T-1, N]
    sweep_mean = sweep.mean(axis=(0, 1))
    return RealismStats(
        spacing_proximal_middle=float(spacing[..., 0].mean()),
        spacing_middle_distal=float(spacing[..., 1].mean()),
        spacing_min=float(spacing.min()),
        spacing_max=float(spacing.max()),
        sweep_proximal=float(sweep_mean[0]),
        sweep_middle=float(sweep_mean[1]),
        sweep_distal=float(sweep_mean[2]),
        sweep_distal_min=float(sweep[..., 2].min()),
        sweep_distal_max=float(sweep[..., 2].max()),
        proximal_axis_distance=float(radial.mean()),
        proximal_axis_distance_min=float(radial.min()),
        proximal_axis_distance_max=float(radial.max()),
        proximal_axis_distance_rest=float(radial[:, 0].mean()),
        motion_median=float(np.median(motion)),
        motion_p95=float(np.percentile(motion, 95.0)),
        motion_max=float(motion.max()),
        n_samples=s,
        n_frames=t,
        n_fingers=f,
    )


def markdown_table(
    stats: RealismStats, reference: dict[str, Reference] | None = None, unit: str = "mm"
) -> str:
    """A markdown table of ``stats`` against ``reference`` (default :data:`ORIGINAL`)."""
    reference = ORIGINAL if reference is None else reference
    values = stats.to_dict()
    spread = {
        "sweep_distal": (stats.sweep_distal_min, stats.sweep_distal_max),
        "proximal_axis_distance": (
            stats.proximal_axis_distance_min,
            stats.proximal_axis_distance_max,
        ),
    }
    lines = [
        f"| statistic ({unit}) | ours | original (SOFA) |",
        "|---|---:|---:|",
    ]
    for key, ref in reference.items():
        ours = f"{values[key]:.2f}"
        if key in spread:
            lo, hi = spread[key]
            ours += f" ({lo:.2f}-{hi:.2f})"
        lines.append(f"| {_LABELS.get(key, key)} | {ours} | {ref} |")
    lines.append(
        f"| proximal keypoint to palm axis, frame 0 | {stats.proximal_axis_distance_rest:.2f} "
        f"| {reference['proximal_axis_distance']} |"
    )
    lines.append(
        f"| spacing, all frames (min-max) | {stats.spacing_min:.2f}-{stats.spacing_max:.2f} "
        f"| {reference['spacing_proximal_middle']} |"
    )
    return "\n".join(lines)


def full_pull_signal(
    n_frames: int, fps: float, frequencies: np.ndarray, max_pull: float
) -> np.ndarray:
    """Cable shortening that closes the finger fully and opens it again, metres.

    ``cable[b, k] = max_pull * sin(pi * frequencies[b] * k / fps) ** 2``: starts at 0
    (the rest state), reaches ``max_pull`` after half a period.

    Args:
        n_frames: T >= 2.
        fps: frame rate, Hz (> 0).
        frequencies: float [B] Hz, each > 0.
        max_pull: the full pull, metres (> 0).

    Returns:
        float64 [B, T].
    """
    if n_frames < 2:
        raise ValueError(f"n_frames must be >= 2, got {n_frames}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    if not (math.isfinite(max_pull) and max_pull > 0):
        raise ValueError(f"max_pull must be > 0 metres, got {max_pull}")
    freq = np.asarray(frequencies, dtype=np.float64).reshape(-1)
    if freq.size == 0 or not np.all(np.isfinite(freq) & (freq > 0)):
        raise ValueError(f"frequencies must be a non-empty list of values > 0 Hz, got {freq}")
    t = np.arange(n_frames) / fps
    return max_pull * np.sin(np.pi * freq[:, None] * t[None, :]) ** 2


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def simulate_full_pulls(
    youngs: list[float],
    poisson: list[float],
    frequencies: list[float],
    *,
    n_frames: int = 100,
    fps: float = 8.0,
    max_pull: float | None = None,
    resolution: int | None = None,
    geometry: HandGeometry | None = None,
    device: str = "cpu",
) -> tuple[np.ndarray, dict]:
    """Simulate one finger per (E, nu, frequency) and place finger ``b`` on slot ``b % n_slots``.

    Returns:
        nodes float64 [B, T, 3, 3] in metres (each trial a one-finger hand) and a
        dict describing the run.
    """
    from softsim.mesh import FingerGeometry, finger_mesh
    from softsim.solver import FingerSimulator, SimConfig

    geometry = HandGeometry() if geometry is None else geometry
    from softsim.cable import MAX_PULL

    pull = MAX_PULL if max_pull is None else float(max_pull)
    grid = [(e, nu, fr) for e in youngs for nu in poisson for fr in frequencies]
    e_arr = np.array([g[0] for g in grid])
    nu_arr = np.array([g[1] for g in grid])
    cable = full_pull_signal(n_frames, fps, np.array([g[2] for g in grid]), pull)
    mesh_kwargs = {} if resolution is None else {"resolution": resolution}
    mesh = finger_mesh(FingerGeometry(), **mesh_kwargs)
    sim = FingerSimulator(mesh, SimConfig(), device=device)
    start = time.perf_counter()
    res = sim.run(e_arr, nu_arr, cable, fps=fps, record_vertices=False)
    wall = time.perf_counter() - start
    kp = np.asarray(res.keypoints, dtype=np.float64)  # [B, T, 3, 3]
    slots = np.arange(len(grid)) % geometry.n_slots
    nodes = np.stack([hand_nodes(kp[b : b + 1], [slots[b]], geometry) for b in range(len(grid))])
    info = {
        "trials": len(grid),
        "youngs_modulus": youngs,
        "poisson_ratio": poisson,
        "frequencies_hz": frequencies,
        "n_frames": n_frames,
        "fps": fps,
        "max_pull_m": pull,
        "mesh_vertices": int(mesh.vertices.shape[0]),
        "mesh_tets": int(mesh.tets.shape[0]),
        "device": device,
        "simulation_wall_s": wall,
        "max_tension_n": float(np.max(res.tension)),
    }
    return nodes, info


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.tools.realism --help``)."""
    p = argparse.ArgumentParser(
        prog="python -m softsim.tools.realism",
        description="Keypoint statistics of simulated full-pull trials (or of a dataset store) "
        "against the original SOFA data.",
    )
    p.add_argument("--json", default=None, help="write the statistics to this JSON file")
    p.add_argument(
        "--store", default=None, help="measure this dataset store (positions in mm) instead"
    )
    p.add_argument("--youngs", default="5e5,7e5", help="Young's moduli, Pa, comma-separated")
    p.add_argument("--poisson", default="0.40,0.45", help="Poisson ratios, comma-separated")
    p.add_argument(
        "--frequencies",
        default="0.05,0.1,0.2",
        help="cable close-open frequencies, Hz, comma-separated (each trial reaches full pull)",
    )
    p.add_argument("--frames", type=int, default=100, help="frames per trial")
    p.add_argument("--fps", type=float, default=8.0, help="frame rate, Hz")
    p.add_argument(
        "--max-pull", type=float, default=None, help="full pull, metres (softsim.cable.MAX_PULL)"
    )
    p.add_argument("--resolution", type=int, default=None, help="finger mesh resolution")
    add_device_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = build_parser()
    args = parser.parse_args(argv)

    if args.store is not None:
        nodes_mm = store_nodes(args.store)
        info: dict = {"store": args.store, "samples": int(nodes_mm.shape[0])}
        summary = f"store {args.store}: {nodes_mm.shape[0]} samples of {nodes_mm.shape[1]} frames"
    else:
        youngs, poisson = _floats(args.youngs), _floats(args.poisson)
        frequencies = _floats(args.frequencies)
        for name, values in (("--youngs", youngs), ("--poisson", poisson)):
            if not values:
                parser.error(f"{name} needs at least one value")
        if args.frames < 2:
            parser.error(f"--frames must be >= 2, got {args.frames}")
        if not frequencies or any(f * args.frames / args.fps < 0.5 for f in frequencies):
            parser.error(
                "--frequencies must reach full pull within the trial "
                f"(f >= {0.5 * args.fps / args.frames:.3g} Hz for {args.frames} frames)"
            )
        nodes_m, info = simulate_full_pulls(
            youngs,
            poisson,
            frequencies,
            n_frames=args.frames,
            fps=args.fps,
            max_pull=args.max_pull,
            resolution=args.resolution,
            device=warp_device(args.device),
        )
        nodes_mm = nodes_m * 1000.0
        summary = (
            f"{info['trials']} trials of {args.frames} frames, "
            f"full pull {info['max_pull_m'] * 1e3:.1f} mm, mesh {info['mesh_tets']} tets, "
            f"simulated in {info['simulation_wall_s']:.1f} s"
        )
    stats = realism_statistics(nodes_mm)
    print(markdown_table(stats))
    print(f"\n{summary}")
    if args.json:
        payload = {
            "unit": "mm",
            "statistics": stats.to_dict(),
            "original": {k: [v.low, v.high] for k, v in ORIGINAL.items()},
            "run": info,
            "phalanges": list(PHALANX_NAMES),
        }
        with open(args.json, "w") as fh:
            json.dump(payload, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
