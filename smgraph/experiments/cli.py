"""The command line: ``python -m smgraph.experiments paper | plan | report``.

:func:`build_parser` builds the parser, :func:`main` runs a command and returns the
exit status (0, or 2 with a message on stderr for bad settings or missing stores).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from smgraph.config import PROTOCOLS
from smgraph.experiments.cache import run_dir, train_config
from smgraph.experiments.plan import plan_evaluations
from smgraph.experiments.runner import RESULTS_FILE, run_paper
from smgraph.experiments.settings import OVERRIDES, ExperimentConfig, settings_plan
from smgraph.report import write_report
from softsim.device import add_device_argument

__all__ = ["build_parser", "main", "print_plan", "settings_from_args"]


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from exc
    if not values:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return values


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m smgraph.experiments`` and its three commands."""
    p = argparse.ArgumentParser(
        prog="python -m smgraph.experiments",
        description="Reproduce the Sensorimotor Graph paper's experiments with a generated report.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--data",
            type=Path,
            default=Path("data"),
            help="directory of the zarr stores (generated when missing)",
        )
        sp.add_argument("--out", type=Path, default=Path("results"), help="results directory")
        sp.add_argument(
            "--quick",
            action="store_true",
            help="tiny data, tiny models, few epochs: a few-minute look",
        )
        sp.add_argument(
            "--seeds", type=int, default=None, help="number of seeds (default 3, quick 1)"
        )
        add_device_argument(sp)
        sp.add_argument(
            "--jobs", type=int, default=1, help="runs trained at once, one process each (default 1)"
        )
        sp.add_argument(
            "--protocol",
            default="paper",
            choices=PROTOCOLS,
            help="training protocol of the paper's tables: paper (the authors' budget, the "
            "default) or dense (every window of every hand an epoch)",
        )
        sp.add_argument("--tf32", action="store_true", help="TF32 matrix products on CUDA")
        sp.add_argument(
            "--time-budget",
            type=float,
            default=None,
            help="seconds after which no run or evaluation starts (a running one stops at its "
            "next epoch); the report shows what finished, the same command continues",
        )
        sp.add_argument(
            "--train-subset", type=int, default=None, help="train every run on the first K hands"
        )
        sp.add_argument(
            "--cpu-models",
            default="",
            help="comma-separated models trained on the CPU whatever --device says (on a GPU "
            "machine: the small baselines, e.g. last,linear,mlp)",
        )
        sp.add_argument(
            "--skip-models",
            default="",
            help="comma-separated models whose runs this call does not train or evaluate "
            "(their cells stay pending; e.g. lstm-paper, left for a machine with time for it)",
        )
        overrides = {
            "epochs": "most epochs per run (default: the training default, 100; quick 3)",
            "max-train-batches": "training batches per epoch at most (a budget; default all)",
            "hidden": "every hidden width (default: the models' own)",
            "batch-size": "training batch size (default 32)",
            "patience": "early-stopping patience in epochs (default 20)",
            "configs": "training configurations when generating (default 30)",
            "elasticities": "training elasticities when generating (default 4)",
            "draws": "motion draws when generating (default 3)",
            "long-steps": "predicted steps of the long test (default 25)",
            "bench-repeats": "timed passes per model in Table VI",
            "threads": "torch threads for training and evaluation",
        }
        for name, text in overrides.items():
            sp.add_argument(f"--{name}", type=int, default=None, help=text)
        sp.add_argument(
            "--prediction-steps",
            type=_ints,
            default=None,
            help="Table V's training lengths, comma-separated (default 5,10,15,20,25)",
        )
        sp.add_argument("--no-bench", action="store_true", help="leave out Table VI")
        sp.add_argument(
            "--no-generate", action="store_true", help="fail instead of generating missing stores"
        )

    common(sub.add_parser("paper", help="run (or resume) every experiment and write the report"))
    common(sub.add_parser("plan", help="print every run and evaluation of the plan"))
    rep = sub.add_parser("report", help="rebuild REPORT.md and figures from results.json")
    rep.add_argument("--out", type=Path, default=Path("results"))
    return p


def settings_from_args(args: argparse.Namespace) -> ExperimentConfig:
    """The :class:`ExperimentConfig` of parsed ``paper`` / ``plan`` arguments."""
    kw: dict[str, Any] = {
        "data": args.data,
        "out": args.out,
        "quick": args.quick,
        "seeds": args.seeds,
        "device": args.device,
        "bench": not args.no_bench,
        "bench_repeats": args.bench_repeats,
        "threads": args.threads,
        "jobs": args.jobs,
        "generate": not args.no_generate,
        "protocol": args.protocol,
        "tf32": args.tf32,
        "time_budget": args.time_budget,
        "train_subset": args.train_subset,
        "cpu_models": tuple(m for m in args.cpu_models.split(",") if m.strip()),
        "skip_models": tuple(m for m in args.skip_models.split(",") if m.strip()),
    }
    for name in OVERRIDES:
        kw[name] = getattr(args, name)
    if args.long_steps is not None:
        kw["long_steps"] = args.long_steps
    if args.prediction_steps is not None:
        kw["prediction_steps"] = args.prediction_steps
    return ExperimentConfig(**kw)


def print_plan(settings: ExperimentConfig) -> str:
    """Every configuration of the plan with its budget and evaluations, then the tables."""
    tables = settings_plan(settings)
    evaluations = plan_evaluations(tables)
    lines = [f"{len(evaluations)} configurations x {len(settings.seed_list)} seeds:"]
    for v, evs in evaluations.items():
        cfg = train_config(v, 0, settings, run_dir(settings, v, 0))
        budget = f"{cfg.protocol}, epochs {cfg.epochs}"
        if v.source is not None:
            budget += f", the {v.match} of {v.source.key}"
        lines.append(
            f"  {v.key:52s} {budget}, eval " + (", ".join(f"{s}@{k}" for s, k in evs) or "-")
        )
    for t in tables:
        lines.append(f"table {t.key}: {len(t.rows)} rows x {len(t.columns)} columns")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command of ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.command == "report":
        path = args.out / RESULTS_FILE
        if not path.is_file():
            print(
                f"error: no {path}; run `python -m smgraph.experiments paper` first",
                file=sys.stderr,
            )
            return 2
        report = write_report(json.loads(path.read_text()), args.out)
        print(report)
        return 0
    try:
        settings = settings_from_args(args)
        if args.command == "plan":
            print(print_plan(settings))
            return 0
        run_paper(settings)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(settings.out / "REPORT.md")
    return 0
