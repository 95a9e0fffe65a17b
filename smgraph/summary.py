"""One table of evaluation results: ``python -m smgraph.summary RESULTS_DIR``.

Reads every evaluation JSON that :func:`smgraph.evaluate.evaluate` wrote into
``RESULTS_DIR`` (any ``*.json`` holding ``model``, ``split``, ``mse`` and ``msen``;
other JSON files there are skipped) and builds, per split, one row per model:
MSE_k and MSEn_k at ``k = steps`` (10 by default), edge accuracy and F1 for the
graph models, and the training time (the ``seconds`` of the run's
``metrics.jsonl``, training and validation of every epoch). The last-position model
is the first row, the reference: MSEn_k is 1 for it by definition, and each row's
``MSE_k / last`` is its error as a fraction of standing still.

Every number in the table is copied from the evaluation JSONs (and the runs'
``metrics.jsonl``), never recomputed. The table is printed as markdown and written
to ``RESULTS_DIR/summary.md`` and ``RESULTS_DIR/summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from smgraph.config import MODEL_NAMES

__all__ = [
    "Row",
    "collect",
    "format_markdown",
    "load_results",
    "main",
    "reading",
    "summarise",
    "write_summary",
]

#: Names the summary writes into the results folder (and skips when reading it).
SUMMARY_MD = "summary.md"
SUMMARY_JSON = "summary.json"

MODEL_LABELS = {
    "last": "last position",
    "linear": "linear",
    "mlp": "MLP",
    "lstm": "LSTM",
    "nri-mlp": "NRI-mlp",
    "nri-rnn": "NRI-rnn",
}
_REQUIRED = ("model", "split", "mse", "msen")


@dataclass(frozen=True)
class Row:
    """One model on one split; every number copied from its evaluation JSON.

    mse, msen: MSE_k and MSEn_k (``mse[k-1]``, ``msen[k-1]`` of the JSON);
    edge_accuracy, edge_f1: ``None`` for models without edges; train_seconds: sum of
    the run's ``metrics.jsonl`` ``seconds`` (``None`` when the run folder is gone);
    epochs: epochs trained; source: the evaluation JSON.
    """

    split: str
    model: str
    edges: str | None
    label: str
    k: int
    mse: float
    msen: float
    edge_accuracy: float | None
    edge_f1: float | None
    n_samples: int
    train_seconds: float | None
    epochs: int | None
    source: str


def load_results(results_dir: str | Path) -> list[tuple[Path, dict[str, Any]]]:
    """The evaluation JSONs in ``results_dir`` (sorted by name) with their contents.

    Errors: a missing folder (``FileNotFoundError``), a JSON file that cannot be parsed
    (``ValueError`` naming it), no evaluation JSON at all (``ValueError``).
    """
    root = Path(results_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"no results folder {root}")
    found = []
    for path in sorted(root.glob("*.json")):
        if path.name == SUMMARY_JSON:
            continue
        try:
            value = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path} is not valid JSON: {exc}") from exc
        if isinstance(value, dict) and all(key in value for key in _REQUIRED):
            found.append((path, value))
    if not found:
        raise ValueError(
            f"no evaluation JSON in {root} (files written by "
            "`python -m smgraph.evaluate RUN --json FILE`)"
        )
    return found


def _label(model: str, edges: str | None) -> str:
    name = MODEL_LABELS.get(model, model)
    return f"{name}, {edges}" if edges else name


def _training(result: dict[str, Any], source: Path) -> tuple[float | None, int | None]:
    """(seconds, epochs) from ``metrics.jsonl`` beside the evaluated checkpoint."""
    checkpoint = result.get("checkpoint")
    if not checkpoint:
        return None, None
    metrics = Path(checkpoint).parent / "metrics.jsonl"
    if not metrics.is_file():
        return None, None
    lines = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    try:
        return float(sum(rec["seconds"] for rec in lines)), len(lines)
    except KeyError as exc:
        raise ValueError(f"{metrics} (run of {source.name}) has a line without {exc}") from exc


def collect(results_dir: str | Path, steps: int = 10) -> list[Row]:
    """One :class:`Row` per evaluation JSON, ordered by split, then last position
    first, then by model (:data:`smgraph.config.MODEL_NAMES` order).

    ``steps`` is the k of MSE_k; a result with fewer steps is a ``ValueError`` naming
    its file, and so are two results for the same (split, model, edges).
    """
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    rows: list[Row] = []
    seen: dict[tuple[str, str, str | None], Path] = {}
    for path, res in load_results(results_dir):
        if len(res["mse"]) < steps or len(res["msen"]) < steps:
            raise ValueError(
                f"{path} holds {len(res['mse'])} steps, the summary asks for MSE_{steps}"
            )
        key = (res["split"], res["model"], res.get("edges"))
        if key in seen:
            raise ValueError(
                f"{seen[key].name} and {path.name} both hold "
                f"{_label(res['model'], res.get('edges'))} on {res['split']}; "
                "keep one per model and split"
            )
        seen[key] = path
        seconds, epochs = _training(res, path)
        rows.append(
            Row(
                split=res["split"],
                model=res["model"],
                edges=res.get("edges"),
                label=_label(res["model"], res.get("edges")),
                k=steps,
                mse=res["mse"][steps - 1],
                msen=res["msen"][steps - 1],
                edge_accuracy=res.get("edge_accuracy"),
                edge_f1=res.get("edge_f1"),
                n_samples=int(res.get("n_samples", 0)),
                train_seconds=seconds,
                epochs=epochs,
                source=path.name,
            )
        )
    order = {name: i for i, name in enumerate(MODEL_NAMES)}
    rows.sort(key=lambda r: (r.split, r.model != "last", order.get(r.model, 99), r.label))
    return rows


def _num(value: float | None, fmt: str) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return format(value, fmt)


def _seconds(value: float | None) -> str:
    if value is None:
        return "-"
    if value < 60:
        return f"{value:.1f} s"
    return f"{int(value // 60)} min {value % 60:02.0f} s"


def _reference(rows: Sequence[Row]) -> Row | None:
    return next((r for r in rows if r.model == "last"), None)


def reading(rows: Sequence[Row]) -> list[str]:
    """One sentence per split, from the table's numbers: which model predicts best and
    by how much it beats standing still (the last position)."""
    lines = []
    for split in sorted({r.split for r in rows}):
        part = [r for r in rows if r.split == split]
        k = part[0].k
        best = min(part, key=lambda r: r.mse)
        ref = _reference(part)
        text = f"{split}: best MSE_{k} is {best.label} ({best.mse:.3g}"
        if ref is not None and best is not ref and ref.mse > 0:
            text += f", {best.mse / ref.mse:.2f} of the last position's"
        text += ")"
        others = [r for r in part if r is not best and r is not ref]
        if others:
            runner = min(others, key=lambda r: r.mse)
            text += f"; next {runner.label} ({runner.mse:.3g})"
        graph = [r for r in part if r.edge_accuracy is not None]
        for r in graph:
            text += (
                f"; {r.label} recovers the graph with edge accuracy "
                f"{r.edge_accuracy:.3f}, F1 {_num(r.edge_f1, '.3f')}"
            )
        lines.append(text + ".")
    return lines


def format_markdown(rows: Sequence[Row]) -> str:
    """Markdown: one table per split and the reading under them."""
    out = []
    for split in sorted({r.split for r in rows}):
        part = [r for r in rows if r.split == split]
        k = part[0].k
        ref = _reference(part)
        n = max(r.n_samples for r in part)
        out.append(f"**{split}** ({n} hands, {k} predicted steps)\n")
        out.append(
            f"| model | MSE_{k} | MSEn_{k} | MSE_{k} / last | edge accuracy | edge F1 "
            "| training time |"
        )
        out.append("|---|---|---|---|---|---|---|")
        for r in part:
            ratio = r.mse / ref.mse if ref is not None and ref.mse > 0 else None
            label = f"{r.label} (reference)" if r is ref else r.label
            epochs = f", {r.epochs} epochs" if r.epochs and r.model != "last" else ""
            out.append(
                f"| {label} | {_num(r.mse, '.3e')} | {_num(r.msen, '.3f')} "
                f"| {_num(ratio, '.3f')} | {_num(r.edge_accuracy, '.3f')} "
                f"| {_num(r.edge_f1, '.3f')} | {_seconds(r.train_seconds)}{epochs} |"
            )
        out.append("")
    out.append(
        f"MSE in normalised units; MSEn_{k} = error / motion over the same steps "
        "(1 = standing still). Lower is better."
    )
    out.append("")
    out.extend(f"- {line}" for line in reading(rows))
    return "\n".join(out) + "\n"


def summarise(results_dir: str | Path, steps: int = 10) -> dict[str, Any]:
    """The summary as a JSON-ready dict: ``{"steps", "rows": [Row as dict], "reading",
    "markdown"}``."""
    rows = collect(results_dir, steps)
    return {
        "steps": steps,
        "rows": [asdict(r) for r in rows],
        "reading": reading(rows),
        "markdown": format_markdown(rows),
    }


def write_summary(
    results_dir: str | Path,
    steps: int = 10,
    md_path: str | Path | None = None,
    json_path: str | Path | None = None,
) -> dict[str, Any]:
    """:func:`summarise` and write it to ``md_path`` and ``json_path`` (default
    ``RESULTS_DIR/summary.md`` and ``RESULTS_DIR/summary.json``)."""
    summary = summarise(results_dir, steps)
    root = Path(results_dir)
    Path(md_path or root / SUMMARY_MD).write_text(summary["markdown"])
    Path(json_path or root / SUMMARY_JSON).write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog="python -m smgraph.summary",
        description="Tabulate the evaluation JSONs of a results folder.",
    )
    p.add_argument("results", help="folder holding the JSON files of smgraph.evaluate --json")
    p.add_argument("--steps", type=int, default=10, help="k of MSE_k and MSEn_k (default 10)")
    p.add_argument("--md", help=f"markdown output (default RESULTS/{SUMMARY_MD})")
    p.add_argument("--json", dest="json_path", help=f"JSON output (default RESULTS/{SUMMARY_JSON})")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m smgraph.summary``; prints the markdown table."""
    args = build_parser().parse_args(argv)
    try:
        summary = write_summary(args.results, args.steps, args.md, args.json_path)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary["markdown"], end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
