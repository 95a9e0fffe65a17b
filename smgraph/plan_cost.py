"""What the experiment plan costs on this machine: ``python -m smgraph.plan_cost``.

Times one run of each model family under the paper protocol on the stores given (a
few training batches and the whole validation pass, :func:`measure`), then prices
every run of the plan (:func:`estimate`): seconds per epoch = seconds per training
batch x batches per epoch (one per 32 hands) + the validation pass, times the epochs
a run may take under its budget: at least ceil(patience / 2) (SMG's rule stops after
that many rising epochs, the loss before epoch 0 counting as 0: 3 for the NRI's
patience 5, 20 for the LSTM's 40), at most the budget's ``epochs``, and
``--epochs-typical`` (or the epochs the finished runs of ``--results`` took) in
between. A run matched to a paper-protocol run costs what its source cost. Writes
JSON (``--json``) and prints a summary.

    python -m smgraph.plan_cost --data data/ --json cost.json --device cpu --threads 1
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from softsim.device import add_device_argument
from softsim.machine import cpu_model

#: One representative run per model family: (family, Variant keyword arguments).
FAMILIES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("last", {"model": "last"}),
    ("linear", {"model": "linear"}),
    ("mlp", {"model": "mlp"}),
    ("lstm", {"model": "lstm"}),
    ("linear-paper", {"model": "linear-paper"}),
    ("mlp-paper", {"model": "mlp-paper"}),
    ("lstm-paper", {"model": "lstm-paper"}),
    ("nri-mlp", {"model": "nri-mlp", "edges": "supervised"}),
    ("nri-rnn", {"model": "nri-rnn", "edges": "supervised"}),
    ("nri-rnn-uns", {"model": "nri-rnn", "edges": "unsupervised"}),
)


def family(variant: Any) -> str:
    """The :data:`FAMILIES` entry that prices ``variant`` (unsupervised NRI-rnn decodes
    soft edges of every type in training, so it is priced on its own)."""
    if variant.model == "nri-rnn" and variant.edges == "unsupervised":
        return "nri-rnn-uns"
    return variant.model


def measure(
    data: Path,
    batches: int = 3,
    device: str = "cpu",
    threads: int | None = 1,
    hidden: int | None = None,
    families: tuple[str, ...] | None = None,
) -> dict[str, dict[str, Any]]:
    """Train each family (all, or those named) for one epoch of ``batches`` batches
    (paper protocol; the default sizes, or every hidden width ``hidden``) and time an
    evaluation on test_base for 25 steps (both scorings).

    Returns family -> {train_s_per_batch, valid_s, batches_per_epoch, epoch_s, eval_s}.
    """
    from smgraph.config import TrainConfig, paper_defaults
    from smgraph.evaluate import evaluate
    from smgraph.experiments import PAPER_NODE_SLOTS
    from smgraph.train import train

    out: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="plan_cost_") as tmp:
        for name, kw in FAMILIES:
            if families is not None and name not in families:
                continue
            defaults = paper_defaults(kw["model"])
            sizes: dict[str, Any] = {}
            if hidden is not None:
                sizes = {
                    "encoder_hidden": hidden,
                    "decoder_hidden": hidden,
                    "extra": {**defaults["extra"], "baseline_hidden": hidden},
                }
            cfg = TrainConfig(
                **{
                    **defaults,
                    **kw,
                    "data": str(data),
                    "out": str(Path(tmp) / name),
                    "epochs": 1,
                    "max_train_batches": batches,
                    "device": device,
                    "threads": threads,
                    **sizes,
                }
            )
            _log(f"timing {name}")
            run = train(cfg, progress=False)
            row = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
            train_s = row["seconds"] - row["valid_seconds"]
            n_batches = max(int(row["train_batches"]), 1)
            per_batch = train_s / n_batches if kw["model"] != "last" else 0.0
            from smgraph.data import read_raw

            hands = read_raw(data, "train")["positions"].shape[0]
            per_epoch = math.ceil(hands / cfg.batch_size)
            tic = time.perf_counter()
            evaluate(run, data, "test_base", 25, device=device, pad_nodes=PAPER_NODE_SLOTS)
            out[name] = {
                "train_s_per_batch": per_batch,
                "timed_batches": n_batches,
                "valid_s": row["valid_seconds"],
                "batches_per_epoch": per_epoch,
                "epoch_s": per_batch * per_epoch + row["valid_seconds"],
                "eval_s": time.perf_counter() - tic,
            }
            _log(f"{name}: {out[name]}")
    return out


def estimate(
    families: dict[str, dict[str, Any]],
    seeds: int = 3,
    typical_epochs: dict[str, int] | None = None,
    jobs: int = 1,
) -> dict[str, Any]:
    """Price every run of :func:`smgraph.experiments.paper_plan` from ``families``.

    ``typical_epochs``: family -> epochs a run takes (default: the NRI 30, the
    authors' LSTM 60, every other budget's maximum where it has no early stop, else 30).
    Returns {"runs": [...], "total_s": {"min", "typical", "max"}, "per_job_s": ...}.
    """
    from smgraph.config import paper_budget
    from smgraph.experiments import paper_plan, plan_evaluations, plan_variants

    tables = paper_plan()
    evaluations = plan_evaluations(tables)
    typical_epochs = dict(typical_epochs or {})
    runs = []
    totals = {"min": 0.0, "typical": 0.0, "max": 0.0}
    for v in plan_variants(tables):
        src = v.source or v
        if family(src) not in families:
            continue
        fam = families[family(src)]
        budget = paper_budget(src.model)
        hi = budget.epochs
        frames = 5 + src.prediction_steps - 1
        scale = frames / 14 if src.model.startswith("nri") else 1.0  # window length
        epoch_s = fam["train_s_per_batch"] * scale * fam["batches_per_epoch"] + fam["valid_s"]
        # SMG's rise rule fires at the earliest after ceil(patience / 2) epochs
        lo = budget.epochs if budget.patience is None else min(-(-budget.patience // 2), hi)
        default = 30 if budget.patience is not None and budget.patience < 40 else 60
        typ = typical_epochs.get(family(src), hi if budget.patience is None else default)
        if src.model == "last":
            lo = hi = typ = 1
        evals = len(evaluations[v]) * fam["eval_s"]
        cost = {k: e * epoch_s + evals for k, e in (("min", lo), ("typical", typ), ("max", hi))}
        for k in totals:
            totals[k] += cost[k] * seeds
        runs.append({"variant": v.key, "family": family(src), "epoch_s": epoch_s, **cost})
    return {
        "seeds": seeds,
        "runs": runs,
        "total_s": totals,
        "total_h": {k: v / 3600 for k, v in totals.items()},
        "jobs": jobs,
        "wall_h_if_jobs_scale": {k: v / 3600 / jobs for k, v in totals.items()},
    }


def _typical_from_results(results: Path) -> dict[str, int]:
    """family -> the median epochs run by the finished runs under ``results/runs``."""
    from smgraph.experiments import Variant

    seen: dict[str, list[int]] = {}
    for done in Path(results).glob("runs/*/seed*/done.json"):
        info = json.loads(done.read_text())
        v = info["variant"]
        v["prior"] = None if v.get("prior") is None else tuple(v["prior"])
        variant = Variant(**v)
        if variant.source is None and info.get("epochs_run"):
            seen.setdefault(family(variant), []).append(int(info["epochs_run"]))
    return {k: sorted(e)[len(e) // 2] for k, e in seen.items()}


def _log(msg: str) -> None:
    print(f"[plan_cost] {msg}", file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m smgraph.plan_cost``."""
    p = argparse.ArgumentParser(prog="python -m smgraph.plan_cost", description=__doc__)
    p.add_argument("--data", type=Path, required=True, help="directory of the split stores")
    p.add_argument("--json", type=Path, help="write the measurement and the estimate here")
    p.add_argument("--batches", type=int, default=3, help="training batches timed per family")
    add_device_argument(p, default="cpu", help="where the timed runs train and evaluate")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--hidden", type=int, help="every hidden width (default: the models' own)")
    p.add_argument("--families", nargs="+", help=f"time only these of {[f for f, _ in FAMILIES]}")
    p.add_argument("--jobs", type=int, default=1, help="runs at once, for the wall estimate")
    p.add_argument("--results", type=Path, help="finished runs whose epochs are the typical ones")
    p.add_argument(
        "--epochs-typical",
        type=json.loads,
        default=None,
        help="family -> epochs, JSON, e.g. '{\"nri-rnn\": 40}'",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m smgraph.plan_cost``; returns the exit status."""
    args = build_parser().parse_args(argv)
    typical = dict(args.epochs_typical or {})
    if args.results is not None:
        typical.update(_typical_from_results(args.results))
    try:
        import torch

        fams = measure(
            args.data,
            args.batches,
            args.device,
            args.threads,
            args.hidden,
            None if args.families is None else tuple(args.families),
        )
        est = estimate(fams, args.seeds, typical, args.jobs)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report = {
        "machine": {
            "processor": cpu_model(),
            "cpu_threads": os.cpu_count(),
            "torch": torch.__version__,
            "device": args.device,
            "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
            "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            "platform": platform.platform(),
        },
        "settings": vars(args) | {"data": str(args.data), "json": str(args.json)},
        "families": fams,
        "estimate": est,
    }
    text = json.dumps(report, indent=2, default=str)
    if args.json is not None:
        args.json.write_text(text + "\n")
    for name, f in fams.items():
        print(
            f"{name:12s} {f['train_s_per_batch']:8.3f} s/batch  {f['epoch_s']:9.1f} s/epoch  "
            f"eval {f['eval_s']:6.1f} s"
        )
    t = est["total_h"]
    print(
        f"plan x{args.seeds} seeds: {t['min']:.1f} h (fewest epochs) / {t['typical']:.1f} h "
        f"(typical) / {t['max']:.1f} h (every budget spent)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
