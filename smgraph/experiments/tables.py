"""Aggregation: evaluation results over seeds into the report's tables and figures.

A table cell holds the mean and std over seeds of its metric as we score it
(``ours``) and as the paper scored it (``paper_scored``), beside the paper's number;
the figures' curves are MSE_k against k (:mod:`smgraph.report` prints and draws them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from smgraph.experiments.plan import RUN_METRICS, CellSpec, TableSpec, Variant
from smgraph.report import aggregate

__all__ = ["EvalKey", "build_curves", "build_tables"]

EvalKey = tuple[str, int, str, int]  # variant key, seed, split, steps


def _metric(
    result: Mapping[str, Any] | None, cell: CellSpec, scoring: str = "ours"
) -> float | None:
    """The cell's number in one evaluation result, ours or the ``"paper"``-scored one."""
    if result is None or "unsupported" in result:
        return None
    if scoring == "paper":
        result = result.get("paper")
        if result is None:
            return None
    if cell.metric in ("mse", "msen"):
        values = result.get(cell.metric)
        if values is None or len(values) < (cell.k or 0):
            return None
        value = values[cell.k - 1]
        return None if value is None else float(value)
    value = result.get(cell.metric)
    return None if value is None else float(value)


#: done.json fields of the run metrics.
_RUN_FIELDS = {"train_steps": "train_steps", "train_seconds": "epoch_seconds"}


def build_tables(
    tables: Sequence[TableSpec],
    evals: Mapping[EvalKey, Mapping[str, Any]],
    seeds: Sequence[int],
    runs: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Aggregate the evaluations into report tables (see :mod:`smgraph.report`).

    ``evals`` maps (variant key, seed, split, steps) to an :func:`smgraph.evaluate.evaluate`
    result; ``runs`` maps ``"<variant key>/seed<k>"`` to the run records (for the run
    metrics, :data:`RUN_METRICS`). A cell holds the mean and std over ``seeds`` of its
    metric as we score it (``ours``) and as the paper scored it (``paper_scored``, the
    result's ``paper`` section; the same number for a run metric).
    """
    runs = runs or {}
    out = []
    for t in tables:
        rows = []
        for r in t.rows:
            cells = []
            for c, paper in zip(r.cells, r.paper, strict=True):
                if c is None:
                    cells.append({"ours": None, "paper_scored": None, "paper": paper, "note": None})
                    continue
                if c.metric in RUN_METRICS:
                    recs = [runs.get(f"{c.variant.key}/seed{s}") for s in seeds]
                    field_ = _RUN_FIELDS[c.metric]
                    stat = aggregate([None if rec is None else rec.get(field_) for rec in recs])
                    d = None if stat is None else stat.to_dict()
                    cells.append(
                        {"ours": d, "paper_scored": d, "paper": paper, "note": None,
                         "run": c.variant.key}
                    )  # fmt: skip
                    continue
                results = [evals.get((c.variant.key, s, c.split, c.steps)) for s in seeds]
                stat = aggregate([_metric(res, c) for res in results])
                pstat = aggregate([_metric(res, c, "paper") for res in results])
                unsupported = [
                    res["unsupported"]
                    for res in results
                    if res is not None and "unsupported" in res
                ]
                note = None
                if unsupported and stat is None:
                    note = "not applicable: " + unsupported[0].split(";")[0]
                cells.append(
                    {
                        "ours": None if stat is None else stat.to_dict(),
                        "paper_scored": None if pstat is None else pstat.to_dict(),
                        "paper": paper,
                        "note": note,
                        "run": c.variant.key,
                        "split": c.split,
                        "steps": c.steps,
                    }
                )
            rows.append({"key": r.key, "label": r.label, "cells": cells})
        table = {
            "key": t.key,
            "title": t.title,
            "paper_table": t.paper_table,
            "caption": t.caption,
            "row_header": t.row_header,
            "columns": [dataclasses.asdict(c) for c in t.columns],
            "rows": rows,
        }
        table.update(t.extra)
        out.append(table)
    return out


def _curve(
    variant: Variant,
    split: str,
    steps: int,
    evals: Mapping[EvalKey, Mapping[str, Any]],
    seeds: Sequence[int],
    label: str,
) -> dict[str, Any] | None:
    per_seed = []
    for s in seeds:
        res = evals.get((variant.key, s, split, steps))
        if res is not None and res.get("mse") is not None:
            per_seed.append([float(x) for x in res["mse"]])
    if not per_seed:
        return None
    import numpy as np

    arr = np.asarray(per_seed, dtype=np.float64)
    return {
        "label": label,
        "mean": arr.mean(axis=0).tolist(),
        "std": arr.std(axis=0, ddof=1).tolist() if arr.shape[0] > 1 else None,
    }


def build_curves(
    tables: Sequence[TableSpec], evals: Mapping[EvalKey, Mapping[str, Any]], seeds: Sequence[int]
) -> dict[str, Any]:
    """The figures' data: cumulative MSE_k against k, mean (and std) over seeds.

    ``cumulative_mse``: every model of Table 1 over its 10 test steps (the paper's figure);
    ``prediction_steps``: Table 5's training lengths; ``long_horizon``: the long-horizon runs.
    """
    by_key = {t.key: t for t in tables}
    curves: dict[str, Any] = {}
    specs = (
        (
            "cumulative_mse",
            "model_comparison",
            0,
            "Cumulative MSE over 10 predicted steps on test_base",
        ),
        (
            "prediction_steps_mse",
            "prediction_steps",
            None,
            "Cumulative MSE by the predicted steps used in training",
        ),
        ("long_horizon_mse", "long_horizon", 0, "Cumulative MSE over the long horizon"),
    )
    for name, table_key, col, title in specs:
        t = by_key.get(table_key)
        if t is None:
            continue
        lines: dict[str, Any] = {}
        if col is None:  # columns are variants
            for j, c in enumerate(t.columns):
                cell = t.rows[0].cells[j]
                if cell is not None:
                    line = _curve(
                        cell.variant, cell.split, cell.steps, evals, seeds, f"trained {c.label}"
                    )
                    if line:
                        lines[c.key] = line
        else:
            for r in t.rows:
                cell = r.cells[col]
                if cell is not None:
                    line = _curve(cell.variant, cell.split, cell.steps, evals, seeds, r.label)
                    if line:
                        lines[r.key] = line
        curves[name] = {"title": title, "table": table_key, "lines": lines}
    return curves
