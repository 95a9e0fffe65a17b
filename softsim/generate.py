"""Generate the paper's datasets: ``python -m softsim.generate --out data/``.

Each split (:mod:`softsim.protocol`) becomes one store ``OUT/<split>.zarr``
(:mod:`softsim.store`). A hand's fingers never touch, so every finger is simulated
on its own in the finger frame and placed rigidly on its slot
(:func:`softsim.hand.hand_nodes`). The pending chunks of all requested splits are
packed (:func:`pack_chunks`) into simulator calls of up to ``batch_fingers``
finger trials: on CUDA a call costs about the same for any batch up to thousands
of fingers, so the default there puts the whole protocol in one call; on the CPU
(cost linear in the batch) the default is one chunk per call.

Resumable: the work unit is a chunk of samples (the store's chunk along samples);
a chunk is written whole after its pack's calls, its completion mask last, and
every random number of a sample is keyed by (seed, split, sample index); a
finger's result does not depend on the rest of its batch, so re-packing the
pending chunks on resume changes nothing. A run killed at any moment and
started again with the same arguments computes only the missing chunks, and the
result equals an uninterrupted run. Arguments that differ from an existing
store's attributes are refused (``--overwrite`` starts afresh).

The settings alone decide the physics (``--sim KEY=VALUE``, the same defaults on every
device): a store records them under ``attrs["simulator"]`` and the device under
``attrs["execution"]``, which a resume does not compare.

One file for one command: its configuration, the run over all splits (store set-up,
packing, the worker threads, the reports) and its command line; the work units
themselves are in :mod:`softsim.chunks`.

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

from softsim.chunks import (
    Chunk,
    Pack,
    UnstableFinger,
    assemble_chunk,
    calls_per_chunk,
    chunk_inputs,
    locate_finger,
    pack_chunks,
    simulate_fingers,
)
from softsim.cli import add_sim_argument, settings_with
from softsim.device import add_device_argument, warp_device
from softsim.hand import HandGeometry
from softsim.machine import cpu_model
from softsim.protocol import (
    ELASTICITIES_TRAIN,
    ELASTICITIES_UNSEEN,
    MOTION_FAMILIES,
    N_TRAIN_CONFIGS,
    SPLITS,
    ProtocolConfig,
    SampleSpec,
    configuration_split,
    split_plan,
    split_spec,
)
from softsim.settings import EXECUTION_FIELDS
from softsim.store import StoreError, completed, create_store, jsonable, write_samples

__all__ = [
    "CUDA_FINGERS_PER_CALL",
    "GenerateConfig",
    "RunReport",
    "SplitReport",
    "generate",
    "main",
    "run_summary",
    "simulate_chunk",
    "split_attrs",
]

OPTIONAL = ("tension", "config_index", "elasticity_index", "draw", "noise_std")
CUDA_FINGERS_PER_CALL = 16384
"""Default finger trials per simulator call on CUDA: the paper's 11 068 in one call
(a CUDA frame costs about the same for any batch up to thousands of fingers)."""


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
        batch_fingers: most finger trials per simulator call; chunks of all splits are
            packed up to it (:func:`pack_chunks`). 0: one chunk per call. None (default):
            :data:`CUDA_FINGERS_PER_CALL` on CUDA, 0 on the CPU (whose cost is linear in
            the batch, so per-chunk calls keep memory and progress fine-grained).
        workers: packs of chunks simulated at once, one thread and simulator each (>= 1).
        sim_overrides: field values replacing :class:`softsim.solver.SimConfig` defaults.
        band_solver: the simulator's factor / solve kernels (``FingerSimulator``'s
            ``band_solver``: "auto", "native" or "warp"); the same results on each.
        overwrite: replace existing stores instead of resuming them.
        progress: show a tqdm bar (hands of all requested splits).
    """

    out: Path = Path("data")
    splits: tuple[str, ...] = SPLITS
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    device: str = "cpu"
    resolution: int = 1
    chunk_samples: int = 64
    batch_fingers: int | None = None
    workers: int = 1
    sim_overrides: dict[str, Any] = field(default_factory=dict)
    band_solver: str = "auto"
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
        if self.batch_fingers is not None and (
            isinstance(self.batch_fingers, bool)
            or not isinstance(self.batch_fingers, int)
            or self.batch_fingers < 0
        ):
            raise ValueError(
                f"batch_fingers must be None or an integer >= 0, got {self.batch_fingers!r}"
            )
        for name, low in (("resolution", 1), ("chunk_samples", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {self.device!r}")

    @property
    def fingers_per_call(self) -> int:
        """The resolved ``batch_fingers`` (0: one chunk per simulator call)."""
        if self.batch_fingers is not None:
            return self.batch_fingers
        return CUDA_FINGERS_PER_CALL if self.device.startswith("cuda") else 0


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
        if cfg.band_solver not in ("auto", "native", "warp"):
            raise ValueError(
                f"band_solver must be 'auto', 'native' or 'warp', got {cfg.band_solver!r}"
            )
        self.band_solver = cfg.band_solver
        self.settings = settings_with(cfg.sim_overrides)
        self.geometry = FingerGeometry()
        self.mesh = finger_mesh(self.geometry, resolution=cfg.resolution)
        self.device = cfg.device
        self._local = threading.local()

    def get(self):
        sim = getattr(self._local, "sim", None)
        if sim is None:
            from softsim.solver import FingerSimulator

            sim = FingerSimulator(
                self.mesh, self.settings, device=self.device, band_solver=self.band_solver
            )
            self._local.sim = sim
        return sim


def split_attrs(split: str, cfg: GenerateConfig, sims: _Simulators) -> dict[str, Any]:
    """The attributes a split's store records (everything its content depends on)."""
    spec = split_spec(split, cfg.protocol)
    train_c, unseen_c = configuration_split()
    return jsonable(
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
                k: v for k, v in jsonable(sims.settings).items() if k not in EXECUTION_FIELDS
            },
            "execution": {
                "device": cfg.device,
                "workers": cfg.workers,
                "batch_fingers": cfg.fingers_per_call,
                "band_solver": cfg.band_solver,
                **{k: v for k, v in jsonable(sims.settings).items() if k in EXECUTION_FIELDS},
            },
        }
    )


def simulate_chunk(
    samples: Sequence[SampleSpec],
    cfg: GenerateConfig,
    sim,
    geometry: HandGeometry | None = None,
) -> dict[str, np.ndarray]:
    """Simulate and assemble the hands ``samples`` (all of one split) -> store arrays,
    in calls of at most ``cfg.fingers_per_call`` fingers."""
    inputs = chunk_inputs(samples, cfg.protocol)
    n = len(inputs.youngs_modulus)
    (pack,) = pack_chunks([n], cfg.fingers_per_call)
    kp, ten, _, _ = simulate_fingers(
        sim, inputs.youngs_modulus, inputs.poisson_ratio, inputs.cable_m, cfg.protocol.fps,
        pack.calls,
    )  # fmt: skip
    return assemble_chunk(samples, inputs, kp, ten, cfg.protocol, geometry)


@dataclass
class SplitReport:
    """What one split's run did.

    ``wall_s``: the split's store set-up plus its share, by finger trials, of the time
    of every pack (inputs, simulator calls, assembly, writes) holding its chunks; with
    one worker the splits' shares add up to the run's wall time less start-up.
    ``finished_s``: seconds from the run's start until its last chunk was written.
    ``calls``: simulator calls that held some of its finger trials.
    """

    split: str
    samples: int
    computed: int
    finger_trials: int
    wall_s: float
    path: Path
    calls: int = 0
    finished_s: float = 0.0


@dataclass
class RunReport:
    """What a :func:`generate` run did: one report per split, the simulator calls."""

    splits: list[SplitReport]
    calls: int
    fingers_per_call: int
    wall_s: float
    newton_iterations_per_step: float | None = None
    """Mean Newton iterations per finger and step of the simulated trials (at most
    ``SimConfig.iterations_at`` their steps; fewer where ``newton_tolerance`` stopped
    them); None when nothing was simulated."""
    substeps_per_frame: float | None = None
    """Mean BDF2 steps per frame of the simulated trials (``SimConfig.steps_per_frame``);
    None when nothing was simulated."""
    cpu_s: float | None = None
    """CPU time of the process over the run, every thread (``time.process_time``): on a
    shared host it moves less than ``wall_s`` with the other jobs' load."""


@dataclass
class _SplitJob:
    report: SplitReport
    plan: list[SampleSpec]
    group: Any
    chunks: list[Chunk]


def _open_split(split: str, cfg: GenerateConfig, sims: _Simulators) -> _SplitJob:
    """Create or resume ``split``'s store; its pending chunks."""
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
    chunks = [
        Chunk(split, a, min(a + size, len(plan)), n_f)
        for a in range(0, len(plan), size)
        if not done[a : a + size].all()
    ]
    computed = sum(c.stop - c.start for c in chunks)
    report = SplitReport(split, len(plan), computed, computed * n_f, time.perf_counter() - t0, path)
    return _SplitJob(report, plan, group, chunks)


def generate(cfg: GenerateConfig) -> RunReport:
    """Generate (or finish) every split of ``cfg``.

    The pending chunks of all splits, in split order, are packed by
    :func:`pack_chunks` into simulator calls of at most ``cfg.fingers_per_call``
    finger trials; after a pack's calls each of its chunks is written whole.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    sims = _Simulators(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    jobs = {s: _open_split(s, cfg, sims) for s in cfg.splits}
    chunks = [c for job in jobs.values() for c in job.chunks]
    limit = cfg.fingers_per_call
    packs = pack_chunks([c.fingers for c in chunks], limit)
    split_calls: dict[str, set[int]] = {s: set() for s in jobs}
    for c, calls in zip(chunks, calls_per_chunk(packs, chunks), strict=True):
        split_calls[c.split] |= calls
    for s, calls in split_calls.items():
        jobs[s].report.calls = len(calls)
    for job in jobs.values():
        job.report.finished_s = time.perf_counter() - t0
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        total = sum(j.report.samples for j in jobs.values())
        bar = tqdm(
            total=total,
            initial=total - sum(j.report.computed for j in jobs.values()),
            desc=" ".join(cfg.splits) if len(cfg.splits) <= 2 else "hands",
            unit="hand",
            file=sys.stderr,
        )
    lock = threading.Lock()
    iterations = steps = 0  # Newton iterations and BDF2 steps of all the packs' trials

    def work(pack: Pack) -> None:
        nonlocal iterations, steps
        tp = time.perf_counter()
        members = [chunks[i] for i in pack.chunks]
        samples = [jobs[c.split].plan[c.start : c.stop] for c in members]
        inputs = [chunk_inputs(s, cfg.protocol) for s in samples]
        try:
            kp, ten, its, n_steps = simulate_fingers(
                sims.get(),
                np.concatenate([x.youngs_modulus for x in inputs]),
                np.concatenate([x.poisson_ratio for x in inputs]),
                np.concatenate([x.cable_m for x in inputs]),
                cfg.protocol.fps,
                pack.calls,
            )
        except UnstableFinger as exc:
            raise FloatingPointError(_where(members, exc)) from exc
        arrays, offset = [], 0
        for c, s, x in zip(members, samples, inputs, strict=True):
            sl = slice(offset, offset + c.fingers)
            arrays.append(assemble_chunk(s, x, kp[sl], ten[sl], cfg.protocol))
            offset += c.fingers
        with lock:
            iterations += its
            steps += n_steps
            for c, a in zip(members, arrays, strict=True):
                write_samples(jobs[c.split].group, np.arange(c.start, c.stop), a)
                jobs[c.split].report.finished_s = time.perf_counter() - t0
                if bar is not None:
                    bar.update(c.stop - c.start)
            dt = time.perf_counter() - tp
            for c in members:
                jobs[c.split].report.wall_s += dt * c.fingers / offset

    try:
        if cfg.workers == 1:
            for pack in packs:
                work(pack)
        else:
            with ThreadPoolExecutor(cfg.workers) as pool:
                list(pool.map(work, packs))
    finally:
        if bar is not None:
            bar.close()
    calls = sum(len(p.calls) for p in packs)
    frames = sum(c.fingers for c in chunks) * cfg.protocol.frames  # the simulated trials'
    return RunReport(
        [j.report for j in jobs.values()],
        calls,
        limit,
        time.perf_counter() - t0,
        iterations / steps if steps else None,
        steps / frames if steps else None,
        time.process_time() - c0,
    )


def _where(members: Sequence[Chunk], exc: UnstableFinger) -> str:
    """Which split, sample and finger a failed pack's error is about."""
    if exc.finger is not None:
        split, sample, finger = locate_finger(members, exc.finger)
        return f"{split}, sample {sample}, finger {finger} (trial {exc.finger} of the pack): {exc}"
    held = ", ".join(str(c) for c in members)
    return f"a simulator call of the pack of {held}: {exc}"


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
    add_device_argument(p)
    p.add_argument(
        "--band-solver",
        default="auto",
        choices=["auto", "native", "warp"],
        help="factor / solve kernels of the simulator (same results; default auto)",
    )
    p.add_argument("--resolution", type=int, default=1, help="finger mesh resolution")
    p.add_argument("--chunk", type=int, default=64, help="samples per chunk / work unit")
    p.add_argument(
        "--batch",
        type=int,
        default=None,
        help="most finger trials per simulator call, chunks of all splits packed up to it "
        f"(0: one chunk per call; default {CUDA_FINGERS_PER_CALL} on CUDA, 0 on the CPU)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="packs of chunks simulated at once, a thread each (default 1: the simulator "
        "splits a CPU batch over SimConfig.cpu_threads)",
    )
    add_sim_argument(p)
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
        device = warp_device(args.device)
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
            band_solver=args.band_solver,
            overwrite=args.overwrite,
            progress=not args.no_progress,
        )
        run = generate(cfg)
    except (ValueError, TypeError, StoreError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FloatingPointError as exc:
        print(f"error: the simulation became unstable in {exc}", file=sys.stderr)
        return 3
    summary = run_summary(run, cfg)
    print(
        f"{'split':<14}{'samples':>8}{'computed':>10}{'fingers':>9}{'calls':>7}"
        f"{'wall s':>9}{'done at s':>11}"
    )
    for r in run.splits:
        print(
            f"{r.split:<14}{r.samples:>8}{r.computed:>10}{r.finger_trials:>9}{r.calls:>7}"
            f"{r.wall_s:>9.1f}{r.finished_s:>11.1f}"
        )
    each = f"at most {run.fingers_per_call} fingers" if run.fingers_per_call else "a chunk"
    per_step, per_frame = run.newton_iterations_per_step, run.substeps_per_frame
    newton = (
        ""
        if per_step is None or per_frame is None
        else f", {per_frame:.2f} steps per frame, {per_step:.2f} Newton iterations per step"
    )
    print(
        f"total: {summary['samples']} samples, {summary['finger_trials']} finger trials "
        f"simulated in {run.calls} simulator call{'s' if run.calls != 1 else ''} ({each} "
        f"each), {run.wall_s:.1f} s wall ({run.cpu_s or 0.0:.1f} s of CPU time), "
        f"{summary['finger_seconds_per_second']:.1f} finger-seconds per second on "
        f"{cfg.device} ({cfg.workers} worker{'s' if cfg.workers > 1 else ''}){newton}; "
        "a split's wall s is its share by finger trials of the calls it shared"
    )
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


WALL_ATTRIBUTION = (
    "splits share simulator calls: a split's wall_s is its store set-up plus, for every "
    "pack of chunks holding some of its chunks, the pack's time (inputs, simulator calls, "
    "assembly, writes) times the split's fraction of the pack's finger trials; with one "
    "worker the splits' wall_s add up to the run's wall_s less start-up. finished_s: "
    "seconds from the start until the split's last chunk was written"
)


def run_summary(run: RunReport, cfg: GenerateConfig) -> dict:
    """A JSON-ready summary of a run: per split and total samples, finger trials, times."""
    trial_s = cfg.protocol.frames / cfg.protocol.fps
    reports, wall_s = run.splits, run.wall_s
    trials = sum(r.finger_trials for r in reports)
    return {
        "splits": [
            {
                "split": r.split,
                "samples": r.samples,
                "computed": r.computed,
                "finger_trials": r.finger_trials,
                "calls": r.calls,
                "wall_s": r.wall_s,
                "finished_s": r.finished_s,
            }
            for r in reports
        ],
        "samples": sum(r.samples for r in reports),
        "finger_trials": trials,
        "wall_s": wall_s,
        "wall_s_attribution": WALL_ATTRIBUTION,
        "cpu_s": run.cpu_s,
        "calls": run.calls,
        "finger_seconds_per_second": trials * trial_s / wall_s if wall_s > 0 else float("nan"),
        "newton_iterations_per_step": run.newton_iterations_per_step,
        "substeps_per_frame": run.substeps_per_frame,
        "frames": cfg.protocol.frames,
        "fps": cfg.protocol.fps,
        "device": cfg.device,
        "workers": cfg.workers,
        "chunk_samples": cfg.chunk_samples,
        "batch_fingers": run.fingers_per_call,
        "resolution": cfg.resolution,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "cpu": cpu_model(),
            "load_average_1min": os.getloadavg()[0],
        },
    }


if __name__ == "__main__":
    raise SystemExit(main())
