"""Generate the paper's datasets: ``python -m softsim.generate --out data/``.

Each split (:mod:`softsim.protocol`) becomes one store ``OUT/<split>.zarr``
(:mod:`softsim.store`). A hand's fingers never touch, so every finger is simulated
on its own in the finger frame and placed rigidly on its slot
(:func:`softsim.hand.hand_nodes`); all finger trials of a chunk of samples go to
the batched simulator in one call.

Resumable: the work unit is a chunk of samples (the store's chunk along samples);
a chunk is written whole, its completion mask last, and every random number of a
sample is keyed by (seed, split, sample index). A run killed at any moment and
started again with the same arguments computes only the missing chunks, and the
result equals an uninterrupted run. Arguments that differ from an existing
store's attributes are refused (``--overwrite`` starts afresh).

Example (the full protocol; a tiny one for a smoke test)::

    python -m softsim.generate --out data/
    python -m softsim.generate --out /tmp/tiny --configs 2 --elasticities 1 --draws 1 \\
        --frames 12 --splits train test_shuffle
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from softsim.hand import HandGeometry, hand_edges, hand_nodes, node_finger, node_phalanx
from softsim.protocol import (
    ELASTICITIES_TRAIN,
    ELASTICITIES_UNSEEN,
    MOTION_FAMILIES,
    N_TRAIN_CONFIGS,
    SPLITS,
    ProtocolConfig,
    SampleSpec,
    configuration_split,
    permute_sample,
    sample_actions,
    sample_noise,
    split_plan,
    split_spec,
)
from softsim.store import StoreError, completed, create_store, write_samples

__all__ = [
    "GenerateConfig",
    "SplitReport",
    "generate",
    "generate_split",
    "main",
    "run_summary",
    "simulate_chunk",
]

OPTIONAL = ("tension", "config_index", "elasticity_index", "draw", "noise_std")
EXECUTION_SETTINGS = ("cpu_threads", "cuda_graph")
"""SimSettings fields that change how fast, not what, is simulated (stored under
``attrs["execution"]``, which a resume does not compare)."""


@dataclass
class GenerateConfig:
    """What to generate and how.

    Attributes:
        out: output folder; split ``s`` goes to ``out / f"{s}.zarr"``.
        splits: splits to generate (names from :data:`softsim.protocol.SPLITS`).
        protocol: the dataset protocol (sizes, seed, frames, fps, motion ranges).
        device: Warp device, ``"cpu"`` or ``"cuda"`` (``"cuda:0"``...).
        resolution: finger mesh resolution (>= 1) for :func:`softsim.mesh.finger_mesh`.
        chunk_samples: samples per store chunk and per work unit (>= 1).
        batch_fingers: most finger trials per simulator call (0: a whole chunk).
        workers: chunks simulated at once, one thread and simulator each (>= 1).
        sim_overrides: field values replacing :class:`softsim.solver.SimSettings` defaults.
        overwrite: replace existing stores instead of resuming them.
        progress: show a tqdm bar per split.
    """

    out: Path = Path("data")
    splits: tuple[str, ...] = SPLITS
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    device: str = "cpu"
    resolution: int = 1
    chunk_samples: int = 64
    batch_fingers: int = 0
    workers: int = 1
    sim_overrides: dict[str, Any] = field(default_factory=dict)
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.splits = tuple(self.splits)
        for s in self.splits:
            if s not in SPLITS:
                raise ValueError(f"splits must be among {SPLITS}, got {s!r}")
        if len(set(self.splits)) != len(self.splits):
            raise ValueError(f"splits must not repeat, got {self.splits}")
        for name, low in (("resolution", 1), ("chunk_samples", 1), ("batch_fingers", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {self.device!r}")


@dataclass
class SplitReport:
    """What one split's run did."""

    split: str
    samples: int
    computed: int
    finger_trials: int
    wall_s: float
    path: Path


def _sim_settings(overrides: dict[str, Any]):
    from softsim.solver import SimSettings

    names = {f.name for f in dataclasses.fields(SimSettings)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown simulator settings {unknown}; SimSettings has {sorted(names)}")
    return SimSettings(**overrides)


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float | int | str | bool) or value is None:
        return value
    return repr(value)


class _Simulators:
    """One simulator per thread (the mesh and settings shared by all)."""

    def __init__(self, cfg: GenerateConfig) -> None:
        from softsim.mesh import FingerGeometry, finger_mesh

        if cfg.device.startswith("cuda"):
            import warp as wp

            wp.init()
            if not wp.is_cuda_available():
                raise ValueError(
                    f"device {cfg.device!r} requested but Warp finds no CUDA device; "
                    "use --device cpu"
                )
        self.settings = _sim_settings(cfg.sim_overrides)
        self.geometry = FingerGeometry()
        self.mesh = finger_mesh(self.geometry, resolution=cfg.resolution)
        self.device = cfg.device
        self._local = threading.local()

    def get(self):
        sim = getattr(self._local, "sim", None)
        if sim is None:
            from softsim.solver import FingerSimulator

            sim = FingerSimulator(self.mesh, self.settings, device=self.device)
            self._local.sim = sim
        return sim


def split_attrs(split: str, cfg: GenerateConfig, sims: _Simulators) -> dict[str, Any]:
    """The attributes a split's store records (everything its content depends on)."""
    spec = split_spec(split, cfg.protocol)
    train_c, unseen_c = configuration_split()
    return _jsonable(
        {
            "split": split,
            "fps": float(cfg.protocol.fps),
            "seed": cfg.protocol.seed,
            "generator": "softsim.generate",
            "protocol": cfg.protocol.to_attrs(),
            "motion_families": list(MOTION_FAMILIES),
            "configurations": [list(c) for c in spec.configs],
            "elasticities": [
                {"youngs_modulus": e.youngs_modulus, "poisson_ratio": e.poisson_ratio}
                for e in spec.elasticities
            ],
            "elasticities_train": [dataclasses.asdict(e) for e in ELASTICITIES_TRAIN],
            "elasticities_unseen": [dataclasses.asdict(e) for e in ELASTICITIES_UNSEEN],
            "configurations_train": [list(c) for c in train_c],
            "configurations_unseen": [list(c) for c in unseen_c],
            "noise_std_mm": cfg.protocol.noise_std_mm if spec.noise else 0.0,
            "shuffled": spec.shuffle,
            "hand_geometry": HandGeometry(),
            "finger_geometry": sims.geometry,
            "mesh": {
                "resolution": cfg.resolution,
                "vertices": int(sims.mesh.num_vertices),
                "tets": int(sims.mesh.num_tets),
            },
            "simulator": {
                k: v for k, v in _jsonable(sims.settings).items() if k not in EXECUTION_SETTINGS
            },
            "device": cfg.device,
            "execution": {
                "workers": cfg.workers,
                "batch_fingers": cfg.batch_fingers,
                **{k: v for k, v in _jsonable(sims.settings).items() if k in EXECUTION_SETTINGS},
            },
        }
    )


def simulate_chunk(
    samples: Sequence[SampleSpec],
    cfg: GenerateConfig,
    sim,
    geometry: HandGeometry | None = None,
) -> dict[str, np.ndarray]:
    """Simulate and assemble the hands ``samples`` (all of one split) -> store arrays."""
    geometry = HandGeometry() if geometry is None else geometry
    proto = cfg.protocol
    n_f = samples[0].n_fingers
    actions_mm = np.stack([sample_actions(s, proto) for s in samples])  # [S, F, T]
    youngs = np.repeat([s.youngs_modulus for s in samples], n_f)
    poisson = np.repeat([s.poisson_ratio for s in samples], n_f)
    cable = actions_mm.reshape(-1, proto.frames) * 1e-3  # metres
    step = cfg.batch_fingers or cable.shape[0]
    kps, tens = [], []
    for a in range(0, cable.shape[0], step):
        res = sim.run(
            youngs[a : a + step], poisson[a : a + step], cable[a : a + step], fps=proto.fps
        )
        kps.append(np.asarray(res.keypoints, dtype=np.float64))
        tens.append(np.asarray(res.tension, dtype=np.float64))
    keypoints = np.concatenate(kps).reshape(len(samples), n_f, proto.frames, 3, 3)
    tension = np.concatenate(tens).reshape(len(samples), n_f, proto.frames)
    edges0 = hand_edges(n_f)
    nf0, nph0 = node_finger(n_f), node_phalanx(n_f)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("positions", "edges", "nf", "nph")}
    for i, s in enumerate(samples):
        pos = hand_nodes(keypoints[i], s.slots, geometry) * 1e3  # [T, N, 3] mm
        pos = pos + sample_noise(s, proto, pos.shape)
        pos, e, nf, nph = permute_sample(s.permutation, pos, edges0, nf0, nph0)
        out["positions"].append(pos)
        out["edges"].append(e)
        out["nf"].append(nf)
        out["nph"].append(nph)
    n = len(samples)
    return {
        "positions": np.stack(out["positions"]).astype(np.float32),
        "actions": actions_mm.transpose(0, 2, 1).astype(np.float32),
        "edges": np.stack(out["edges"]).astype(np.uint8),
        "node_finger": np.stack(out["nf"]).astype(np.int16),
        "node_phalanx": np.stack(out["nph"]).astype(np.int8),
        "node_permutation": np.stack([s.permutation for s in samples]).astype(np.int16),
        "slots": np.array([s.slots for s in samples], dtype=np.int16).reshape(n, n_f),
        "youngs_modulus": np.array([s.youngs_modulus for s in samples], dtype=np.float32),
        "poisson_ratio": np.array([s.poisson_ratio for s in samples], dtype=np.float32),
        "motion_family": np.array([s.motion_family for s in samples], dtype=np.int16),
        "amplitude": np.stack([s.amplitude for s in samples]).astype(np.float32),
        "frequency": np.stack([s.frequency for s in samples]).astype(np.float32),
        "phase": np.stack([s.phase for s in samples]).astype(np.float32),
        "tension": tension.transpose(0, 2, 1).astype(np.float32),
        "config_index": np.array([s.config_index for s in samples], dtype=np.int16),
        "elasticity_index": np.array([s.elasticity_index for s in samples], dtype=np.int16),
        "draw": np.array([s.draw for s in samples], dtype=np.int16),
        "noise_std": np.array([s.noise_std for s in samples], dtype=np.float32),
    }


def generate_split(split: str, cfg: GenerateConfig, sims: _Simulators) -> SplitReport:
    """Generate (or finish) one split's store."""
    t0 = time.perf_counter()
    plan = split_plan(split, cfg.protocol)
    n_f = plan[0].n_fingers
    path = cfg.out / f"{split}.zarr"
    try:
        group = create_store(
            path,
            len(plan),
            cfg.protocol.frames,
            3 * n_f,
            n_f,
            split_attrs(split, cfg, sims),
            resume=True,
            optional=OPTIONAL,
            chunk_samples=cfg.chunk_samples,
            overwrite=cfg.overwrite,
        )
    except StoreError as exc:
        raise StoreError(f"{exc}; pass --overwrite to regenerate it") from exc
    done = completed(group)
    size = int(group.attrs["chunk_samples"])
    todo = [
        (a, min(a + size, len(plan)))
        for a in range(0, len(plan), size)
        if not done[a : a + size].all()
    ]
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(plan),
            initial=len(plan) - sum(b - a for a, b in todo),
            desc=split,
            unit="hand",
            file=sys.stderr,
        )
    lock = threading.Lock()

    def work(chunk: tuple[int, int]) -> None:
        a, b = chunk
        try:
            arrays = simulate_chunk(plan[a:b], cfg, sims.get())
        except FloatingPointError as exc:
            raise FloatingPointError(f"{split}, samples {a}..{b - 1}: {exc}") from exc
        with lock:
            write_samples(group, np.arange(a, b), arrays)
            if bar is not None:
                bar.update(b - a)

    try:
        if cfg.workers == 1:
            for chunk in todo:
                work(chunk)
        else:
            with ThreadPoolExecutor(cfg.workers) as pool:
                list(pool.map(work, todo))
    finally:
        if bar is not None:
            bar.close()
    computed = sum(b - a for a, b in todo)
    return SplitReport(split, len(plan), computed, computed * n_f, time.perf_counter() - t0, path)


def generate(cfg: GenerateConfig) -> list[SplitReport]:
    """Generate every split of ``cfg``; returns one report per split."""
    sims = _Simulators(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    return [generate_split(s, cfg, sims) for s in cfg.splits]


def _default_device() -> str:
    try:
        import warp as wp

        wp.init()
        return "cuda" if wp.is_cuda_available() else "cpu"
    except Exception:  # no usable warp runtime: the simulator will say why
        return "cpu"


def _override(text: str) -> tuple[str, Any]:
    if text.count("=") != 1:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=")
    for cast in (int, float):
        try:
            return key, cast(raw)
        except ValueError:
            pass
    if raw.lower() in ("true", "false"):
        return key, raw.lower() == "true"
    return key, raw


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.generate --help``)."""
    d = ProtocolConfig()
    p = argparse.ArgumentParser(
        prog="python -m softsim.generate",
        description="Simulate the soft-hand datasets of the paper into zarr stores.",
    )
    p.add_argument("--out", type=Path, default=Path("data"), help="output folder (default data/)")
    p.add_argument(
        "--splits",
        nargs="+",
        default=list(SPLITS),
        choices=SPLITS,
        metavar="SPLIT",
        help=f"splits to generate (default all: {' '.join(SPLITS)})",
    )
    p.add_argument(
        "--configs",
        type=int,
        default=N_TRAIN_CONFIGS,
        help="training configurations (1..30; other pools capped the same)",
    )
    p.add_argument("--elasticities", type=int, default=d.n_elasticities, help="1..4")
    p.add_argument("--draws", type=int, default=d.draws, help="motion draws (default 3)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--frames", type=int, default=d.frames, help="frames per trial (100)")
    p.add_argument("--fps", type=float, default=d.fps, help="frame rate, Hz (8)")
    p.add_argument(
        "--noise", type=float, default=d.noise_std_mm, help="test_motion position noise sigma, mm"
    )
    p.add_argument(
        "--max-pull",
        type=float,
        default=None,
        help="largest cable shortening, mm (default softsim.cable.MAX_PULL)",
    )
    p.add_argument("--device", default=None, help="cpu or cuda (default cuda if available)")
    p.add_argument("--resolution", type=int, default=1, help="finger mesh resolution")
    p.add_argument("--chunk", type=int, default=64, help="samples per chunk / work unit")
    p.add_argument(
        "--batch",
        type=int,
        default=0,
        help="most finger trials per simulator call (0: whole chunk)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="chunks simulated at once, a thread each (default 1: the simulator already "
        "splits a CPU batch over SimSettings.cpu_threads)",
    )
    p.add_argument(
        "--sim",
        type=_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a SimSettings field (repeatable)",
    )
    p.add_argument("--overwrite", action="store_true", help="regenerate existing stores")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--report", type=Path, default=None, help="write the summary as JSON here")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point."""
    args = build_parser().parse_args(argv)
    try:
        if args.max_pull is None:
            args.max_pull = ProtocolConfig().max_pull_mm
        protocol = ProtocolConfig(
            n_configs=args.configs,
            n_elasticities=args.elasticities,
            draws=args.draws,
            frames=args.frames,
            fps=args.fps,
            seed=args.seed,
            max_pull_mm=args.max_pull,
            noise_std_mm=args.noise,
        )
        device = args.device or _default_device()
        workers = args.workers or 1
        cfg = GenerateConfig(
            out=args.out,
            splits=tuple(args.splits),
            protocol=protocol,
            device=device,
            resolution=args.resolution,
            chunk_samples=args.chunk,
            batch_fingers=args.batch,
            workers=workers,
            sim_overrides=dict(args.sim),
            overwrite=args.overwrite,
            progress=not args.no_progress,
        )
        t0 = time.perf_counter()
        reports = generate(cfg)
    except (ValueError, TypeError, StoreError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FloatingPointError as exc:
        print(f"error: the simulation became unstable in {exc}", file=sys.stderr)
        return 3
    wall = time.perf_counter() - t0
    summary = run_summary(reports, cfg, wall)
    print(f"{'split':<14}{'samples':>8}{'computed':>10}{'fingers':>9}{'wall s':>9}")
    for r in reports:
        print(f"{r.split:<14}{r.samples:>8}{r.computed:>10}{r.finger_trials:>9}{r.wall_s:>9.1f}")
    print(
        f"total: {summary['samples']} samples, {summary['finger_trials']} finger trials "
        f"simulated, {wall:.1f} s wall, {summary['finger_seconds_per_second']:.1f} "
        f"finger-seconds per second on {cfg.device} "
        f"({cfg.workers} worker{'s' if cfg.workers > 1 else ''})"
    )
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def run_summary(reports: Sequence[SplitReport], cfg: GenerateConfig, wall_s: float) -> dict:
    """A JSON-ready summary of a run: per split and total samples, finger trials, times."""
    trial_s = cfg.protocol.frames / cfg.protocol.fps
    trials = sum(r.finger_trials for r in reports)
    return {
        "splits": [
            {
                "split": r.split,
                "samples": r.samples,
                "computed": r.computed,
                "finger_trials": r.finger_trials,
                "wall_s": r.wall_s,
            }
            for r in reports
        ],
        "samples": sum(r.samples for r in reports),
        "finger_trials": trials,
        "wall_s": wall_s,
        "finger_seconds_per_second": trials * trial_s / wall_s if wall_s > 0 else float("nan"),
        "frames": cfg.protocol.frames,
        "fps": cfg.protocol.fps,
        "device": cfg.device,
        "workers": cfg.workers,
        "chunk_samples": cfg.chunk_samples,
        "batch_fingers": cfg.batch_fingers,
        "resolution": cfg.resolution,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "processor": platform.processor(),
            "load_average_1min": os.getloadavg()[0],
        },
    }


if __name__ == "__main__":
    raise SystemExit(main())
