"""Inference-time benchmark of every model for one hand, beside the paper's Table VII.

    python -m smgraph.bench --json out.json

One window (B = 1, N = 12 nodes, F = 4 fingers), ``steps`` = 10 predicted
frames, ``torch.set_num_threads(1)``, eval mode, ``torch.inference_mode()``;
the median wall time (and thread CPU time, which excludes time the process
waits for a core on a shared machine) of ``repeats`` forward passes after
``warmup`` passes.
Random weights: inference time does not depend on training. NRI variants are
timed end to end (encoder + decoder, edges inferred) and decoder-only (edges
given, as when a graph inferred once is reused for many rollouts).

``--against PATH`` also times the NRI variants of another revision of
``smgraph/models/nri.py`` (e.g. ``git show REV:smgraph/models/nri.py > old.py``)
with the same weights, interleaved pass by pass in this process, and reports the
largest relative difference of their predictions.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from smgraph.models import ModelConfig, ModelInput, build_model

__all__ = [
    "PAPER_TABLE_VII_MS",
    "BenchConfig",
    "hand_edges",
    "main",
    "run_against",
    "run_bench",
]

# Iteration time (ms) of the paper's Table VII, one core of an i7 2.6 GHz.
PAPER_TABLE_VII_MS: dict[str, float] = {
    "mlp": 0.164,
    "nri-mlp": 99.8,
    "nri-rnn": 643.0,
    "lstm": 666.0,
}


@dataclass
class BenchConfig:
    """n_nodes, n_actions, steps: the window; repeats, warmup: timing; seed: weights/inputs."""

    n_nodes: int = 12
    n_actions: int = 4
    steps: int = 10
    repeats: int = 50
    warmup: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        for field in ("n_nodes", "n_actions", "steps", "repeats", "warmup"):
            value = getattr(self, field)
            lo = 0 if field == "warmup" else (2 if field == "n_nodes" else 1)
            if not isinstance(value, int) or value < lo:
                raise ValueError(f"BenchConfig.{field} must be an int >= {lo}, got {value!r}")


def hand_edges(n_nodes: int, n_fingers: int) -> torch.Tensor:
    """Edge labels [1, N, N] of fingers as chains: node i -> i+1 (and back) within a finger.

    Nodes are split into ``n_fingers`` consecutive chains; type 1 = edge, 0 = no edge.
    """
    edges = torch.zeros(1, n_nodes, n_nodes, dtype=torch.long)
    per = max(1, n_nodes // n_fingers)
    for i in range(n_nodes - 1):
        if (i + 1) % per != 0:
            edges[0, i, i + 1] = edges[0, i + 1, i] = 1
    return edges


def _variants(bc: BenchConfig) -> list[tuple[str, ModelConfig, str]]:
    base = {"n_nodes": bc.n_nodes, "n_actions": bc.n_actions}
    out: list[tuple[str, ModelConfig, str]] = []
    for name in ("last", "linear", "mlp", "lstm"):
        out.append((name, ModelConfig(name=name, **base), "inferred"))
    for name in ("nri-mlp", "nri-rnn"):
        out.append((name, ModelConfig(name=name, **base), "inferred"))
        out.append((f"{name} decoder-only", ModelConfig(name=name, **base), "true"))
        h256 = ModelConfig(name=name, decoder_hidden=256, **base)
        out.append((f"{name} H=256", h256, "inferred"))
        sparse = ModelConfig(name=name, decoder_hidden=256, skip_first=True, **base)
        out.append((f"{name} H=256 skip_first hand-graph decoder-only", sparse, "true"))
    return out


def _time_model(
    model, inp: ModelInput, steps: int, edge_source: str, bc: BenchConfig
) -> tuple[list[float], list[float]]:
    """Wall and thread-CPU times (ms) of ``repeats`` forward passes after ``warmup``."""
    wall, cpu = [], []
    with torch.inference_mode():
        for _ in range(bc.warmup):
            model(inp, steps, edge_source=edge_source)
        for _ in range(bc.repeats):
            c0, t0 = time.thread_time(), time.perf_counter()
            model(inp, steps, edge_source=edge_source)
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def run_bench(bc: BenchConfig) -> dict[str, Any]:
    """Time every variant; returns the JSON-ready result dict."""
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        results = []
        edges = hand_edges(bc.n_nodes, bc.n_actions)
        for label, cfg, edge_source in _variants(bc):
            torch.manual_seed(bc.seed)
            model = build_model(cfg).eval()
            g = torch.Generator().manual_seed(bc.seed)
            length = model.burn_in + bc.steps
            lc = cfg.encoder_frames
            inp = ModelInput(
                positions=torch.randn(1, bc.n_nodes, length, cfg.n_dims, generator=g),
                actions=torch.randn(1, length, bc.n_actions, generator=g),
                context_positions=(
                    torch.randn(1, bc.n_nodes, lc, cfg.n_dims, generator=g)
                    if edge_source == "inferred" and model.uses_encoder
                    else None
                ),
                context_actions=(
                    torch.randn(1, lc, bc.n_actions, generator=g)
                    if edge_source == "inferred" and model.uses_encoder
                    else None
                ),
                edges=edges if edge_source == "true" else None,
            )
            times, cpu = _time_model(model, inp, bc.steps, edge_source, bc)
            median = statistics.median(times)
            paper = PAPER_TABLE_VII_MS.get(label)
            results.append(
                {
                    "model": label,
                    "name": cfg.name,
                    "edge_source": edge_source,
                    "burn_in": model.burn_in,
                    "parameters": sum(p.numel() for p in model.parameters()),
                    "median_ms": round(median, 4),
                    "min_ms": round(min(times), 4),
                    "p90_ms": round(sorted(times)[int(0.9 * (len(times) - 1))], 4),
                    "cpu_median_ms": round(statistics.median(cpu), 4),
                    "paper_ms": paper,
                    "paper_over_ours": float(f"{paper / median:.3g}") if paper else None,
                    "config": dataclasses.asdict(cfg),
                }
            )
    finally:
        torch.set_num_threads(threads_before)
    return {
        "benchmark": "smgraph.bench inference time, one hand",
        "settings": dataclasses.asdict(bc) | {"batch": 1, "threads": 1},
        "machine": {
            "processor": _cpu_name(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "logical_cpus": os.cpu_count(),
            "load_average_1_5_15": _loadavg(),
        },
        "paper_table_vii_ms": PAPER_TABLE_VII_MS,
        "paper_machine": "one core of an i7 2.6 GHz",
        "results": results,
    }


def _bench_input(model, cfg: ModelConfig, edge_source: str, bc: BenchConfig) -> ModelInput:
    g = torch.Generator().manual_seed(bc.seed)
    length = model.burn_in + bc.steps
    lc = cfg.encoder_frames
    with_context = edge_source == "inferred" and model.uses_encoder
    return ModelInput(
        positions=torch.randn(1, bc.n_nodes, length, cfg.n_dims, generator=g),
        actions=torch.randn(1, length, bc.n_actions, generator=g),
        context_positions=(
            torch.randn(1, bc.n_nodes, lc, cfg.n_dims, generator=g) if with_context else None
        ),
        context_actions=torch.randn(1, lc, bc.n_actions, generator=g) if with_context else None,
        edges=hand_edges(bc.n_nodes, bc.n_actions) if edge_source == "true" else None,
    )


def run_against(reference: Path, bc: BenchConfig) -> list[dict[str, Any]]:
    """NRI variants of ``reference`` (a copy of nri.py) vs this one, interleaved.

    Both get the same weights and inputs; each repeat times one pass of each, in
    alternating order. Returns per variant the median wall / CPU ms of both and the
    largest |new - reference| / max |reference| of the predictions.
    """
    if not Path(reference).is_file():
        raise ValueError(f"--against must name an existing nri.py copy, got {str(reference)!r}")
    spec = importlib.util.spec_from_file_location("_nri_reference", reference)
    if spec is None or spec.loader is None:
        raise ValueError(f"--against must be a Python file, got {str(reference)!r}")
    ref_mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = ref_mod  # dataclasses look their module up
    spec.loader.exec_module(ref_mod)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    try:
        for label, cfg, edge_source in _variants(bc):
            if not cfg.name.startswith("nri"):
                continue
            torch.manual_seed(bc.seed)
            new = build_model(cfg).eval()
            ref = ref_mod.NRIModel(cfg).eval()
            ref.load_state_dict(new.state_dict())
            inp = _bench_input(new, cfg, edge_source, bc)
            wall: dict[str, list[float]] = {"reference": [], "new": []}
            cpu: dict[str, list[float]] = {"reference": [], "new": []}
            with torch.inference_mode():
                p_ref = ref(inp, bc.steps, edge_source=edge_source).predictions
                p_new = new(inp, bc.steps, edge_source=edge_source).predictions
                diff = ((p_new - p_ref).abs().max() / p_ref.abs().max()).item()
                pair = [("reference", ref), ("new", new)]
                for i in range(bc.warmup + bc.repeats):
                    for key, model in pair if i % 2 else pair[::-1]:
                        c0, t0 = time.thread_time(), time.perf_counter()
                        model(inp, bc.steps, edge_source=edge_source)
                        if i >= bc.warmup:
                            wall[key].append((time.perf_counter() - t0) * 1e3)
                            cpu[key].append((time.thread_time() - c0) * 1e3)
            row: dict[str, Any] = {"model": label, "max_rel_diff": diff}
            for key in ("reference", "new"):
                row[f"{key}_median_ms"] = round(statistics.median(wall[key]), 4)
                row[f"{key}_cpu_median_ms"] = round(statistics.median(cpu[key]), 4)
            row["cpu_speedup"] = round(row["reference_cpu_median_ms"] / row["new_cpu_median_ms"], 3)
            rows.append(row)
    finally:
        torch.set_num_threads(threads_before)
    return rows


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _table(report: dict[str, Any]) -> str:
    head = f"{'model':48s} {'median ms':>10s} {'cpu ms':>8s} {'paper ms':>9s} {'paper/ours':>10s}"
    lines = [head]
    for r in report["results"]:
        paper = "" if r["paper_ms"] is None else f"{r['paper_ms']:g}"
        ratio = "" if r["paper_over_ours"] is None else f"{r['paper_over_ours']:g}x"
        lines.append(
            f"{r['model']:48s} {r['median_ms']:10.3f} {r['cpu_median_ms']:8.3f} "
            f"{paper:>9s} {ratio:>10s}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m smgraph.bench", description=__doc__)
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    parser.add_argument("--repeats", type=int, default=BenchConfig.repeats)
    parser.add_argument("--warmup", type=int, default=BenchConfig.warmup)
    parser.add_argument("--steps", type=int, default=BenchConfig.steps)
    parser.add_argument("--nodes", type=int, default=BenchConfig.n_nodes)
    parser.add_argument("--seed", type=int, default=BenchConfig.seed)
    parser.add_argument(
        "--against", type=Path, default=None, help="another nri.py to time side by side"
    )
    args = parser.parse_args(argv)
    bc = BenchConfig(
        n_nodes=args.nodes,
        steps=args.steps,
        repeats=args.repeats,
        warmup=args.warmup,
        seed=args.seed,
    )
    report = run_bench(bc)
    if args.against is not None:
        report["against"] = {
            "reference": str(args.against),
            "results": run_against(args.against, bc),
        }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(_table(report))
    for r in report.get("against", {}).get("results", []):
        print(
            f"{r['model']:48s} reference {r['reference_cpu_median_ms']:8.3f} cpu ms, "
            f"new {r['new_cpu_median_ms']:8.3f}: {r['cpu_speedup']:.3f}x "
            f"(max rel diff {r['max_rel_diff']:.1e})"
        )
    return report


if __name__ == "__main__":
    main()
