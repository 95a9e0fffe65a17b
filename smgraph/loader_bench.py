"""Benchmark: one epoch of window batches from three loaders on the same data.

- ``native``: :class:`smgraph.loader.WindowLoader` (Rust gather, GIL released);
- ``numpy``: the same epoch order gathered with vectorised numpy fancy indexing
  (one indexing expression per array and batch, then a contiguous transpose);
- ``dataloader``: a straightforward per-item :class:`torch.utils.data.Dataset`
  with :class:`torch.utils.data.DataLoader` (``num_workers=0``, default collate).

Each method runs ``repeats`` epochs, round-robin with the others, and keeps its
fastest: on a shared machine all methods then see the same load.

Every method yields the same tensors (checked on the first batch) for each
batch size, with and without node permutations; the report gives batches/s,
windows/s, output bytes/s and the ratios native/dataloader and native/numpy,
all measured in the same run. ``--criterion target/criterion`` adds the Rust
``cargo bench`` results (gather vs memcpy) to the JSON.

    python -m smgraph.loader_bench --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from smgraph import _native
from smgraph.loader import WindowLoader


@dataclass(frozen=True)
class BenchConfig:
    """Sizes of the synthetic data (the paper's by default) and of the runs."""

    samples: int = 1080
    frames: int = 100
    nodes: int = 12
    dim: int = 3
    features: int = 4
    window: int = 15
    batch_sizes: tuple[int, ...] = (32, 128, 1024)
    repeats: int = 3
    max_batches: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("samples", "frames", "nodes", "dim", "features", "window", "repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.window > self.frames:
            raise ValueError(f"window must be in 1..={self.frames} (frames), got {self.window}")
        if not self.batch_sizes or min(self.batch_sizes) < 1:
            raise ValueError(f"batch_sizes must be >= 1, got {self.batch_sizes}")
        if self.max_batches is not None and self.max_batches < 1:
            raise ValueError(f"max_batches must be >= 1 or None, got {self.max_batches}")


class PerItemWindows(Dataset):
    """The straightforward baseline: one window per ``__getitem__``."""

    def __init__(
        self, positions: np.ndarray, actions: np.ndarray, windows: np.ndarray, length: int
    ):
        self.positions, self.actions, self.windows, self.length = (
            positions,
            actions,
            windows,
            length,
        )

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor | int]:
        s, t = (int(v) for v in self.windows[i])
        pos = self.positions[s, t : t + self.length].transpose(1, 0, 2)  # [N, L, D]
        return {
            "positions": torch.from_numpy(np.ascontiguousarray(pos)),
            "actions": torch.from_numpy(self.actions[s, t : t + self.length]),
            "sample": s,
            "start": t,
        }


def numpy_epoch(
    positions: np.ndarray,
    actions: np.ndarray,
    windows: np.ndarray,
    order: np.ndarray,
    length: int,
    batch_size: int,
    perms: Callable[[int, int], np.ndarray] | None,
) -> Iterator[dict[str, torch.Tensor]]:
    """Batches by numpy fancy indexing: positions [B, N, L, D], actions [B, L, F]."""
    offsets = np.arange(length)
    for k in range(0, len(order), batch_size):
        idx = order[k : k + batch_size]
        s, t = windows[idx, 0], windows[idx, 1]
        frames = t[:, None] + offsets  # [B, L]
        if perms is None:
            pos = positions[s[:, None], frames]  # [B, L, N, D]
        else:
            p = perms(len(idx), k)
            pos = positions[s[:, None, None], frames[:, :, None], p[:, None, :]]
        yield {
            "positions": torch.from_numpy(np.ascontiguousarray(pos.transpose(0, 2, 1, 3))),
            "actions": torch.from_numpy(actions[s[:, None], frames]),
            "sample": torch.from_numpy(s),
            "start": torch.from_numpy(t),
        }


def time_epoch(batches: Iterator[object], limit: int | None) -> tuple[int, float]:
    """Consume up to ``limit`` batches; (count, seconds)."""
    count = 0
    t0 = time.perf_counter()
    for _ in batches:
        count += 1
        if limit is not None and count >= limit:
            break
    return count, time.perf_counter() - t0


def make_data(cfg: BenchConfig) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(cfg.seed)
    shape = (cfg.samples, cfg.frames, cfg.nodes, cfg.dim)
    positions = rng.standard_normal(shape, dtype=np.float32)
    actions = rng.standard_normal((cfg.samples, cfg.frames, cfg.features), dtype=np.float32)
    return positions, actions


def check_agreement(positions: np.ndarray, window: int, native, numpy_b, loader_b) -> None:
    """The methods' first batches hold the same windows (the DataLoader draws its own
    order, so its items are checked against the stored trajectories)."""
    if not (
        torch.equal(native.positions, numpy_b["positions"])
        and torch.equal(native.actions, numpy_b["actions"])
    ):
        raise AssertionError("native and numpy batches differ")
    if loader_b is None:
        return
    for k in range(len(loader_b["sample"])):
        s, t = int(loader_b["sample"][k]), int(loader_b["start"][k])
        want = torch.from_numpy(positions[s, t : t + window].transpose(1, 0, 2).copy())
        if not torch.equal(loader_b["positions"][k], want):
            raise AssertionError("dataloader item differs from its stored window")


def run(cfg: BenchConfig) -> dict:
    """Time every method for every batch size; the JSON-ready report."""
    positions, actions = make_data(cfg)
    results = []
    ratios = {}
    for b in cfg.batch_sizes:
        for permute in (False, True):
            loader = WindowLoader(
                positions, actions, cfg.window, b, permute_nodes=permute, seed=cfg.seed
            )
            windows = loader.windows
            order = loader.order(0)
            perms = (
                (lambda rows, first: _native.node_permutations(rows, cfg.nodes, cfg.seed, 0, first))
                if permute
                else None
            )
            methods: dict[str, Callable[[], Iterator[object]]] = {
                "native": lambda loader=loader: loader.epoch(0),
                "numpy": lambda order=order, windows=windows, b=b, perms=perms: numpy_epoch(
                    positions, actions, windows, order, cfg.window, b, perms
                ),
            }
            if not permute:
                dataset = PerItemWindows(positions, actions, windows, cfg.window)
                gen = torch.Generator().manual_seed(cfg.seed)
                methods["dataloader"] = lambda dataset=dataset, b=b, gen=gen: iter(
                    DataLoader(dataset, batch_size=b, shuffle=True, num_workers=0, generator=gen)
                )
            first_native = next(loader.epoch(0))
            first_numpy = next(
                numpy_epoch(positions, actions, windows, order, cfg.window, b, perms)
            )
            first_loader = next(methods["dataloader"]()) if "dataloader" in methods else None
            check_agreement(positions, cfg.window, first_native, first_numpy, first_loader)

            # Round-robin repeats: on a shared machine every method sees the same load.
            times: dict[str, list[float]] = {name: [] for name in methods}
            counts: dict[str, int] = {}
            for _ in range(cfg.repeats):
                for name, make in methods.items():
                    counts[name], seconds = time_epoch(make(), cfg.max_batches)
                    times[name].append(seconds)
            rates = {}
            for name in methods:
                count, best = counts[name], min(times[name])
                windows_done = min(count * b, len(order))
                out_bytes = (
                    windows_done
                    * 4
                    * (cfg.nodes * cfg.window * cfg.dim + cfg.window * cfg.features)
                )
                rates[name] = count / best
                results.append(
                    {
                        "method": name,
                        "batch_size": b,
                        "permute_nodes": permute,
                        "batches": count,
                        "seconds_best": best,
                        "seconds_median": statistics.median(times[name]),
                        "batches_per_s": count / best,
                        "windows_per_s": windows_done / best,
                        "output_bytes_per_s": out_bytes / best,
                    }
                )
                print(
                    f"B={b:5d} permute={permute!s:5} {name:10s} {count:6d} batches "
                    f"{best:8.4f} s {count / best:10.1f} batches/s "
                    f"{windows_done / best:11.0f} windows/s"
                )
            key = f"B={b}" + (",permuted" if permute else "")
            ratios[key] = {"native_over_numpy": rates["native"] / rates["numpy"]}
            if "dataloader" in rates:
                ratios[key]["native_over_dataloader"] = rates["native"] / rates["dataloader"]
    return {
        "config": asdict(cfg),
        "machine": machine(),
        "results": results,
        "ratios": ratios,
    }


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "native_threads": _native.num_threads(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
    }


def criterion_results(root: Path) -> dict:
    """Every ``cargo bench`` result under ``root`` (median time per iteration, robust to a
    busy machine, and the throughput at that median) and the gather/memcpy ratios."""
    benches = {}
    for path in sorted(root.glob("**/new/benchmark.json")):
        meta = json.loads(path.read_text())
        est = json.loads((path.parent / "estimates.json").read_text())
        median_ns = est["median"]["point_estimate"]
        entry = {"median_ns": median_ns, "mean_ns": est["mean"]["point_estimate"]}
        throughput = meta.get("throughput") or {}
        if "Bytes" in throughput:
            entry["bytes_per_s"] = throughput["Bytes"] / (median_ns * 1e-9)
        if "Elements" in throughput:
            entry["elements_per_s"] = throughput["Elements"] / (median_ns * 1e-9)
        benches[meta["full_id"]] = entry
    ratios = {}
    for full_id, entry in benches.items():
        group, name, *rest = full_id.split("/")
        if group != "gather" or name == "memcpy" or not rest:
            continue
        memcpy = benches.get(f"gather/memcpy/{rest[0]}")
        if memcpy and "bytes_per_s" in entry:
            ratios[f"{name}/B={rest[0]}_over_memcpy"] = entry["bytes_per_s"] / memcpy["bytes_per_s"]
    out = {"benchmarks": benches, "gather_over_memcpy": ratios}
    side = root / "side_by_side.json"
    if side.exists():
        out["side_by_side"] = json.loads(side.read_text())
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m smgraph.loader_bench --help``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path, help="write the report here")
    p.add_argument("--samples", type=int, default=BenchConfig.samples)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=list(BenchConfig.batch_sizes))
    p.add_argument("--repeats", type=int, default=BenchConfig.repeats)
    p.add_argument("--max-batches", type=int, default=None, help="stop each epoch early")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--criterion", type=Path, help="cargo bench output, e.g. target/criterion")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = build_parser()
    args = parser.parse_args(argv)
    cfg = BenchConfig(
        samples=args.samples,
        batch_sizes=tuple(args.batch_sizes),
        repeats=args.repeats,
        max_batches=args.max_batches,
        seed=args.seed,
    )
    report = run(cfg)
    if args.criterion is not None:
        report["criterion"] = criterion_results(args.criterion)
    print(json.dumps(report["ratios"], indent=2))
    if "criterion" in report:
        print(json.dumps(report["criterion"]["gather_over_memcpy"], indent=2))
        for row in report["criterion"].get("side_by_side", {}).get("rows", []):
            print(
                f"side by side B={row['batch_size']:5d} {row['pool']:8s} {row['name']:14s} "
                f"{row['best_bytes_per_s'] / 1e9:7.2f} GB/s {row['over_memcpy']:.2f}x memcpy"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
