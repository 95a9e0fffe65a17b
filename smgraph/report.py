"""Turn aggregated experiment tables into ``REPORT.md``, PNG figures and a generated reading.

Everything here works on plain, JSON-ready dicts so a report can be rebuilt
from ``results.json`` alone (``python -m smgraph.experiments report --out results/``).

A *table* is::

    {"key": "model_comparison", "title": str, "paper_table": "II" | None,
     "caption": str, "row_header": str,
     "columns": [{"key": "mse_10", "label": "MSE_10", "scale": 1e-3}, ...],
     "rows": [{"key": "mlp", "label": "MLP",
               "cells": [{"ours": Stat-dict | None, "paper_scored": Stat-dict | None,
                          "paper": float | None, "note": str | None}, ...]}, ...]}

where a Stat-dict is ``{"mean": float, "std": float | None, "n": int, "values": [...]}``
over seeds (``std`` is the sample standard deviation, ``None`` for one seed);
``ours`` is scored our way, ``paper_scored`` as the authors' code scored
(:mod:`smgraph.paper_scoring`), ``paper`` is the paper's printed number.
The reading (:func:`read_table`) is computed from these numbers: which model
wins, whether the paper's ordering holds, and whether a difference is larger
than the spread over seeds. It is read twice (:data:`VIEWS`): ``"ours"`` (our
baselines, our scoring) and ``"paper"`` (the authors' baselines, the paper's
scoring: the closest reproduction of the paper's own comparison).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "VIEWS",
    "Finding",
    "Stat",
    "aggregate",
    "compare",
    "findings",
    "format_stat",
    "markdown_table",
    "plot_curves",
    "read_table",
    "render_report",
    "spearman",
    "summary",
    "table_view",
    "write_report",
]


@dataclass(frozen=True)
class Stat:
    """Mean and spread of one number over seeds."""

    mean: float
    std: float | None
    n: int
    values: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["values"] = list(self.values)
        return d

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Stat:
        return Stat(float(d["mean"]), d.get("std"), int(d["n"]), tuple(d.get("values", ())))


def aggregate(values: Sequence[float | None]) -> Stat | None:
    """Mean and sample standard deviation (ddof 1) of the finite values; ``None`` if none.

    ``std`` is ``None`` when only one value is present (a spread is unknown, not 0).
    """
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not finite:
        return None
    arr = np.asarray(finite, dtype=np.float64)
    std = float(arr.std(ddof=1)) if arr.size > 1 else None
    return Stat(float(arr.mean()), std, int(arr.size), tuple(finite))


def _stat(cell: Mapping[str, Any] | None) -> Stat | None:
    if cell is None or cell.get("ours") is None:
        return None
    return Stat.from_dict(cell["ours"])


def format_stat(
    stat: Stat | None, scale: float | None = None, digits: int = 3, fmt: str = "f"
) -> str:
    """``"2.108 ± 0.051"`` in units of ``scale`` (``"-"`` for a missing value); ``fmt`` is
    ``"f"`` (``digits`` decimals) or ``"g"`` (``digits`` significant digits)."""
    if stat is None:
        return "-"
    s = scale or 1.0
    text = f"{stat.mean / s:.{digits}{fmt}}"
    if stat.std is not None:
        text += f" ± {stat.std / s:.{digits}{fmt}}"
    return text


def _format_paper(value: float | None, scale: float | None, digits: int = 3, fmt: str = "f") -> str:
    if value is None:
        return "-"
    return f"{value / (scale or 1.0):.{digits}{fmt}}"


def _scale_label(scale: float | None) -> str:
    if scale is None or scale == 1.0:
        return ""
    exp = round(math.log10(scale))
    return f" [x1e{exp}]"


def _has_paper_scored(table: Mapping[str, Any]) -> bool:
    return any(
        cell is not None and "paper_scored" in cell
        for row in table["rows"]
        for cell in row["cells"]
    )


def markdown_table(table: Mapping[str, Any]) -> str:
    """The table as markdown, each column as "ours" (mean ± std over seeds), then
    "paper-scored" (the same runs scored as the authors' code did) when the table has
    it, beside "paper" (the paper's printed number)."""
    cols = table["columns"]
    scored = _has_paper_scored(table)
    header = [table.get("row_header", "")]
    for c in cols:
        header += [f"{c['label']}{_scale_label(c.get('scale'))} ours"]
        header += ["paper-scored", "paper"] if scored else ["paper"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    notes: list[str] = []
    for row in table["rows"]:
        parts = [row["label"]]
        for c, cell in zip(cols, row["cells"], strict=True):
            scale = c.get("scale")
            digits, fmt = int(c.get("digits", 3)), str(c.get("fmt", "f"))
            ours = format_stat(_stat(cell), scale, digits, fmt) if cell is not None else "-"
            if cell is not None and cell.get("note"):
                notes.append(f"{row['label']}, {c['label']}: {cell['note']}")
                ours += f" [{len(notes)}]"
            paper = _format_paper(cell.get("paper") if cell else None, scale, digits, fmt)
            parts.append(ours)
            if scored:
                ps = cell.get("paper_scored") if cell else None
                stat = None if ps is None else Stat.from_dict(ps)
                parts.append(format_stat(stat, scale, digits, fmt))
            parts.append(paper)
        lines.append("| " + " | ".join(parts) + " |")
    out = "\n".join(lines)
    if notes:
        out += "\n\n" + "\n".join(f"[{i}] {n}" for i, n in enumerate(notes, 1))
    return out


# --------------------------------------------------------------------------- reading helpers


def compare(a: Stat, b: Stat) -> tuple[bool, bool]:
    """``(a_lower, resolved)``: whether a's mean is below b's, and whether the gap exceeds
    the sum of the two seed standard deviations (False when a spread is unknown)."""
    lower = a.mean < b.mean
    if a.std is None or b.std is None:
        return lower, False
    return lower, abs(a.mean - b.mean) > a.std + b.std


def _spread_note(a: Stat, b: Stat) -> str:
    _, resolved = compare(a, b)
    if a.std is None or b.std is None:
        return " (one seed: spread unknown)"
    return "" if resolved else " (within the spread over seeds)"


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation of two equally long sequences (ties get average ranks)."""
    if len(x) != len(y) or len(x) < 2:
        raise ValueError(
            f"spearman needs two sequences of equal length >= 2, got {len(x)}, {len(y)}"
        )

    def ranks(v: Sequence[float]) -> np.ndarray:
        arr = np.asarray(v, dtype=np.float64)
        order = arr.argsort(kind="stable")
        r = np.empty_like(arr)
        r[order] = np.arange(arr.size, dtype=np.float64)
        for val in np.unique(arr):
            tie = arr == val
            r[tie] = r[tie].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def _col_index(table: Mapping[str, Any], key: str) -> int:
    for i, c in enumerate(table["columns"]):
        if c["key"] == key:
            return i
    raise KeyError(f"table {table['key']!r} has no column {key!r}")


def _cells(table: Mapping[str, Any], col: str) -> dict[str, tuple[str, Stat | None, float | None]]:
    """row key -> (label, our stat, paper value) for one column."""
    j = _col_index(table, col)
    out = {}
    for row in table["rows"]:
        cell = row["cells"][j]
        out[row["key"]] = (row["label"], _stat(cell), cell.get("paper") if cell else None)
    return out


def _fmt(stat: Stat | None, scale: float | None) -> str:
    return format_stat(stat, scale)


BASELINE_ROWS = ("last", "linear", "mlp", "lstm")
#: How a table is read: our baselines scored our way, or the authors' baselines
#: scored the paper's way (see :func:`table_view`).
VIEWS = ("ours", "paper")
VIEW_LABELS = {"ours": "ours", "paper": "paper-scored"}
#: Label suffixes that tell our baselines from the authors' in a table, dropped in a
#: reading (each reading has one of them).
_LABEL_SUFFIXES = (" (ours)", " (authors')")
_OUR_BASELINES = ("linear", "mlp", "lstm")
_PAPER_SUFFIX = "-paper"


def table_view(table: Mapping[str, Any], view: str = "ours") -> dict[str, Any]:
    """The table as one reading sees it. ``"ours"``: without the authors' baselines
    (rows ``*-paper``). ``"paper"``: every cell's ``paper_scored`` number in place of
    ``ours``, our own baselines left out and the authors' named as the paper's rows
    (``mlp-paper`` -> ``mlp``), so every reader compares the paper's models scored the
    paper's way."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    rows = []
    for row in table["rows"]:
        key = row["key"]
        label = row["label"]
        for suffix in _LABEL_SUFFIXES:
            label = label.removesuffix(suffix)
        row = {**row, "label": label}
        if view == "ours":
            if key.endswith(_PAPER_SUFFIX):
                continue
            rows.append(row)
            continue
        if key in _OUR_BASELINES:
            continue
        if key.endswith(_PAPER_SUFFIX):
            key = key[: -len(_PAPER_SUFFIX)]
        cells = [None if c is None else {**c, "ours": c.get("paper_scored")} for c in row["cells"]]
        rows.append({**row, "key": key, "cells": cells})
    return {**table, "rows": rows}


NRI_ROWS = (
    "nri-rnn-supervised",
    "nri-rnn-unsupervised",
    "nri-mlp-supervised",
    "nri-mlp-unsupervised",
)


def _winner(entries: Mapping[str, Stat | float | None]) -> str | None:
    best, best_v = None, math.inf
    for k, v in entries.items():
        val = v.mean if isinstance(v, Stat) else v
        if val is not None and val < best_v:
            best, best_v = k, val
    return best


@dataclass(frozen=True)
class Finding:
    """One generated sentence; ``agrees`` says whether it matches the paper's finding
    (``None``: the paper has nothing to compare it with)."""

    text: str
    agrees: bool | None = None
    resolved: bool | None = None  # the gap behind it exceeds the spread over seeds

    def prefixed(self, prefix: str) -> Finding:
        return Finding(prefix + self.text, self.agrees, self.resolved)


def _versus(
    label_a: str, a: Stat, label_b: str, b: Stat, scale: float | None, paper_a_lower: bool | None
) -> Finding:
    """One sentence: does a beat b here, and does the paper agree."""
    lower, resolved = compare(a, b)
    verb = "beats" if lower else "does not beat"
    text = f"{label_a} {verb} {label_b} ({_fmt(a, scale)} vs {_fmt(b, scale)}){_spread_note(a, b)}"
    if paper_a_lower is None:
        return Finding(text + ".", None, resolved)
    agree = lower == paper_a_lower
    paper = "beats" if paper_a_lower else "does not beat"
    return Finding(
        text + (", as in the paper." if agree else f"; in the paper it {paper} it."),
        agree,
        resolved,
    )


# --------------------------------------------------------------------------- per-table readings


def _read_model_comparison(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    scale = t["columns"][_col_index(t, "mse_10")].get("scale")
    cells = _cells(t, "mse_10")
    ours = {k: s for k, (_, s, _) in cells.items() if s is not None}
    paper = {k: p for k, (_, _, p) in cells.items() if p is not None}
    label = {k: lab for k, (lab, _, _) in cells.items()}
    if not ours:
        return [Finding("No model of this table has a result yet.")]
    w, pw = _winner(ours), _winner(paper)
    same = "as in the paper" if w == pw else f"the paper's best is {label.get(pw, pw)}"
    lines.append(
        Finding(
            f"Lowest MSE_10 on test_base: {label[w]} ({_fmt(ours[w], scale)}); {same}.",
            None if pw is None else w == pw,
        )
    )
    baselines = [k for k in BASELINE_ROWS if k in ours]
    if baselines:
        best_base = min(baselines, key=lambda k: ours[k].mean)
        for k in NRI_ROWS:
            if k in ours:
                pl = None
                if k in paper and any(b in paper for b in baselines):
                    pl = paper[k] < min(paper[b] for b in baselines if b in paper)
                lines.append(
                    _versus(
                        label[k],
                        ours[k],
                        f"the best baseline ({label[best_base]})",
                        ours[best_base],
                        scale,
                        pl,
                    )
                )
    for dec in ("nri-rnn", "nri-mlp"):
        s, u = f"{dec}-supervised", f"{dec}-unsupervised"
        if s in ours and u in ours:
            pl = paper[s] < paper[u] if s in paper and u in paper else None
            lines.append(_versus(label[s], ours[s], label[u], ours[u], scale, pl))
    for tr in ("supervised", "unsupervised"):
        r, m = f"nri-rnn-{tr}", f"nri-mlp-{tr}"
        if r in ours and m in ours:
            pl = paper[r] < paper[m] if r in paper and m in paper else None
            lines.append(_versus(label[r], ours[r], label[m], ours[m], scale, pl))
    common = [k for k in ours if k in paper]
    if len(common) >= 3:
        rho = spearman([ours[k].mean for k in common], [paper[k] for k in common])
        lines.append(
            Finding(
                f"Rank correlation (Spearman) of the {len(common)} models' MSE_10 with the "
                f"paper's: {rho:.2f} (1 = the same order)."
            )
        )
    return lines


def _read_ablation(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    for c in t["columns"]:
        cells = _cells(t, c["key"])
        label = {k: lab for k, (lab, _, _) in cells.items()}
        ours = {k: s for k, (_, s, _) in cells.items() if s is not None}
        paper = {k: p for k, (_, _, p) in cells.items() if p is not None}
        if not ours:
            lines.append(Finding(f"{c['label']}: no result."))
            continue
        w, pw = _winner(ours), _winner(paper)
        # compare winners among the models both sides measured
        both = [k for k in ours if k in paper]
        w_both = _winner({k: ours[k] for k in both})
        others = [k for k in ours if k != w]
        text = f"{c['label']}: {label[w]} is best ({_fmt(ours[w], c.get('scale'))})"
        if others:
            runner = min(others, key=lambda k: ours[k].mean)
            text += f", ahead of {label[runner]}{_spread_note(ours[w], ours[runner])}"
        agree: bool | None = None
        resolved = None
        if others:
            resolved = compare(ours[w], ours[runner])[1]
        if pw is None:
            text += "; the paper has no number here."
        elif w == pw:
            text += ", as in the paper."
            agree = True
        elif w not in paper and w_both == pw:
            text += f" (the paper has no {label[w]} number; of the others {label[pw]} is "
            text += "best here and in the paper)."
            agree = True
        else:
            text += f"; in the paper {label[pw]} is best."
            agree = False
        lines.append(Finding(text, agree, resolved))
    return lines


def _read_connectivity(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    mse = _cells(t, "mse_10")
    f1 = _cells(t, "edge_f1")
    acc = _cells(t, "edge_accuracy")
    scale = t["columns"][_col_index(t, "mse_10")].get("scale")
    for k in ("supervised", "unsupervised"):
        if k in f1 and f1[k][1] is not None:
            lab, s, p = f1[k]
            a = acc[k][1]
            pa = acc[k][2]
            lines.append(
                Finding(
                    f"{lab}: edge F1 {_fmt(s, None)} and accuracy {_fmt(a, None)} "
                    f"(paper {p if p is not None else '-'} / {pa if pa is not None else '-'})."
                )
            )
    if "supervised" in f1 and "unsupervised" in f1:
        (ls, s, ps), (lu, u, pu) = f1["supervised"], f1["unsupervised"]
        if s is not None and u is not None and ps is not None and pu is not None:
            higher = s.mean > u.mean
            lines.append(
                Finding(
                    f"Edge recovery: {ls} "
                    + ("recovers the graph better than" if higher else "does not beat")
                    + f" {lu} (F1 {_fmt(s, None)} vs {_fmt(u, None)}){_spread_note(s, u)}"
                    + (", as in the paper." if higher == (ps > pu) else ", unlike the paper."),
                    higher == (ps > pu),
                )
            )
    if "supervised" in mse and "unsupervised" in mse:
        (ls, s, ps), (lu, u, pu) = mse["supervised"], mse["unsupervised"]
        if s is not None and u is not None:
            pl = ps < pu if ps is not None and pu is not None else None
            lines.append(_versus(ls, s, lu, u, scale, pl).prefixed("MSE_10: "))
    return lines


def _read_edge_types(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    scale = t["columns"][0].get("scale")
    row = {r["key"]: r for r in t["rows"]}
    for tr in ("supervised", "unsupervised"):
        r2, r3 = row.get(f"{tr}-2"), row.get(f"{tr}-3")
        if r2 is None or r3 is None:
            continue
        s2, s3 = _stat(r2["cells"][0]), _stat(r3["cells"][0])
        if s2 is None or s3 is None:
            lines.append(Finding(f"{tr}: missing result."))
            continue
        p2, p3 = r2["cells"][0].get("paper"), r3["cells"][0].get("paper")
        pl = p3 < p2 if p2 is not None and p3 is not None else None
        lines.append(_versus("3 edge types", s3, "2 edge types", s2, scale, pl).prefixed(f"{tr}: "))
    return lines


def _read_prediction_steps(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    scale = t["columns"][0].get("scale")
    # rows are MSE_k, columns are the training lengths PS
    ps = [int(c["key"]) for c in t["columns"]]
    for row in t["rows"]:
        stats = [_stat(c) for c in row["cells"]]
        papers = [c.get("paper") if c else None for c in row["cells"]]
        avail = [(p, s) for p, s in zip(ps, stats, strict=True) if s is not None]
        if len(avail) < 2:
            continue
        best_ps = min(avail, key=lambda x: x[1].mean)[0]
        falls = sum(1 for (_, a), (_, b) in itertools.pairwise(avail) if b.mean < a.mean)
        text = (
            f"{row['label']}: lowest with PS {best_ps} ({_fmt(dict(avail)[best_ps], scale)}); "
            f"it falls in {falls} of {len(avail) - 1} steps of PS"
        )
        pav = [(p, v) for p, v in zip(ps, papers, strict=True) if v is not None]
        agree = None
        if len(pav) >= 2:
            pbest = min(pav, key=lambda x: x[1])[0]
            pfalls = sum(1 for (_, a), (_, b) in itertools.pairwise(pav) if b < a)
            paper = f"PS {pbest}, falling in {pfalls} of {len(pav) - 1}"
            agree = best_ps == pbest
            text += (
                f", as in the paper ({paper})."
                if agree
                else f"; in the paper it is lowest with {paper}."
            )
        else:
            text += "."
        lines.append(Finding(text, agree))
    return lines


def _read_speed(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    cells = _cells(t, "ms")
    for _k, (lab, s, p) in cells.items():
        if s is None:
            continue
        text = f"{lab}: {s.mean:.4g} ms per iteration"
        if p is not None and s.mean > 0:
            ratio = p / s.mean
            text += (
                f", {ratio:.3g}x faster than the paper's {p:g} ms"
                if ratio >= 1
                else f", {1 / ratio:.3g}x slower than the paper's {p:g} ms"
            )
        lines.append(Finding(text + "."))
    if lines:
        lines.append(
            Finding(
                "The paper timed one core of an i7 2.6 GHz CPU; our machine is named in the "
                "caption, so a ratio mixes code and hardware."
            )
        )
    return lines


def _read_edge_recovery(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    f1 = _cells(t, "edge_f1")
    target = float(t.get("target_f1", 0.9))
    base = f1.get("unsupervised")
    new = f1.get("unsupervised-sparse")
    if new is not None and new[1] is not None:
        ok = new[1].mean >= target
        lines.append(
            Finding(
                f"{new[0]}: edge F1 {_fmt(new[1], None)}; the target F1 >= {target:g} is "
                + ("reached." if ok else "not reached.")
            )
        )
        if base is not None and base[1] is not None:
            lower, _ = compare(base[1], new[1])
            lines.append(
                Finding(
                    f"Against the plain unsupervised model (F1 {_fmt(base[1], None)}; paper "
                    f"{base[2] if base[2] is not None else '-'}) the prior and skip-first "
                    + ("raise" if lower else "do not raise")
                    + f" edge recovery{_spread_note(base[1], new[1])}."
                )
            )
    return lines


def _read_long_horizon(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    j = _col_index(t, "mse_25")
    label = t["columns"][j]["label"]
    scale = t["columns"][j].get("scale")
    cells = _cells(t, "mse_25")
    nri10, nri25 = cells.get("nri-rnn-ps10"), cells.get("nri-rnn-ps25")
    mlp10, mlp25 = cells.get("mlp-ps10"), cells.get("mlp-ps25")
    if nri10 and mlp10 and nri10[1] and mlp10[1]:
        pl = nri10[2] < mlp10[2] if nri10[2] is not None and mlp10[2] is not None else None
        lines.append(
            _versus(nri10[0], nri10[1], mlp10[0], mlp10[1], scale, pl).prefixed(f"{label}: ")
        )
    for m in (mlp10, mlp25):
        if nri25 and m and nri25[1] and m[1]:
            lower, _ = compare(nri25[1], m[1])
            lines.append(
                Finding(
                    f"Longer rollouts in training: {nri25[0]} "
                    + ("wins against" if lower else "still loses to")
                    + f" {m[0]} on {label} ({_fmt(nri25[1], scale)} vs {_fmt(m[1], scale)})"
                    + _spread_note(nri25[1], m[1])
                    + "."
                )
            )
    if nri10 and nri25 and nri10[1] and nri25[1]:
        lines.append(
            Finding(
                "Training on longer rollouts "
                + ("lowers" if nri25[1].mean < nri10[1].mean else "does not lower")
                + f" the NRI-rnn's {label} ({_fmt(nri10[1], scale)} -> {_fmt(nri25[1], scale)})"
                + _spread_note(nri25[1], nri10[1])
                + "."
            )
        )
    return lines


def _read_protocols(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    for col in ("mse_10", "mse_25"):
        try:
            j = _col_index(t, col)
        except KeyError:
            continue
        label, scale = t["columns"][j]["label"], t["columns"][j].get("scale")
        cells = _cells(t, col)
        paper = cells.get("paper")
        if paper is None or paper[1] is None:
            continue
        for key, what in (("dense-steps", "gradient steps"), ("dense-seconds", "training time")):
            other = cells.get(key)
            if other is None or other[1] is None:
                continue
            lines.append(
                _versus(
                    "dense windows", other[1], "the paper protocol", paper[1], scale, None
                ).prefixed(f"{label}, at equal {what}: ")
            )
    steps = _cells(t, "train_steps") if any(c["key"] == "train_steps" for c in t["columns"]) else {}
    if steps.get("paper") and steps["paper"][1] is not None:
        lines.append(
            Finding(f"The paper-protocol run took {steps['paper'][1].mean:.0f} gradient steps.")
        )
    return lines


def _read_fidelity(t: Mapping[str, Any]) -> list[Finding]:
    lines: list[Finding] = []
    j = _col_index(t, "mse_10")
    label, scale = t["columns"][j]["label"], t["columns"][j].get("scale")
    cells = _cells(t, "mse_10")
    ours = cells.get("ours")
    if ours is None or ours[1] is None:
        return lines
    for key in ("smg-burn-in", "scalar", "smg-both"):
        other = cells.get(key)
        if other is None or other[1] is None:
            continue
        ratio = ours[1].mean / other[1].mean if other[1].mean > 0 else math.nan
        lines.append(
            _versus(other[0], other[1], ours[0], ours[1], scale, None).prefixed(f"{label}: ")
        )
        lines.append(Finding(f"{label}: {ours[0]} / {other[0]} = {ratio:.2f}."))
    return lines


_READERS: dict[str, Callable[[Mapping[str, Any]], list[Finding]]] = {
    "model_comparison": _read_model_comparison,
    "ablation": _read_ablation,
    "connectivity": _read_connectivity,
    "edge_types": _read_edge_types,
    "prediction_steps": _read_prediction_steps,
    "inference_speed": _read_speed,
    "edge_recovery": _read_edge_recovery,
    "long_horizon": _read_long_horizon,
    "protocols": _read_protocols,
    "smg_fidelity": _read_fidelity,
}


def findings(table: Mapping[str, Any], view: str = "ours") -> list[Finding]:
    """Generated findings comparing our numbers with the paper's for one table, read
    in ``view`` (:func:`table_view`)."""
    reader = _READERS.get(table["key"])
    if reader is None:
        return []
    return reader(table_view(table, view))


def read_table(table: Mapping[str, Any], view: str = "ours") -> list[str]:
    """The generated sentences of one table (see :func:`findings`)."""
    return [f.text for f in findings(table, view)]


# --------------------------------------------------------------------------- figures


def plot_curves(
    curves: Mapping[str, Mapping[str, Any]],
    path: Path,
    *,
    title: str,
    xlabel: str = "predicted step k",
    ylabel: str = "cumulative MSE_k (normalised units)",
    log: bool = True,
) -> Path:
    """Plot one line per entry ``{label, mean: [..], std: [..] | None}`` against k = 1..K."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for entry in curves.values():
        mean = np.asarray(entry["mean"], dtype=np.float64)
        k = np.arange(1, mean.size + 1)
        (line,) = ax.plot(k, mean, marker="o", ms=3, label=entry["label"])
        std = entry.get("std")
        if std is not None:
            std = np.asarray(std, dtype=np.float64)
            ax.fill_between(k, mean - std, mean + std, color=line.get_color(), alpha=0.15)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the report


def summary(tables: Sequence[Mapping[str, Any]], view: str = "ours") -> list[str]:
    """Markdown lines: how many of the paper's comparisons hold here, and which do not,
    read in ``view`` (:func:`table_view`)."""
    agree, disagree = [], []
    for t in tables:
        for f in findings(t, view):
            if f.agrees is True:
                agree.append((t, f))
            elif f.agrees is False:
                disagree.append((t, f))
    n = len(agree) + len(disagree)
    if n == 0:
        return []

    def firm(items: list) -> int:
        return sum(1 for _, f in items if f.resolved)

    out = ["## Summary" if view == "ours" else "## Summary, paper-scored", ""]
    if view == "paper":
        out += [
            "The authors' baselines beside the NRI, every run scored as the authors' code "
            "scored (SMG's units, true-edge decoding for supervised NRI, the paper's MSEn, "
            "edges unrelabelled):",
            "",
        ]
    out.append(
        f"Of {n} comparisons the paper makes and this run can check, {len(agree)} agree "
        f"({firm(agree)} by more than the spread over seeds) and {len(disagree)} do not "
        f"({firm(disagree)} by more than the spread)."
    )
    if disagree:
        out += ["", "Where we differ from the paper:", ""]
        out += [f"- {t['title'].split(':')[0]}: {f.text}" for t, f in disagree]
    out.append("")
    return out


def render_report(
    results: Mapping[str, Any], figures: Mapping[str, Sequence[str]] | None = None
) -> str:
    """The whole markdown report from a ``results.json`` dict.

    ``results`` holds ``meta`` (settings, machine, wall time), ``tables`` (list of tables in
    report order) and optionally ``warnings``; ``figures`` maps a table key to a PNG path
    paths relative to the report (shown under that table; other keys at the end).
    """
    meta = results.get("meta", {})
    figures = figures or {}
    out = ["# smgraph: the paper's experiments, reproduced", ""]
    out.append(
        "Generated by `python -m smgraph.experiments paper`; every number and every sentence "
        "of reading below is computed from `results.json`. Ours: mean ± sample standard "
        "deviation over seeds. Paper: Almeida et al., *Sensorimotor Graph* (values as printed). "
        "MSE values are in normalised position units of each side's own data, so orderings and "
        "ratios compare, absolute values only roughly."
    )
    out.append("")
    if meta:
        out.append("## Settings")
        out.append("")
        for key in (
            "mode",
            "protocol",
            "seeds",
            "device",
            "machine",
            "data",
            "training",
            "epochs",
            "started",
            "wall_time",
            "n_runs",
            "n_trained_now",
            "trained_on",
        ):
            if key in meta:
                label = f"{key} (of this call)" if key in ("device", "machine") else key
                out.append(f"- **{label}**: {meta[key]}")
        if len(meta.get("invocations", [])) > 1:
            out.append("- **invocations** (this results directory was filled over several calls):")
            for inv in meta["invocations"]:
                out.append(
                    f"  - {inv.get('started')}: {inv.get('trained_now')} runs trained on "
                    f"{inv.get('device')} ({inv.get('machine')}), {inv.get('wall_seconds')} s"
                )
        if "datasets" in meta:
            sizes = ", ".join(f"{k} {v}" for k, v in meta["datasets"].items())
            out.append(f"- **datasets** (samples): {sizes}")
        if "test_sets" in meta:
            sizes = meta.get("datasets", {})
            out += ["", "| test set (paper Table I) | samples | what it varies |", "|---|---|---|"]
            out += [f"| {k} | {sizes.get(k, '-')} | {v} |" for k, v in meta["test_sets"].items()]
            out.append("")
        out.append("")
    for w in results.get("warnings", []):
        out.append(f"> **Note**: {w}")
        out.append("")
    out += summary(results.get("tables", []))
    out += summary(results.get("tables", []), "paper")
    for table in results.get("tables", []):
        ptab = table.get("paper_table")
        head = table["title"] + (f" (paper Table {ptab})" if ptab else "")
        out += [f"## {head}", ""]
        if table.get("caption"):
            out += [table["caption"], ""]
        out += [markdown_table(table), ""]
        for rel in figures.get(table["key"], ()):
            out += [f"![{table['title']}]({rel})", ""]
        views = VIEWS if _has_paper_scored(table) else ("ours",)
        for view in views:
            reading = read_table(table, view)
            if reading:
                head = "Reading" if len(views) == 1 else f"Reading ({VIEW_LABELS[view]})"
                out += [f"{head}:", ""]
                out += [f"- {line}" for line in reading]
                out.append("")
    table_keys = {t["key"] for t in results.get("tables", [])}
    for key, rels in figures.items():
        if key not in table_keys:
            out += [f"![{key}]({rel})" for rel in rels] + [""]
    return "\n".join(out).rstrip() + "\n"


def write_report(results: Mapping[str, Any], out: Path) -> Path:
    """Write ``out/REPORT.md`` and the figures of ``results["curves"]`` (PNG under ``out``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, list[str]] = {}
    for key, spec in results.get("curves", {}).items():
        if not spec.get("lines"):
            continue
        path = plot_curves(
            spec["lines"],
            out / f"{key}.png",
            title=spec["title"],
            xlabel=spec.get("xlabel", "predicted step k"),
            ylabel=spec.get("ylabel", "cumulative MSE_k (normalised units)"),
        )
        figures.setdefault(spec.get("table", key), []).append(path.name)
    report = out / "REPORT.md"
    report.write_text(render_report(results, figures))
    return report
