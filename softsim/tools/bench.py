"""Simulator throughput: finger-seconds per wall-second and element-iterations per second.

    python -m softsim.tools.bench --json out.json [--device auto|cpu|cuda|cuda:N] [--batches 1,8,64]
        [--frames 100] [--motion babbling|fast] [--threads 2]
        [--band-solver auto|native|warp] [--repeats 1] [--profile]
        [--sim KEY=VALUE ...] [--baseline DIR --rounds 3]

Each batch size runs a warm-up trial (kernel compilation, settling) and then
times ``FingerSimulator.run`` on fingers with the datasets' four
elasticities (the best of ``--repeats`` runs, all of them in the JSON). The
cable signals are the datasets' motor babbling (``--motion babbling``, the
default: the training families, amplitudes and frequencies of
:class:`softsim.protocol.MotionRanges`, with the start ramp) or full pulls at
0.2-1 Hz (``fast``, about five times faster). An element-iteration is one
element visited by one Newton iteration (forces, Hessian, assembly) of one
substep of one finger, counted as run (``SimConfig.newton_tolerance`` ends
some steps' iterations early); ``newton_iterations_per_step`` is their mean and
``substeps_per_frame`` the fingers' mean BDF2 steps per frame
(``SimConfig.pull_per_step``).
Each row also has the run's process CPU time (``cpu_s``, all threads, the best of the
repeats) and finger-seconds per CPU-second: on a host shared with other jobs the wall
time includes the others' turns on the cores, the CPU time does not.
``--sim KEY=VALUE`` overrides a ``SimConfig`` field (``pull_per_step=0``: every finger
at ``substeps`` steps per frame, one batch). ``--profile`` adds each kernel's share
of the launch time (CPU launches are synchronous) and the launches' share of the
wall time (per thread; the rest is Python and host work); on CUDA, from Warp's CUDA
activity timing of one more run without graph capture, and kernel time over that run's
wall time.

``--baseline DIR`` compares side by side: DIR holds another copy of the
``softsim`` package (e.g. an older commit's); each of ``--rounds`` rounds runs
this benchmark once with DIR's package and once with this one, back to back in
fresh processes with the same arguments, so a shared machine's load hits both
alike; the JSON holds every run and the per-round speed ratios (of the wall time, and of
the CPU time where both benches record it).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, replace

import numpy as np
import warp as wp

from softsim import protocol
from softsim.cable import MAX_PULL
from softsim.cli import add_sim_argument, settings_with
from softsim.device import add_device_argument, warp_device
from softsim.machine import cpu_model
from softsim.mesh import finger_mesh
from softsim.solver import KERNEL_CHOICES, FingerSimulator

__all__ = ["MOTIONS", "benchmark", "compare", "main"]

#: Cable signals: the datasets' babbling, or full pulls about five times faster.
MOTIONS = ("babbling", "fast")

#: The datasets' elasticities: 2 Young's moduli x 2 Poisson ratios.
ELASTICITIES = ((4e5, 0.3), (4e5, 0.45), (8e5, 0.3), (8e5, 0.45))


def _signals(batch: int, frames: int, fps: float, seed: int, motion: str) -> np.ndarray:
    """Cable shortening [m], float64 [batch, frames] (see the module docstring)."""
    rng = np.random.default_rng(seed)
    if motion == "babbling":
        ranges = protocol.MotionRanges()
        amp = rng.uniform(*ranges.amplitude, batch) * MAX_PULL
        freq = rng.uniform(*ranges.frequency, batch)
        phase = rng.uniform(0, 2 * np.pi, batch)
        families = protocol.TRAIN_FAMILIES
        out = np.empty((batch, frames))
        for k, fam in enumerate(families):
            i = np.arange(k, batch, len(families))
            out[i] = protocol.actuation(
                fam, amp[i], freq[i], phase[i], frames, fps, protocol.ProtocolConfig().ramp_s
            )
        return out
    if motion != "fast":
        raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
    t = np.arange(frames) / fps
    freq = rng.uniform(0.2, 1.0, (batch, 1))
    phase = rng.uniform(0, 2 * np.pi, (batch, 1))
    return MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * freq * t + phase))


@contextlib.contextmanager
def _kernel_timer(totals: dict[str, float]):
    """Accumulate the wall time of every ``wp.launch`` (and of every replay of a recorded
    one) by kernel name into ``totals``."""
    launch = wp.launch

    def add(name: str, seconds: float) -> None:
        totals[name] = totals.get(name, 0.0) + seconds

    def timed(kernel, *args, **kwargs):
        name = getattr(kernel, "key", str(kernel))
        t0 = time.perf_counter()
        out = launch(kernel, *args, **kwargs)
        if kwargs.get("record_cmd"):  # a recorded launch: time its replays
            replay = out.launch

            def timed_replay():
                t1 = time.perf_counter()
                replay()
                add(name, time.perf_counter() - t1)

            out.launch = timed_replay
        else:
            add(name, time.perf_counter() - t0)
        return out

    wp.launch = timed
    try:
        yield totals
    finally:
        wp.launch = launch


def _kernel_name(activity: str) -> str:
    """``"forward kernel band_cholesky_cuda_1a2b3c4d"`` -> ``"band_cholesky_cuda"``."""
    name = activity.split()[-1]
    head, _, tail = name.rpartition("_")
    return head if head and len(tail) == 8 and all(c in "0123456789abcdef" for c in tail) else name


def benchmark(
    batches: list[int],
    frames: int,
    device: str,
    resolution: int = 1,
    seed: int = 0,
    threads: int | None = None,
    band_solver: str = "auto",
    repeats: int = 1,
    profile: bool = False,
    motion: str = "babbling",
    sim_overrides: dict | None = None,
) -> dict:
    """Time ``run`` for each batch size; returns a JSON-ready dict. ``sim_overrides``
    replace :class:`SimConfig` defaults (on every device alike)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    mesh = finger_mesh(resolution=resolution)
    settings = settings_with(dict(sim_overrides or {}))
    if threads is not None:
        settings = replace(settings, cpu_threads=threads)
    sim = FingerSimulator(mesh, settings, device=device, band_solver=band_solver)
    cuda_profile = profile and sim.device.is_cuda
    if cuda_profile:  # kernel times come from CUDA activity timing, outside graphs
        profiled = FingerSimulator(
            mesh, replace(settings, cuda_graph=False), device=device, band_solver=band_solver
        )
    fps = 8.0
    rows = []
    for batch in batches:
        mats = np.array([ELASTICITIES[i % 4] for i in range(batch)])
        cable = _signals(batch, frames, fps, seed, motion)
        sim.run(mats[:, 0], mats[:, 1], cable[:, :1], fps=fps)  # warm-up: compile, settle
        walls, cpus = [], []
        kernel_s: dict[str, float] = collections.defaultdict(float)
        for _ in range(repeats):
            wp.synchronize_device(sim.device)
            with (
                _kernel_timer(kernel_s)
                if profile and not cuda_profile
                else contextlib.nullcontext()
            ):
                t0, c0 = time.perf_counter(), time.process_time()
                res = sim.run(mats[:, 0], mats[:, 1], cable, fps=fps)
                wp.synchronize_device(sim.device)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
            assert np.all(np.isfinite(res.keypoints))
        if cuda_profile:
            profiled.run(mats[:, 0], mats[:, 1], cable[:, :1], fps=fps)
            wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
            t0 = time.perf_counter()
            profiled.run(mats[:, 0], mats[:, 1], cable, fps=fps)
            profiled_wall = time.perf_counter() - t0
            for activity in wp.timing_end():
                kernel_s[_kernel_name(activity.name)] += activity.elapsed / 1000.0
        wall = min(walls)
        finger_seconds = batch * frames / fps
        iterations = int(res.newton_iterations.sum())
        elem_iters = mesh.num_tets * iterations
        row = {
            "batch": batch,
            "frames": frames,
            "wall_s": wall,
            "wall_s_all": walls,
            "cpu_s": min(cpus),
            "cpu_s_all": cpus,
            "finger_seconds_per_s": finger_seconds / wall,
            "finger_seconds_per_cpu_s": finger_seconds / min(cpus),
            "element_iterations_per_s": elem_iters / wall,
            "newton_iterations_per_step": iterations / (frames * int(res.substeps.sum())),
            "substeps_per_frame": float(res.substeps.mean()),
        }
        if profile:
            row["launch_fraction_of_wall"] = (
                sum(kernel_s.values()) / profiled_wall
                if cuda_profile
                else sum(kernel_s.values()) / sum(walls) / max(1, min(settings.cpu_threads, batch))
            )
            total = sum(kernel_s.values())
            row["kernel_share"] = {
                k: v / total for k, v in sorted(kernel_s.items(), key=lambda kv: -kv[1])
            }
        rows.append(row)
        print(
            f"B={batch:6d}  {wall:8.3f} s  {finger_seconds / wall:10.2f} finger-s/s  "
            f"{elem_iters / wall:.3e} element-iterations/s  "
            f"{finger_seconds / min(cpus):10.2f} finger-s per CPU-s",
            flush=True,
        )
        if profile:
            for k, v in row["kernel_share"].items():
                print(f"    {k:32s} {100 * v:5.1f} %")
    return {
        "device": str(sim.device),
        "device_name": sim.device.name,
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "warp_version": wp.__version__,
        "mesh": {"tets": mesh.num_tets, "vertices": mesh.num_vertices, "resolution": resolution},
        "bandwidth": sim.bandwidth,
        "band_solver": sim.band_solver,
        "motion": motion,
        "settings": asdict(settings),
        "results": rows,
    }


def compare(baseline: str, rounds: int, args: list[str]) -> dict:
    """Run this benchmark with ``args`` alternately with ``baseline``'s softsim package and
    this one, ``rounds`` times each; returns both runs per round and the speed ratios.
    The baseline's benchmark is ``softsim/tools/bench.py`` or, in copies older than the
    tools' folder, ``softsim/bench.py``."""
    for module in ("softsim.tools.bench", "softsim.bench"):
        source = os.path.join(baseline, *module.split(".")) + ".py"
        if os.path.isfile(source):
            break
    else:
        raise ValueError(
            "--baseline must be a directory holding softsim/tools/bench.py (or an older "
            f"softsim/bench.py), got {baseline!r}"
        )
    with open(source) as f:
        has_motion = '"--motion"' in f.read()
    if not has_motion and "--motion" in args:  # an older bench: it ran the fast signals
        i = args.index("--motion")
        if args[i + 1] != "fast":
            raise ValueError(
                f"--baseline {baseline!r} has a bench without --motion (it runs the fast "
                "signals only): compare with --motion fast"
            )
        args = args[:i] + args[i + 2 :]
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out: dict = {"baseline_dir": os.path.abspath(baseline), "rounds": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            entry = {}
            for name, root, bench in (
                ("baseline", baseline, module),
                ("current", here, "softsim.tools.bench"),
            ):
                path = os.path.join(tmp, f"{name}{r}.json")
                env = dict(os.environ)
                env["PYTHONPATH"] = os.pathsep.join([root, here, env.get("PYTHONPATH", "")])
                # cwd outside both trees: ``python -m`` puts the working directory first on
                # sys.path, where a checkout's softsim would shadow the baseline's
                subprocess.run(
                    [sys.executable, "-m", bench, "--json", path, *args],
                    env=env,
                    cwd=tmp,
                    check=True,
                )
                with open(path) as f:
                    entry[name] = json.load(f)
                entry[name]["softsim_dir"] = root
            pairs = list(
                zip(entry["baseline"]["results"], entry["current"]["results"], strict=True)
            )
            entry["speedup"] = {
                str(c["batch"]): c["finger_seconds_per_s"] / b["finger_seconds_per_s"]
                for b, c in pairs
            }
            if all("cpu_s" in b for b, _ in pairs):  # older benches time the wall only
                entry["speedup_cpu"] = {str(c["batch"]): b["cpu_s"] / c["cpu_s"] for b, c in pairs}
            print(
                f"round {r}: speed-up (current / baseline) {entry['speedup']}"
                + (f", in CPU time {entry['speedup_cpu']}" if "speedup_cpu" in entry else ""),
                flush=True,
            )
            out["rounds"].append(entry)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.tools.bench --help``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True, help="output JSON path")
    add_device_argument(p)
    p.add_argument("--batches", default="1,8,64", help="comma-separated batch sizes")
    p.add_argument(
        "--frames", type=int, default=100, help="output frames per trial (8 Hz; default 100)"
    )
    p.add_argument("--motion", default="babbling", choices=MOTIONS, help="cable signals")
    p.add_argument("--resolution", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="SimConfig.cpu_threads")
    p.add_argument("--band-solver", default="auto", choices=KERNEL_CHOICES)
    p.add_argument("--repeats", type=int, default=1, help="timed runs per batch (best kept)")
    p.add_argument("--profile", action="store_true", help="per-kernel wall-time fractions")
    p.add_argument("--baseline", default=None, help="directory of a softsim copy to compare with")
    p.add_argument("--rounds", type=int, default=3, help="baseline/current rounds (--baseline)")
    add_sim_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    p = build_parser()
    a = p.parse_args(argv)
    batches = [int(b) for b in a.batches.split(",") if b]
    if not batches or min(batches) < 1:
        raise ValueError(f"--batches must be positive integers, got {a.batches!r}")
    if a.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {a.frames}")
    if a.threads is not None and a.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {a.threads}")
    if a.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {a.repeats}")
    if a.baseline is not None:
        if a.rounds < 1:
            raise ValueError(f"--rounds must be >= 1, got {a.rounds}")
        common = ["--device", warp_device(a.device), "--batches", a.batches]
        common += ["--frames", str(a.frames)]
        common += ["--motion", a.motion]
        common += ["--resolution", str(a.resolution), "--seed", str(a.seed)]
        if a.threads is not None:  # only for baselines whose bench has --threads
            common += ["--threads", str(a.threads)]
        for key, value in a.sim:  # likewise --sim
            common += ["--sim", f"{key}={value}"]
        out = compare(a.baseline, a.rounds, common)
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
        return 0
    out = benchmark(
        batches,
        a.frames,
        warp_device(a.device),
        a.resolution,
        a.seed,
        threads=a.threads,
        band_solver=a.band_solver,
        repeats=a.repeats,
        profile=a.profile,
        motion=a.motion,
        sim_overrides=dict(a.sim),
    )
    with open(a.json, "w") as f:
        json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
