"""Simulator throughput: finger-seconds per wall-second and element-iterations per second.

    python -m softsim.bench --json out.json [--device cpu|cuda] [--batches 1,8,64]

Each batch size runs a warm-up trial (kernel compilation, settling) and then
times ``FingerSimulator.run`` on fingers with the datasets' four
elasticities and smooth random cable signals. An element-iteration is one
element visited by one Newton iteration (forces, Hessian, assembly) of one
substep of one finger.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict

import numpy as np
import warp as wp

from softsim.cable import MAX_PULL
from softsim.mesh import finger_mesh
from softsim.solver import FingerSimulator, SimSettings

__all__ = ["benchmark", "main"]

#: The datasets' elasticities: 2 Young's moduli x 2 Poisson ratios.
ELASTICITIES = ((4e5, 0.3), (4e5, 0.45), (8e5, 0.3), (8e5, 0.45))


def _signals(batch: int, frames: int, fps: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    freq = rng.uniform(0.2, 1.0, (batch, 1))
    phase = rng.uniform(0, 2 * np.pi, (batch, 1))
    return MAX_PULL * 0.5 * (1 - np.cos(2 * np.pi * freq * t + phase))


def benchmark(
    batches: list[int], frames: int, device: str, resolution: int = 1, seed: int = 0
) -> dict:
    """Time ``run`` for each batch size; returns a JSON-ready dict."""
    mesh = finger_mesh(resolution=resolution)
    settings = SimSettings()
    sim = FingerSimulator(mesh, settings, device=device)
    fps = 8.0
    rows = []
    for batch in batches:
        mats = np.array([ELASTICITIES[i % 4] for i in range(batch)])
        cable = _signals(batch, frames, fps, seed)
        sim.run(mats[:, 0], mats[:, 1], cable[:, :1], fps=fps)  # warm-up: compile, settle
        wp.synchronize_device(sim.device)
        t0 = time.perf_counter()
        res = sim.run(mats[:, 0], mats[:, 1], cable, fps=fps)
        wall = time.perf_counter() - t0
        assert np.all(np.isfinite(res.keypoints))
        finger_seconds = batch * frames / fps
        elem_iters = batch * mesh.num_tets * frames * settings.substeps * settings.iterations
        rows.append(
            {
                "batch": batch,
                "frames": frames,
                "wall_s": wall,
                "finger_seconds_per_s": finger_seconds / wall,
                "element_iterations_per_s": elem_iters / wall,
            }
        )
        print(
            f"B={batch:6d}  {wall:8.3f} s  {finger_seconds / wall:10.2f} finger-s/s  "
            f"{elem_iters / wall:.3e} element-iterations/s",
            flush=True,
        )
    return {
        "device": str(sim.device),
        "device_name": sim.device.name,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "warp_version": wp.__version__,
        "mesh": {"tets": mesh.num_tets, "vertices": mesh.num_vertices, "resolution": resolution},
        "bandwidth": sim.bandwidth,
        "settings": asdict(settings),
        "results": rows,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True, help="output JSON path")
    p.add_argument("--device", default="cpu")
    p.add_argument("--batches", default="1,8,64", help="comma-separated batch sizes")
    p.add_argument("--frames", type=int, default=16, help="output frames per trial (8 Hz)")
    p.add_argument("--resolution", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    batches = [int(b) for b in a.batches.split(",") if b]
    if not batches or min(batches) < 1:
        raise ValueError(f"--batches must be positive integers, got {a.batches!r}")
    if a.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {a.frames}")
    out = benchmark(batches, a.frames, a.device, a.resolution, a.seed)
    with open(a.json, "w") as f:
        json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
