"""Time another revision of the NRI model or of its inference snapshot beside this one.

    git show REV:smgraph/models/nri.py > old_nri.py
    python scripts/ab_bench.py --nri old_nri.py --repeats 100 --json ab.json
    git show REV:smgraph/models/nri_inference.py > old_inference.py
    python scripts/ab_bench.py --inference old_inference.py --profile --json ab.json

``--nri``: the NRI variants of ``smgraph.bench``'s table built from the old file's
``NRIModel`` with this revision's weights, interleaved pass by pass with this revision's
model in one process (one thread): per variant both median wall / CPU ms, the CPU
speed-up and the largest relative difference of the predictions (report key
``against``). ``--inference``: the old file's ``RNNInference`` in every precision as
"previous <precision>" rows beside this revision's ``for_inference`` options and the
float32 model, in ``smgraph.bench --inference``'s section (report key ``inference``,
with ``previous`` naming the file). The old file is imported under a private module name,
so it must import only what this tree still has.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import torch

from smgraph.bench import (
    BenchConfig,
    add_bench_arguments,
    bench_config,
    bench_input,
    interleaved,
    machine,
    print_inference,
    random_model,
    run_inference,
    table_variants,
    write_report,
)


def load_module(path: Path, name: str) -> ModuleType:
    """Import the Python file ``path`` as module ``name``; ``ValueError`` when it is not a file."""
    if not path.is_file():
        raise ValueError(f"no such file {str(path)!r}")
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"{str(path)!r} is not a Python file")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def run_against(reference: Path, bc: BenchConfig) -> list[dict[str, Any]]:
    """NRI variants of ``reference`` (a copy of nri.py) vs this revision's, interleaved.

    Both get the same weights and inputs; each repeat times one pass of each, the order
    alternating. Returns per variant the median wall / CPU ms of both, the CPU speed-up
    and the largest |new - reference| / max |reference| of the predictions.
    """
    ref_mod = load_module(reference, "_nri_reference")
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    try:
        for label, cfg, edge_source, _ in table_variants(bc):
            if not cfg.name.startswith("nri"):
                continue
            new = random_model(cfg, bc.seed).eval()
            ref = ref_mod.NRIModel(cfg).eval()
            ref.load_state_dict(new.state_dict())
            inp = bench_input(new, cfg, edge_source, bc)
            with torch.inference_mode():
                p_ref = ref(inp, bc.steps, edge_source=edge_source).predictions
                p_new = new(inp, bc.steps, edge_source=edge_source).predictions
            diff = ((p_new - p_ref).abs().max() / p_ref.abs().max()).item()
            times = interleaved(
                {
                    "reference": lambda ref=ref, inp=inp, s=edge_source: ref(inp, bc.steps, s),
                    "new": lambda new=new, inp=inp, s=edge_source: new(inp, bc.steps, s),
                },
                bc,
            )
            row: dict[str, Any] = {"model": label, "max_rel_diff": diff}
            for key, (wall, cpu) in times.items():
                row[f"{key}_median_ms"] = round(statistics.median(wall), 4)
                row[f"{key}_cpu_median_ms"] = round(statistics.median(cpu), 4)
            row["cpu_speedup"] = round(row["reference_cpu_median_ms"] / row["new_cpu_median_ms"], 3)
            rows.append(row)
    finally:
        torch.set_num_threads(threads_before)
    return rows


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python scripts/ab_bench.py --help``)."""
    parser = argparse.ArgumentParser(
        prog="python scripts/ab_bench.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(parser)
    parser.add_argument("--nri", type=Path, default=None, help="another nri.py to time")
    parser.add_argument(
        "--inference", type=Path, default=None, help="another nri_inference.py to time"
    )
    parser.add_argument("--profile", action="store_true", help="with --inference: top ops")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point: exit code 0, or 2 for a bad option or file."""
    parser = build_parser()
    args = parser.parse_args(argv)
    bc = bench_config(parser, args)
    if args.nri is None and args.inference is None:
        parser.error("name --nri, --inference or both")
    for path in (args.nri, args.inference):
        if path is not None and not path.is_file():
            parser.error(f"no such file {str(path)!r}")
    report: dict[str, Any] = {
        "benchmark": "scripts/ab_bench.py: another revision beside this one, one hand",
        "settings": bc.__dict__ | {"batch": 1, "threads": 1},
        "machine": machine(),
    }
    if args.nri is not None:
        rows = run_against(args.nri, bc)
        report["against"] = {"reference": str(args.nri), "results": rows}
        for r in rows:
            print(
                f"{r['model']:48s} reference {r['reference_cpu_median_ms']:8.3f} cpu ms, "
                f"new {r['new_cpu_median_ms']:8.3f}: {r['cpu_speedup']:.3f}x "
                f"(max rel diff {r['max_rel_diff']:.1e})"
            )
    if args.inference is not None:
        old = load_module(args.inference, "_nri_inference_reference")
        report["inference"] = run_inference(
            bc,
            args.trained_steps,
            profile=args.profile,
            extra_variants=lambda model, precisions: {
                f"previous {p}": old.RNNInference(model, p) for p in precisions
            },
        )
        report["inference"]["previous"] = str(args.inference)
        print_inference(report["inference"])
    write_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
