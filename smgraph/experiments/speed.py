"""Table 6, inference speed: ``python -m smgraph.bench`` run once (cached in
``OUT/bench.json``) and its timings set beside the paper's."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from smgraph import paper_numbers as P
from smgraph.experiments.journal import log
from smgraph.experiments.settings import ExperimentConfig
from smgraph.report import aggregate

__all__ = ["BENCH_FILE", "SPEED_MODELS", "bench_command", "run_bench", "speed_rows", "speed_table"]

BENCH_FILE = "bench.json"
SPEED_MODELS = ("mlp", "nri-mlp", "nri-rnn", "lstm")


def bench_command(settings: ExperimentConfig, path: Path) -> list[str]:
    """The ``python -m smgraph.bench`` command line writing its JSON to ``path``
    (fewer repeats in quick mode)."""
    cmd = [sys.executable, "-m", "smgraph.bench", "--json", str(path)]
    repeats = settings.bench_repeats or (5 if settings.quick else None)
    if repeats is not None:
        cmd += ["--repeats", str(repeats), "--warmup", str(min(5, max(1, repeats // 5)))]
    return cmd


def run_bench(
    settings: ExperimentConfig, runner: Callable[[list[str]], None] | None = None
) -> dict[str, Any] | None:
    """Time the models with ``smgraph.bench`` (cached in ``OUT/bench.json``)."""
    path = settings.out / BENCH_FILE
    if path.is_file():
        return json.loads(path.read_text())
    if not settings.bench:
        return None
    cmd = bench_command(settings, path)
    log("timing inference: " + " ".join(cmd[1:]))
    if runner is None:
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    else:
        runner(cmd)
    if not path.is_file():
        raise RuntimeError(f"smgraph.bench wrote no {path}")
    return json.loads(path.read_text())


def speed_rows(bench: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Per benchmark entry (``smgraph.bench`` JSON ``results``): label -> entry, the
    paper's four models first."""
    entries = {e["model"]: e for e in bench.get("results", []) if "model" in e}
    order = [m for m in SPEED_MODELS if m in entries]
    order += [m for m in entries if m not in SPEED_MODELS and m not in ("last", "linear")]
    return {m: entries[m] for m in order}


def _machine_text(machine: Any) -> str | None:
    if isinstance(machine, Mapping):
        parts = [str(machine.get("processor", "")).strip()]
        if machine.get("torch"):
            parts.append(f"torch {machine['torch']}")
        return ", ".join(p for p in parts if p) or None
    return None if machine is None else str(machine)


def speed_table(bench: Mapping[str, Any] | None) -> dict[str, Any]:
    """Table 6 (paper VII): inference time per iteration (median of the benchmark's
    repeats), ours beside the paper's; the benchmark's other variants below them."""
    entries = speed_rows(bench) if bench else {}
    rows = []
    for model in dict.fromkeys([*SPEED_MODELS, *entries]):
        e = entries.get(model)
        ms = None if e is None else e.get("median_ms", e.get("ms"))
        stat = aggregate([ms])
        label = P.ROW_LABELS.get(model, model.replace("nri", "NRI"))
        rows.append(
            {
                "key": model,
                "label": label,
                "cells": [
                    {
                        "ours": None if stat is None else stat.to_dict(),
                        "paper": P.INFERENCE_MS.get(model),
                        "note": None,
                    }
                ],
            }
        )
    machine = _machine_text((bench or {}).get("machine"))
    settings = (bench or {}).get("settings", {})
    threads = settings.get("threads")
    where = f"ours on {machine}" if machine else "ours not measured"
    if threads:
        where += f" ({threads} thread, batch {settings.get('batch', 1)})"
    return {
        "key": "inference_speed",
        "title": "Table 6: inference speed",
        "paper_table": P.PAPER_TABLE["inference_speed"],
        "caption": "Milliseconds per forward pass of one hand over 10 predicted steps (median), "
        f"from `python -m smgraph.bench`; {where}; the paper's on one core of an i7 2.6 GHz "
        "CPU.",
        "row_header": "model",
        "columns": [
            {"key": "ms", "label": "ms per iteration", "scale": None, "digits": 4, "fmt": "g"}
        ],
        "rows": rows,
    }
