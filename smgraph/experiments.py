"""Reproduce the paper's experiments in one command, with a generated report.

    python -m smgraph.experiments paper --data data/ --out results/ [--quick] [--seeds 3]
    python -m smgraph.experiments plan            # list every run and evaluation, run nothing
    python -m smgraph.experiments report --out results/   # rebuild REPORT.md from results.json

The *plan* (:func:`paper_plan`) is a typed description of every table: each cell
names the trained configuration (:class:`Variant`: model, edges, edge types,
prediction steps, ...), the test split, the evaluation length and the metric.
Every distinct variant is trained once per seed and every distinct (variant,
split, steps) evaluated once, so one trained model serves every table whose
settings coincide (the supervised NRI-rnn of Table 1 is also Table 2's NRI,
Table 3's supervised row, Table 4's d = 2 row and Table 5's PS 10 column).

The paper's tables are trained under the authors' budget (``protocol="paper"``,
:mod:`smgraph.config`) and every cell is scored twice: ours and as the authors'
code scored (:mod:`smgraph.paper_scoring`); the authors' baselines
(``*-paper``) sit beside ours. Four tables go beyond the paper: unsupervised edge
recovery, the long horizon, the dense protocol against the paper's at equal
gradient steps and equal training time, and SMG's burn-in off-by-one and scalar
units.

Runs are cached under ``OUT/runs/<variant>/seed<k>/``: a run with a
``done.json`` is not retrained, an evaluation with its JSON is not recomputed,
so rerunning the command after an interruption resumes where it stopped.
``--jobs N`` trains N runs at once in processes (sharing a GPU), the longest
first; ``--time-budget S`` starts nothing after S seconds and stops a running
run at its next epoch, so the plan can run in chunks of a fixed length.
The report (``OUT/REPORT.md``), the figures (PNG) and every number
(``OUT/results.json``) are regenerated from the cache at the end of each call.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from smgraph import paper_numbers as P
from smgraph.config import PAPER_MODEL_NAMES, PROTOCOLS, SMG_BURN_IN_MODELS
from smgraph.report import aggregate, write_report

__all__ = [
    "BASELINES",
    "MODELS",
    "SPLITS",
    "TEST_SPLITS",
    "CellSpec",
    "ColumnSpec",
    "ExperimentSettings",
    "Pending",
    "RowSpec",
    "TableSpec",
    "Variant",
    "build_curves",
    "build_tables",
    "ensure_datasets",
    "main",
    "paper_plan",
    "plan_evaluations",
    "plan_variants",
    "run_paper",
    "speed_table",
    "train_config",
]

MODELS = ("last", "linear", "mlp", "lstm", "nri-mlp", "nri-rnn", *PAPER_MODEL_NAMES)
BASELINES = ("last", "linear", "mlp", "lstm", *PAPER_MODEL_NAMES)
NRI = ("nri-mlp", "nri-rnn")
EDGE_MODES = ("supervised", "unsupervised")
TEST_SPLITS = P.ABLATION_SPLITS
SPLITS = ("train", "valid", *TEST_SPLITS)
#: Metrics of an evaluation, then metrics of the training run itself (from done.json).
METRICS = ("mse", "msen", "edge_accuracy", "edge_f1", "train_steps", "train_seconds")
RUN_METRICS = ("train_steps", "train_seconds")
#: Sparsity prior of the edge-recovery experiment: P(no edge), P(edge). The true hand
#: graph has 16 directed edges of 132 pairs (0.12), NRI's own sparsity prior used 0.91.
SPARSITY_PRIOR = (0.9, 0.1)
#: The F1 the unsupervised edge recovery aims at (the paper reached 0.176).
TARGET_F1 = 0.9
#: Node slots of the authors' data (12: a three-finger hand's missing finger padded).
PAPER_NODE_SLOTS = 12
#: How a dense-protocol run is matched to its paper-protocol twin's budget.
MATCHES = ("steps", "seconds")
#: Row labels of the authors' baselines beside the paper's own labels.
ROW_LABELS = {
    **P.ROW_LABELS,
    "linear": "Linear (ours)",
    "mlp": "MLP (ours)",
    "lstm": "LSTM (ours)",
    "linear-paper": "Linear (authors')",
    "mlp-paper": "MLP (authors')",
    "lstm-paper": "LSTM (authors')",
}


# ----------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class Variant:
    """One trained configuration (everything but the seed).

    model: one of :data:`MODELS`. edges: ``"supervised"``/``"unsupervised"`` for the NRI
    models, ``None`` for the baselines. edge_types: 2 or 3. prediction_steps: predicted
    frames per training window (the paper protocol trains on ``prediction_steps - 1``,
    SMG's slice). skip_first: the decoder skips edge type 0. prior: KL prior over edge
    types (unsupervised NRI only), ``None`` = uniform. protocol: ``"paper"`` or
    ``"dense"`` (:mod:`smgraph.config`). normalisation: ``"minmax"`` (ours) or
    ``"scalar"`` (SMG's). smg_burn_in: SMG's burn-in off-by-one (``nri-rnn``,
    ``lstm-paper``). match: a dense run given the budget its paper-protocol twin
    (:attr:`source`) used: ``"steps"`` (as many gradient steps) or ``"seconds"`` (as
    much training time).
    """

    model: str
    edges: str | None = None
    edge_types: int = 2
    prediction_steps: int = 10
    skip_first: bool = False
    prior: tuple[float, ...] | None = None
    protocol: str = "paper"
    normalisation: str = "minmax"
    smg_burn_in: bool = False
    match: str | None = None

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"Variant.model must be one of {MODELS}, got {self.model!r}")
        if self.model in NRI:
            if self.edges not in EDGE_MODES:
                raise ValueError(
                    f"Variant.edges must be one of {EDGE_MODES} for {self.model}, "
                    f"got {self.edges!r}"
                )
        elif self.edges is not None or self.skip_first or self.prior is not None:
            raise ValueError(
                f"Variant.edges, skip_first and prior apply to NRI models only, not {self.model!r}"
            )
        if self.edge_types not in (2, 3):
            raise ValueError(f"Variant.edge_types must be 2 or 3, got {self.edge_types!r}")
        if not isinstance(self.prediction_steps, int) or not 2 <= self.prediction_steps <= 45:
            raise ValueError(
                f"Variant.prediction_steps must be an int in [2, 45], got {self.prediction_steps!r}"
            )
        if self.prior is not None:
            if self.edges != "unsupervised" or len(self.prior) != self.edge_types:
                raise ValueError(
                    "Variant.prior needs edges='unsupervised' and edge_types entries, got "
                    f"{self.prior!r} with edges={self.edges!r}, edge_types={self.edge_types}"
                )
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"Variant.protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        if self.normalisation not in ("minmax", "scalar"):
            raise ValueError(
                f"Variant.normalisation must be 'minmax' or 'scalar', got {self.normalisation!r}"
            )
        if self.smg_burn_in and self.model not in SMG_BURN_IN_MODELS:
            raise ValueError(
                f"Variant.smg_burn_in applies to {SMG_BURN_IN_MODELS}, not {self.model!r}"
            )
        if self.match is not None and (self.match not in MATCHES or self.protocol != "dense"):
            raise ValueError(
                f"Variant.match must be one of {MATCHES} with protocol='dense', got "
                f"{self.match!r} with protocol={self.protocol!r}"
            )

    @property
    def key(self) -> str:
        """A stable, filesystem-safe name, e.g. ``nri-rnn_sup_d2_ps10``."""
        parts = [self.model]
        if self.edges is not None:
            parts.append(self.edges[:3] + (f"_d{self.edge_types}"))
        parts.append(f"ps{self.prediction_steps}")
        if self.skip_first:
            parts.append("skip")
        if self.prior is not None:
            parts.append("prior" + "-".join(f"{p:g}" for p in self.prior))
        if self.protocol != "paper":
            parts.append(self.protocol)
        if self.normalisation != "minmax":
            parts.append(self.normalisation)
        if self.smg_burn_in:
            parts.append("smgburnin")
        if self.match is not None:
            parts.append(f"{self.match}-of-paper")
        return "_".join(parts)

    @property
    def row(self) -> str:
        """The paper's row key (``paper_numbers.ROW_LABELS``), e.g. ``nri-rnn-supervised``."""
        return self.model if self.edges is None else f"{self.model}-{self.edges}"

    @property
    def source(self) -> Variant | None:
        """The paper-protocol run whose budget a matched run takes (``None`` unmatched)."""
        if self.match is None:
            return None
        return dataclasses.replace(self, protocol="paper", match=None)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["prior"] = None if self.prior is None else list(self.prior)
        return d


@dataclass(frozen=True)
class CellSpec:
    """One number of a table: ``metric`` of ``variant`` on ``split``, evaluated for
    ``steps`` predicted frames; ``k`` picks MSE_k / MSEn_k (``k <= steps``)."""

    variant: Variant
    split: str
    steps: int
    metric: str
    k: int | None = None

    def __post_init__(self) -> None:
        if self.split not in TEST_SPLITS:
            raise ValueError(f"CellSpec.split must be one of {TEST_SPLITS}, got {self.split!r}")
        if self.metric not in METRICS:
            raise ValueError(f"CellSpec.metric must be one of {METRICS}, got {self.metric!r}")
        if self.metric in ("mse", "msen") and (self.k is None or not 1 <= self.k <= self.steps):
            raise ValueError(f"CellSpec.k must be in [1, steps={self.steps}], got {self.k!r}")


@dataclass(frozen=True)
class ColumnSpec:
    """A table column: key, printed label and printing scale (values shown / scale)."""

    key: str
    label: str
    scale: float | None = None
    digits: int = 3
    fmt: str = "f"


@dataclass(frozen=True)
class RowSpec:
    """A table row: its cells (``None`` = not measured) and the paper's values."""

    key: str
    label: str
    cells: tuple[CellSpec | None, ...]
    paper: tuple[float | None, ...]


@dataclass(frozen=True)
class TableSpec:
    """A table of the report."""

    key: str
    title: str
    paper_table: str | None
    caption: str
    row_header: str
    columns: tuple[ColumnSpec, ...]
    rows: tuple[RowSpec, ...]
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for r in self.rows:
            if len(r.cells) != len(self.columns) or len(r.paper) != len(self.columns):
                raise ValueError(f"table {self.key}: row {r.key} does not match the columns")


def _nri(edges: str, model: str = "nri-rnn", **kw: Any) -> Variant:
    return Variant(model, edges, **kw)


#: The paper's row whose numbers sit beside each of our rows (the authors' baselines
#: and ours both face the paper's Linear / MLP / LSTM).
_PAPER_ROW = {"linear-paper": "linear", "mlp-paper": "mlp", "lstm-paper": "lstm"}

#: Table 1's rows: the paper's order, the authors' baselines after ours.
MODEL_ROWS = (
    "last",
    "linear",
    "linear-paper",
    "mlp",
    "mlp-paper",
    "lstm",
    "lstm-paper",
    "nri-mlp-unsupervised",
    "nri-rnn-unsupervised",
    "nri-mlp-supervised",
    "nri-rnn-supervised",
)


def _row_variant(row_key: str, protocol: str) -> Variant:
    if row_key in BASELINES:
        return Variant(row_key, protocol=protocol)
    model, edges = row_key.rsplit("-", 1)
    return _nri(edges, model, protocol=protocol)


def paper_plan(
    prediction_steps: Sequence[int] = (5, 10, 15, 20, 25),
    long_steps: int = 25,
    protocol: str = "paper",
) -> tuple[TableSpec, ...]:
    """Every table of the report, in order (the paper's six, then four beyond it).

    ``prediction_steps`` are Table 5's training lengths; ``long_steps`` is the test length
    of Table 2, Table 5 and the long-horizon table (the paper: 25); ``protocol`` trains
    the paper's tables (``"paper"``: the authors' budget; ``"dense"``: ours). Every cell
    is scored both ways (ours and as the paper scored, :mod:`smgraph.paper_scoring`).
    """
    if long_steps < max(prediction_steps) or long_steps < 10:
        raise ValueError(
            f"long_steps must be >= 10 and >= max(prediction_steps)={max(prediction_steps)}, "
            f"got {long_steps}"
        )
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    base = "test_base"
    pr = protocol
    tables: list[TableSpec] = []

    # Table 1 (paper II): every model on test_base, 10 steps.
    rows = []
    mc = P.MODEL_COMPARISON
    for row_key in MODEL_ROWS:
        v = _row_variant(row_key, pr)
        cells = (
            CellSpec(v, base, 10, "mse", 5),
            CellSpec(v, base, 10, "mse", 10),
            CellSpec(v, base, 10, "msen", 10),
        )
        prow = mc[_PAPER_ROW.get(row_key, row_key)]
        paper = tuple(prow[c] for c in ("mse_5", "mse_10", "msen_10"))
        rows.append(RowSpec(row_key, ROW_LABELS[row_key], cells, paper))
    tables.append(
        TableSpec(
            "model_comparison",
            "Table 1: model comparison on test_base",
            P.PAPER_TABLE["model_comparison"],
            "All models trained for 10 predicted steps, tested for 10 on test_base. Ours: "
            "per-coordinate units, supervised NRI decoding along the edges its encoder infers, "
            "MSEn = error / squared motion (1 = standing still). Paper-scored: SMG's scalar "
            "units, supervised NRI along the true edges, MSEn = the sum of the frames' MSE / "
            "0.7185 (SMG's 'normalized to length').",
            "model",
            (
                ColumnSpec("mse_5", "MSE_5", P.MODEL_COMPARISON_SCALE["mse_5"]),
                ColumnSpec("mse_10", "MSE_10", P.MODEL_COMPARISON_SCALE["mse_10"]),
                ColumnSpec("msen_10", "MSEn_10", P.MODEL_COMPARISON_SCALE["msen_10"]),
            ),
            tuple(rows),
        )
    )

    # Table 2 (paper III): ablation, trained 10, tested long_steps on every test split.
    rows = []
    for row_key in ("mlp", "mlp-paper", "lstm", "lstm-paper", "nri-rnn-supervised"):
        v = _row_variant(row_key, pr)
        cells = tuple(CellSpec(v, s, long_steps, "mse", long_steps) for s in TEST_SPLITS)
        prow = P.ABLATION[_PAPER_ROW.get(row_key, row_key)]
        paper = tuple(prow[s] for s in TEST_SPLITS)
        label = "NRI-rnn (sup.)" if row_key.startswith("nri") else ROW_LABELS[row_key]
        rows.append(RowSpec(row_key, label, cells, paper))
    tables.append(
        TableSpec(
            "ablation",
            f"Table 2: ablation, MSE_{long_steps} on every test set",
            P.PAPER_TABLE["ablation"],
            f"Models trained for 10 predicted steps, tested for {long_steps}. test_fingers' "
            f"three-finger hands are padded to {PAPER_NODE_SLOTS} node slots (the missing "
            "finger's nodes still and disconnected, as the authors' data): a fixed-size model "
            "runs on the slots; ours scores the 9 real nodes, the paper-scored all 12.",
            "model",
            tuple(ColumnSpec(s, s, P.ABLATION_SCALE) for s in TEST_SPLITS),
            tuple(rows),
        )
    )

    # Table 3 (paper IV): connectivity.
    rows = []
    for edges in EDGE_MODES:
        v = _nri(edges, protocol=pr)
        cells = (
            CellSpec(v, base, 10, "mse", 10),
            CellSpec(v, base, 10, "edge_accuracy"),
            CellSpec(v, base, 10, "edge_f1"),
        )
        paper = tuple(P.CONNECTIVITY[edges][c] for c in ("mse_10", "edge_accuracy", "edge_f1"))
        rows.append(RowSpec(edges, edges, cells, paper))
    tables.append(
        TableSpec(
            "connectivity",
            "Table 3: connectivity inference (NRI-rnn)",
            P.PAPER_TABLE["connectivity"],
            "Edge accuracy and F1 over directed pairs on test_base, of the edges the encoder "
            "infers. Ours: over all hands, the best relabelling of edge types for unsupervised "
            "models. Paper-scored: per hand, types as they come (SMG's loop), averaged.",
            "training",
            (
                ColumnSpec("mse_10", "MSE_10", P.CONNECTIVITY_MSE_SCALE),
                ColumnSpec("edge_accuracy", "accuracy", None),
                ColumnSpec("edge_f1", "F1", None),
            ),
            tuple(rows),
        )
    )

    # Table 4 (paper V): edge types.
    rows = []
    for d in (2, 3):
        for edges in EDGE_MODES:
            v = _nri(edges, edge_types=d, protocol=pr)
            rows.append(
                RowSpec(
                    f"{edges}-{d}",
                    f"d = {d}, {edges}",
                    (CellSpec(v, base, 10, "mse", 10),),
                    (P.EDGE_TYPES[d][edges],),
                )
            )
    tables.append(
        TableSpec(
            "edge_types",
            "Table 4: number of edge types (NRI-rnn)",
            P.PAPER_TABLE["edge_types"],
            "MSE_10 on test_base with 2 (none/edge) or 3 (none/proximal-to-distal/"
            "distal-to-proximal) edge types.",
            "edge types, training",
            (ColumnSpec("mse_10", "MSE_10", P.EDGE_TYPES_SCALE),),
            tuple(rows),
        )
    )

    # Table 5 (paper VI): prediction steps in training; rows MSE_k, columns PS.
    ks = tuple(k for k in (5, 10, 15, 20, 25) if k <= long_steps)
    rows = []
    for k in ks:
        cells = tuple(
            CellSpec(
                _nri("supervised", prediction_steps=ps, protocol=pr), base, long_steps, "mse", k
            )
            for ps in prediction_steps
        )
        paper = tuple(P.PREDICTION_STEPS.get(ps, {}).get(k) for ps in prediction_steps)
        rows.append(RowSpec(f"mse_{k}", f"MSE_{k}", cells, paper))
    tables.append(
        TableSpec(
            "prediction_steps",
            "Table 5: predicted steps in training (sup. NRI-rnn)",
            P.PAPER_TABLE["prediction_steps"],
            f"Trained with PS predicted steps (the paper protocol: PS - 1 targets, SMG's "
            f"window), tested for {long_steps} on test_base.",
            "test metric",
            tuple(
                ColumnSpec(str(ps), f"PS {ps}", P.PREDICTION_STEPS_SCALE) for ps in prediction_steps
            ),
            tuple(rows),
        )
    )

    # Beyond the paper: unsupervised edge recovery with a sparsity prior and skip-first.
    rows = []
    for key, label, v, paper in (
        (
            "supervised",
            "supervised (reference)",
            _nri("supervised", protocol=pr),
            P.CONNECTIVITY["supervised"],
        ),
        (
            "unsupervised",
            "unsupervised, uniform prior (paper's setting)",
            _nri("unsupervised", protocol=pr),
            P.CONNECTIVITY["unsupervised"],
        ),
        (
            "unsupervised-sparse",
            f"unsupervised, prior {list(SPARSITY_PRIOR)} + skip-first",
            _nri("unsupervised", skip_first=True, prior=SPARSITY_PRIOR, protocol=pr),
            None,
        ),
    ):
        cells = (
            CellSpec(v, base, 10, "mse", 10),
            CellSpec(v, base, 10, "edge_accuracy"),
            CellSpec(v, base, 10, "edge_f1"),
        )
        pv = (
            (None, None, None)
            if paper is None
            else tuple(paper[c] for c in ("mse_10", "edge_accuracy", "edge_f1"))
        )
        rows.append(RowSpec(key, label, cells, pv))
    tables.append(
        TableSpec(
            "edge_recovery",
            "Beyond the paper: unsupervised edge recovery",
            None,
            "NRI-rnn on test_base. A sparsity prior in the KL term and a decoder that sends "
            "no message along edge type 0 give the 'no edge' type its meaning; ours takes the "
            f"best relabelling of edge types, the paper-scored does not. Target: F1 >= "
            f"{TARGET_F1}.",
            "training",
            (
                ColumnSpec("mse_10", "MSE_10", P.CONNECTIVITY_MSE_SCALE),
                ColumnSpec("edge_accuracy", "accuracy", None),
                ColumnSpec("edge_f1", "F1", None),
            ),
            tuple(rows),
            {"target_f1": TARGET_F1},
        )
    )

    # Beyond the paper: long horizon, does the NRI beat the MLP at 25 steps with
    # longer training rollouts?
    rows = []
    for key, label, v, p25 in (
        ("mlp-ps10", "MLP, trained 10 steps", Variant("mlp", protocol=pr), P.ABLATION["mlp"][base]),
        (
            "mlp-ps25",
            f"MLP, trained {long_steps} steps",
            Variant("mlp", prediction_steps=long_steps, protocol=pr),
            None,
        ),
        (
            "nri-rnn-ps10",
            "sup. NRI-rnn, trained 10 steps",
            _nri("supervised", protocol=pr),
            P.ABLATION["nri-rnn-supervised"][base],
        ),
        (
            "nri-rnn-ps25",
            f"sup. NRI-rnn, trained {long_steps} steps",
            _nri("supervised", prediction_steps=long_steps, protocol=pr),
            None,
        ),
    ):
        cells = (
            CellSpec(v, base, long_steps, "mse", 10),
            CellSpec(v, base, long_steps, "mse", long_steps),
        )
        rows.append(RowSpec(key, label, cells, (None, p25)))
    tables.append(
        TableSpec(
            "long_horizon",
            f"Beyond the paper: long horizon ({long_steps} steps on test_base)",
            None,
            "The paper's NRI loses to the MLP at 25 steps on test_base (3.303 vs 2.250 "
            "x1e-3). Here both are also trained on longer rollouts.",
            "model",
            (
                ColumnSpec("mse_10", "MSE_10", P.ABLATION_SCALE),
                ColumnSpec("mse_25", f"MSE_{long_steps}", P.ABLATION_SCALE),
            ),
            tuple(rows),
        )
    )

    # Beyond the paper: the dense-window protocol against the paper's, the dense run
    # given as many gradient steps, or as much training time, as the paper's run took.
    rows = []
    paper_run = _nri("supervised", protocol="paper")
    for key, label, v in (
        ("paper", "paper protocol (one window a hand, SMG's budget)", paper_run),
        (
            "dense-steps",
            "dense windows, as many gradient steps",
            _nri("supervised", protocol="dense", match="steps"),
        ),
        (
            "dense-seconds",
            "dense windows, as much training time",
            _nri("supervised", protocol="dense", match="seconds"),
        ),
    ):
        cells = (
            CellSpec(v, base, long_steps, "mse", 10),
            CellSpec(v, base, long_steps, "mse", long_steps),
            CellSpec(v, base, long_steps, "train_steps"),
            CellSpec(v, base, long_steps, "train_seconds"),
        )
        rows.append(RowSpec(key, label, cells, (None, None, None, None)))
    tables.append(
        TableSpec(
            "protocols",
            "Beyond the paper: dense windows against the paper's protocol (sup. NRI-rnn)",
            None,
            "The dense protocol visits every window of every hand (36 a hand); here it stops "
            "after the gradient steps, or the training seconds (validation included), that the "
            "paper-protocol run of the same seed used. Seconds are of this machine, with the "
            "other runs sharing it.",
            "training",
            (
                ColumnSpec("mse_10", "MSE_10", P.ABLATION_SCALE),
                ColumnSpec("mse_25", f"MSE_{long_steps}", P.ABLATION_SCALE),
                ColumnSpec("train_steps", "gradient steps", None, 0),
                ColumnSpec("train_seconds", "training s", None, 0),
            ),
            tuple(rows),
        )
    )

    # Beyond the paper: what SMG's burn-in off-by-one and scalar normalisation do here.
    rows = []
    for key, label, v in (
        ("ours", "5 true frames, per-coordinate units", _nri("supervised", protocol=pr)),
        (
            "smg-burn-in",
            "SMG's burn-in (6 true frames)",
            _nri("supervised", protocol=pr, smg_burn_in=True),
        ),
        (
            "scalar",
            "trained in SMG's scalar units",
            _nri("supervised", protocol=pr, normalisation="scalar"),
        ),
        (
            "smg-both",
            "both, as SMG",
            _nri("supervised", protocol=pr, normalisation="scalar", smg_burn_in=True),
        ),
    ):
        cells = (
            CellSpec(v, base, 10, "mse", 5),
            CellSpec(v, base, 10, "mse", 10),
        )
        rows.append(RowSpec(key, label, cells, (None, None)))
    tables.append(
        TableSpec(
            "smg_fidelity",
            "Beyond the paper: SMG's burn-in off-by-one and scalar units (sup. NRI-rnn)",
            None,
            "SMG's recurrent decoder feeds the truth while step <= burn_in_steps, so its "
            "second prediction starts from the true first target; it also trains in one "
            "scalar unit for all coordinates. Each row is trained and scored that way on "
            "our stores (the paper-scored column also decodes along the true edges).",
            "training",
            (
                ColumnSpec("mse_5", "MSE_5", P.MODEL_COMPARISON_SCALE["mse_5"]),
                ColumnSpec("mse_10", "MSE_10", P.MODEL_COMPARISON_SCALE["mse_10"]),
            ),
            tuple(rows),
        )
    )
    return tuple(tables)


def _all_cells(tables: Iterable[TableSpec]) -> Iterable[CellSpec]:
    for t in tables:
        for r in t.rows:
            for c in r.cells:
                if c is not None:
                    yield c


def plan_variants(tables: Iterable[TableSpec]) -> list[Variant]:
    """The distinct trained configurations of the plan, in first-use order."""
    return list(dict.fromkeys(c.variant for c in _all_cells(tables)))


def plan_evaluations(tables: Iterable[TableSpec]) -> dict[Variant, list[tuple[str, int]]]:
    """For each variant, its distinct evaluations ``(split, steps)`` (a variant with only
    run metrics has none)."""
    out: dict[Variant, list[tuple[str, int]]] = {}
    for c in _all_cells(tables):
        evals = out.setdefault(c.variant, [])
        if c.metric not in RUN_METRICS and (c.split, c.steps) not in evals:
            evals.append((c.split, c.steps))
    return out


# ----------------------------------------------------------------------------- settings


@dataclass
class ExperimentSettings:
    """How to run the plan.

    data: directory of the zarr stores (generated there when missing). out: results
    directory. quick: tiny data, tiny models, few epochs (a few-minute look).
    seeds: seeds 0..seeds-1 (mean and std over them). device: ``auto``/``cpu``/``cuda``.
    protocol: the training protocol of the paper's tables (``"paper"``: the authors'
    budget, :func:`smgraph.config.paper_defaults`; ``"dense"``: ours).
    The remaining fields override the mode's defaults (``None`` keeps them): epochs,
    max_train_batches, hidden (every hidden width), batch_size, patience, configs /
    elasticities / draws (dataset sizes for generation), prediction_steps (Table 5),
    long_steps (the long test length), bench (time the models with ``smgraph.bench``),
    bench_repeats (timed passes per model), threads (torch intra-op threads for
    training and evaluation; quick mode: 1, tiny models run fastest on one), generate
    (write missing stores), jobs (runs trained at once in separate processes; each
    gets ``threads`` or one torch thread), tf32 (TF32 products on CUDA), train_subset
    (train every run on the first K hands), time_budget (seconds: after them no run or
    evaluation starts and a running one stops at its next epoch, resumable; the report
    is written from what finished, and the same command continues), cpu_models (models
    trained and evaluated on the CPU whatever ``device`` says: on a GPU machine the
    small baselines run faster on its cores than through kernel launches, beside the
    GPU's runs).
    """

    data: Path = Path("data")
    out: Path = Path("results")
    quick: bool = False
    seeds: int | None = None
    device: str = "auto"
    protocol: str = "paper"
    epochs: int | None = None
    max_train_batches: int | None = None
    hidden: int | None = None
    batch_size: int | None = None
    patience: int | None = None
    configs: int | None = None
    elasticities: int | None = None
    draws: int | None = None
    prediction_steps: tuple[int, ...] = (5, 10, 15, 20, 25)
    long_steps: int = 25
    bench: bool = True
    bench_repeats: int | None = None
    threads: int | None = None
    jobs: int = 1
    generate: bool = True
    tf32: bool = False
    train_subset: int | None = None
    time_budget: float | None = None
    cpu_models: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.data = Path(self.data)
        self.out = Path(self.out)
        if self.seeds is None:
            self.seeds = 1 if self.quick else 3
        if self.threads is None and self.quick:
            self.threads = 1
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be one of auto, cpu, cuda; got {self.device!r}")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        for name in (
            "seeds",
            "epochs",
            "max_train_batches",
            "hidden",
            "batch_size",
            "patience",
            "configs",
            "elasticities",
            "draws",
            "bench_repeats",
            "threads",
            "jobs",
            "train_subset",
        ):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
                raise ValueError(f"{name} must be an int >= 1 (or None), got {v!r}")
        if self.time_budget is not None and not (
            isinstance(self.time_budget, int | float) and self.time_budget > 0
        ):
            raise ValueError(
                f"time_budget must be a number of seconds > 0, got {self.time_budget!r}"
            )
        self.cpu_models = tuple(self.cpu_models)
        bad = sorted(set(self.cpu_models) - set(MODELS))
        if bad:
            raise ValueError(f"cpu_models {bad} are not models; choose from {MODELS}")
        self.prediction_steps = tuple(int(p) for p in self.prediction_steps)
        if not self.prediction_steps or min(self.prediction_steps) < 2:
            raise ValueError(
                f"prediction_steps must be non-empty ints >= 2, got {self.prediction_steps}"
            )

    @property
    def seed_list(self) -> list[int]:
        return list(range(int(self.seeds or 1)))

    def device_for(self, model: str) -> str:
        """Where ``model`` trains and is evaluated (``cpu_models`` run on the CPU)."""
        return "cpu" if model in self.cpu_models else self.device

    def mode(self) -> str:
        return "quick" if self.quick else "paper"


#: Defaults of the quick mode (a few minutes on a laptop CPU).
QUICK = {"epochs": 3, "max_train_batches": 20, "hidden": 32, "batch_size": 16}


def train_config(variant: Variant, seed: int, settings: ExperimentSettings, out: Path) -> Any:
    """The :class:`smgraph.config.TrainConfig` of one run.

    A paper-protocol run starts from the model's paper budget
    (:func:`smgraph.config.paper_defaults`); the settings given (and quick mode's)
    override it. A matched dense run (``variant.match``) takes ``max_steps`` or
    ``max_seconds`` from its source run's ``done.json`` once that exists.
    """
    from smgraph.config import TrainConfig, paper_defaults

    kw: dict[str, Any] = {}
    if variant.protocol == "paper":
        kw.update(paper_defaults(variant.model))
    kw.update(
        {
            "data": str(settings.data),
            "out": str(out),
            "model": variant.model,
            "edge_types": variant.edge_types,
            "prediction_steps": variant.prediction_steps,
            "seed": int(seed),
            "device": settings.device_for(variant.model),
            "protocol": variant.protocol,
            "normalisation": variant.normalisation,
            "smg_burn_in": variant.smg_burn_in,
            "tf32": settings.tf32,
            "train_subset": settings.train_subset,
        }
    )
    if variant.edges is not None:
        kw["edges"] = variant.edges
        kw["skip_first"] = variant.skip_first
        kw["prior"] = None if variant.prior is None else list(variant.prior)
    quick = QUICK if settings.quick else {}
    for name in ("epochs", "max_train_batches", "batch_size", "patience"):
        value = getattr(settings, name)
        value = quick.get(name) if value is None else value
        if value is not None:
            kw[name] = value
    hidden = settings.hidden if settings.hidden is not None else quick.get("hidden")
    if hidden is not None:
        kw["encoder_hidden"] = hidden
        kw["decoder_hidden"] = hidden
        kw["extra"] = {**kw.get("extra", {}), "baseline_hidden": hidden}
    if variant.source is not None:
        # scored on the paper run's frames (its first predicted frame), so the two compare
        kw["eval_t0"] = paper_defaults(variant.model)["eval_t0"]
        source = run_dir(settings, variant.source, seed) / DONE_FILE
        if source.is_file():
            info = json.loads(source.read_text())
            if variant.match == "steps":
                kw["max_steps"] = max(1, int(info.get("train_steps") or 1))
            else:
                kw["max_seconds"] = max(1e-3, float(info.get("epoch_seconds") or 1e-3))
    return TrainConfig(**kw)


# ----------------------------------------------------------------------------- datasets


def _store_path(data: Path, split: str) -> Path:
    return Path(data) / f"{split}.zarr"


def store_identity(data: Path, splits: Sequence[str]) -> dict[str, Any]:
    """What the content of each present store depends on: its sample count, seed and
    generation protocol (``{split: {...}}``; absent stores are left out). A cached run
    or evaluation is reused only while these stay the same, wherever the stores live."""
    import zarr

    out: dict[str, Any] = {}
    for split in splits:
        path = _store_path(data, split)
        if path.is_dir():
            group = zarr.open_group(str(path), mode="r")
            attrs = group.attrs
            out[split] = {
                "samples": int(group["positions"].shape[0]),
                "seed": attrs.get("seed"),
                "protocol": attrs.get("protocol"),
            }
    return out


def _check_identity(where: Path, cached: dict[str, Any], identity: dict[str, Any]) -> None:
    """Raise ``ValueError`` when ``cached`` (from a cache file) names stores that differ now."""
    changed = sorted(s for s in cached if s in identity and cached[s] != identity[s])
    if changed:
        raise ValueError(
            f"{where} was made from other {', '.join(changed)} data than --data holds now; "
            "use another --out or delete it"
        )


def dataset_sizes(data: Path) -> dict[str, int]:
    """Samples per split store present under ``data``."""
    return {split: ident["samples"] for split, ident in store_identity(data, SPLITS).items()}


def generate_command(settings: ExperimentSettings, splits: Sequence[str] = SPLITS) -> list[str]:
    """The ``python -m softsim.generate`` command line that writes ``splits``.

    Paper mode keeps the generator's defaults (the paper's protocol: 30 configurations,
    4 elasticities, 3 draws); quick mode asks for :data:`QUICK_DATA`; explicit
    ``configs`` / ``elasticities`` / ``draws`` settings override either.
    """
    cmd = [sys.executable, "-m", "softsim.generate", "--out", str(settings.data)]
    cmd += ["--splits", *splits]
    sizes = {
        "configs": settings.configs,
        "elasticities": settings.elasticities,
        "draws": settings.draws,
    }
    if settings.quick:
        sizes = {k: (v if v is not None else QUICK_DATA[k]) for k, v in sizes.items()}
    for name, value in sizes.items():
        if value is not None:
            cmd += [f"--{name}", str(value)]
    if settings.device != "auto":
        cmd += ["--device", settings.device]
    return cmd


#: Dataset sizes of the quick mode (passed to softsim.generate).
QUICK_DATA = {"configs": 2, "elasticities": 1, "draws": 1}


def ensure_datasets(
    settings: ExperimentSettings, runner: Callable[[list[str]], None] | None = None
) -> list[str]:
    """Generate the stores that are missing under ``settings.data``; return their splits.

    ``runner`` runs a command line (default: :func:`subprocess.run`, checked). Raises
    ``FileNotFoundError`` when stores are missing and ``settings.generate`` is False,
    and ``RuntimeError`` when the generator leaves any missing.
    """
    missing = [s for s in SPLITS if not _store_path(settings.data, s).is_dir()]
    if not missing:
        return []
    if not settings.generate:
        raise FileNotFoundError(
            f"stores missing under {settings.data}: {', '.join(s + '.zarr' for s in missing)} "
            "(generate them with python -m softsim.generate, or drop --no-generate)"
        )
    cmd = generate_command(settings, missing)
    _log(f"generating {', '.join(missing)}: {' '.join(cmd[1:])}")
    try:
        if runner is None:
            subprocess.run(cmd, check=True)
        else:
            runner(cmd)
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(
            f"softsim.generate failed with exit status {exc.returncode} (its output is above); "
            f"command: {' '.join(cmd)}"
        ) from exc
    still = [s for s in SPLITS if not _store_path(settings.data, s).is_dir()]
    if still:
        raise RuntimeError(f"softsim.generate did not write {still} under {settings.data}")
    return missing


# ----------------------------------------------------------------------------- running


def _log(msg: str) -> None:
    print(
        f"[experiments {datetime.now(UTC).strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True
    )


def _write_json(path: Path, value: Any) -> None:
    """Atomic JSON write (a temporary sibling renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(value, indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def run_dir(settings: ExperimentSettings, variant: Variant, seed: int) -> Path:
    """Where the run of ``variant`` with ``seed`` lives."""
    return settings.out / "runs" / variant.key / f"seed{seed}"


DONE_FILE = "done.json"
#: TrainConfig fields allowed to differ between a cached run and a rerun (where and how
#: fast it ran, not what it computed).
_FREE_FIELDS = ("device", "threads", "data", "out", "tf32")
#: The stores a training run reads (their identity is checked on a cache hit).
TRAINING_SPLITS = ("train", "valid")


class Pending(RuntimeError):
    """A run or evaluation that cannot happen in this invocation: the time budget is
    spent, or it needs a run that is not done yet."""


def _past(deadline: float | None) -> bool:
    return deadline is not None and time.time() >= deadline


def train_run(
    variant: Variant, seed: int, settings: ExperimentSettings, deadline: float | None = None
) -> dict[str, Any]:
    """Train one run unless it is already done (resuming an interrupted one).

    Returns the run's ``done.json``: ``{variant, seed, train_seconds, epoch_seconds,
    train_steps, epochs_run, config, diverged, has_checkpoint, data}``. A run whose loss
    became non-finite is recorded as diverged (its best epoch so far, if any, is still
    evaluated). Raises ``ValueError`` when the cached run was made with other settings,
    :class:`Pending` when ``deadline`` (a ``time.time()`` value) passes first (the run
    stays resumable) or a matched run's source is not done.
    """
    from smgraph.config import differing_fields
    from smgraph.train import BEST_FILE, LAST_FILE, TrainingDiverged, TrainingPaused, train

    rdir = run_dir(settings, variant, seed)
    done = rdir / DONE_FILE
    if (
        variant.source is not None
        and not (run_dir(settings, variant.source, seed) / DONE_FILE).is_file()
    ):
        if done.is_file():
            return json.loads(done.read_text())
        raise Pending(f"{variant.key} seed {seed} waits for {variant.source.key}")
    cfg = train_config(variant, seed, settings, rdir)
    identity = store_identity(settings.data, TRAINING_SPLITS)
    if done.is_file():
        info = json.loads(done.read_text())
        old, new = info["config"], cfg.to_dict()
        diff = differing_fields(old, new, _FREE_FIELDS)
        if diff:
            raise ValueError(
                f"{rdir} holds a finished run with other settings ({', '.join(diff)}); "
                "use another --out or delete that run"
            )
        _check_identity(rdir, info.get("data", {}), identity)
        return info
    if _past(deadline):
        raise Pending(f"time budget spent before {variant.key} seed {seed}")
    resume = (rdir / LAST_FILE).is_file()
    metrics = rdir / "metrics.jsonl"
    before = _previous_seconds(metrics) if resume else 0.0
    _log(f"{'resuming' if resume else 'training'} {variant.key} seed {seed}")
    tic = time.perf_counter()
    diverged = None
    try:
        train(cfg, resume=resume, progress=False, deadline=deadline)
    except TrainingDiverged as exc:  # keep the last good epoch, say so in the report
        diverged = str(exc)
        _log(f"{variant.key} seed {seed} diverged: {diverged}")
    except TrainingPaused as exc:
        raise Pending(str(exc)) from None
    seconds = time.perf_counter() - tic
    rows = _metric_rows(metrics)
    info = {
        "variant": variant.to_dict(),
        "seed": seed,
        "train_seconds": before + seconds,
        "epoch_seconds": float(rows[-1].get("train_seconds_total", 0.0)) if rows else 0.0,
        "train_steps": int(rows[-1].get("steps", 0)) if rows else 0,
        "epochs_run": len(rows),
        "stop": rows[-1].get("stop") if rows else None,
        "config": cfg.to_dict(),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "diverged": diverged,
        "has_checkpoint": (rdir / BEST_FILE).is_file(),
        "data": identity,
    }
    _write_json(done, info)
    return info


def _metric_rows(metrics: Path) -> list[dict[str, Any]]:
    if not metrics.is_file():
        return []
    return [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]


def _previous_seconds(metrics: Path) -> float:
    """Training seconds recorded in metrics.jsonl (for a resumed run: the whole run)."""
    return sum(float(r.get("seconds", 0.0)) for r in _metric_rows(metrics))


def eval_path(settings: ExperimentSettings, variant: Variant, seed: int, split: str, steps: int):
    """The cached evaluation file of one (run, split, steps)."""
    return run_dir(settings, variant, seed) / f"eval_{split}_{steps}.json"


def evaluate_run(
    variant: Variant,
    seed: int,
    split: str,
    steps: int,
    settings: ExperimentSettings,
    deadline: float | None = None,
) -> dict[str, Any]:
    """Evaluate one trained run on ``split`` for ``steps`` predicted frames (cached),
    ours and paper-scored (:func:`smgraph.evaluate.evaluate`, splits padded to
    :data:`PAPER_NODE_SLOTS` node slots).

    A model that still cannot take the split is recorded as ``{"unsupported": reason}``
    (the paper's "-"); a run whose checkpoint is gone (committed results carry none) as
    ``{"missing": reason}``. Raises :class:`Pending` when ``deadline`` has passed.
    """
    from smgraph.evaluate import evaluate
    from smgraph.train import BEST_FILE

    rdir = run_dir(settings, variant, seed)
    path = eval_path(settings, variant, seed, split, steps)
    identity = store_identity(settings.data, (split,))
    if path.is_file():
        cached = json.loads(path.read_text())
        _check_identity(path, cached.get("data", {}), identity)
        return cached
    if not (rdir / BEST_FILE).is_file():
        return {"missing": f"no {BEST_FILE} in {rdir} to evaluate", "split": split, "steps": steps}
    if _past(deadline):
        raise Pending(f"time budget spent before evaluating {variant.key} seed {seed} on {split}")
    tic = time.perf_counter()
    try:
        result = evaluate(
            rdir,
            data=str(settings.data),
            split=split,
            steps=steps,
            plots=False,
            json_path=None,
            device=settings.device_for(variant.model),
            pad_nodes=PAPER_NODE_SLOTS,
        )
    except ValueError as exc:
        if "nodes" not in str(exc):
            raise
        result = {"unsupported": str(exc), "split": split, "steps": steps}
    result = dict(result)
    result["eval_seconds"] = time.perf_counter() - tic
    result["data"] = identity
    _write_json(path, result)
    return result


# ----------------------------------------------------------------------------- speed

BENCH_FILE = "bench.json"
SPEED_MODELS = ("mlp", "nri-mlp", "nri-rnn", "lstm")


def bench_command(settings: ExperimentSettings, path: Path) -> list[str]:
    """The ``python -m smgraph.bench`` command line writing its JSON to ``path``
    (fewer repeats in quick mode)."""
    cmd = [sys.executable, "-m", "smgraph.bench", "--json", str(path)]
    repeats = settings.bench_repeats or (5 if settings.quick else None)
    if repeats is not None:
        cmd += ["--repeats", str(repeats), "--warmup", str(min(5, max(1, repeats // 5)))]
    return cmd


def run_bench(
    settings: ExperimentSettings, runner: Callable[[list[str]], None] | None = None
) -> dict[str, Any] | None:
    """Time the models with ``smgraph.bench`` (cached in ``OUT/bench.json``)."""
    path = settings.out / BENCH_FILE
    if path.is_file():
        return json.loads(path.read_text())
    if not settings.bench:
        return None
    cmd = bench_command(settings, path)
    _log("timing inference: " + " ".join(cmd[1:]))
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


# ----------------------------------------------------------------------------- aggregation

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


# ----------------------------------------------------------------------------- the command

RESULTS_FILE = "results.json"


def _machine() -> str:
    text = (
        f"{platform.machine()} {platform.processor() or platform.system()}, "
        f"{os.cpu_count()} CPU threads"
    )
    try:
        import torch

        if torch.cuda.is_available():
            text += f", GPU {torch.cuda.get_device_name(0)}"
        else:
            text += ", no GPU"
    except Exception:  # torch missing or CUDA broken: the report still names the CPU
        pass
    return text


def settings_plan(settings: ExperimentSettings) -> tuple[TableSpec, ...]:
    """The plan for these settings (Table 5's training lengths, the long test length,
    the protocol)."""
    return paper_plan(settings.prediction_steps, settings.long_steps, settings.protocol)


def training_summary(settings: ExperimentSettings) -> str:
    """The training settings of the plan's runs (from the NRI-rnn's and the authors'
    baselines' configs)."""
    cfg = train_config(
        Variant("nri-rnn", "supervised", protocol=settings.protocol), 0, settings, settings.out
    )
    text = (
        f"{cfg.protocol} protocol"
        + (
            " (one window a hand an epoch at SMG's frames, SMG's early-stopping rule)"
            if cfg.protocol == "paper"
            else " (every window of every hand an epoch)"
        )
        + f": NRI at most {cfg.epochs} epochs"
        + ("" if cfg.max_train_batches is None else f" of at most {cfg.max_train_batches} batches")
        + f", batch {cfg.batch_size}, Adam lr {cfg.lr:g} x{cfg.lr_gamma:g} every "
        f"{cfg.lr_decay_every} epochs, early stopping "
        + ("off" if cfg.patience is None else f"patience {cfg.patience}")
        + f", NRI hidden {cfg.encoder_hidden}/{cfg.decoder_hidden}"
    )
    if cfg.protocol == "paper":
        for m in ("linear-paper", "lstm-paper"):
            c = train_config(Variant(m, protocol="paper"), 0, settings, settings.out)
            text += f"; {m}: at most {c.epochs} epochs, early stopping " + (
                "off" if c.patience is None else f"patience {c.patience}"
            )
    if settings.train_subset is not None:
        text += f"; the first {settings.train_subset} training hands only"
    if settings.threads is not None:
        text += f", {settings.threads} torch thread(s)"
    if settings.tf32:
        text += ", TF32 products on CUDA"
    return text


def run_paper(settings: ExperimentSettings) -> dict[str, Any]:
    """Run (or resume) the whole plan and write ``REPORT.md``, figures and ``results.json``.

    With ``settings.time_budget`` no run or evaluation starts after that many seconds
    and a running one stops at its next epoch; what finished is reported and cached,
    and the same call continues from there. Returns the results dict that was written.
    """
    started = datetime.now(UTC)
    tic = time.perf_counter()
    deadline = None if settings.time_budget is None else time.time() + settings.time_budget
    settings.out.mkdir(parents=True, exist_ok=True)
    tables = settings_plan(settings)
    generated = ensure_datasets(settings)
    generation_seconds = time.perf_counter() - tic
    threads_before = None
    if settings.threads is not None:
        import torch

        threads_before = torch.get_num_threads()
        torch.set_num_threads(settings.threads)
    if settings.tf32:
        import torch

        torch.set_float32_matmul_precision("high")
    try:
        return _run_plan(settings, tables, started, tic, generated, generation_seconds, deadline)
    finally:
        if threads_before is not None:
            import torch

            torch.set_num_threads(threads_before)


def _train_and_evaluate(
    variant: Variant,
    seed: int,
    evaluations: list[tuple[str, int]],
    settings: ExperimentSettings,
    deadline: float | None,
) -> bool:
    """Worker of :func:`_run_parallel`: one run and its evaluations, into the cache.
    Returns whether it trained (False: it was cached, or is pending)."""
    import torch

    torch.set_num_threads(settings.threads or 1)
    if settings.tf32:
        torch.set_float32_matmul_precision("high")
    was_done = (run_dir(settings, variant, seed) / DONE_FILE).is_file()
    try:
        info = train_run(variant, seed, settings, deadline)
        if info.get("has_checkpoint") is not False:
            for split, steps in evaluations:
                evaluate_run(variant, seed, split, steps, settings, deadline)
    except Pending as exc:
        _log(f"pending: {exc}")
        return False
    return not was_done


def _incomplete(
    settings: ExperimentSettings, v: Variant, seed: int, evaluations: list[tuple[str, int]]
) -> bool:
    if not (run_dir(settings, v, seed) / DONE_FILE).is_file():
        return True
    return any(not eval_path(settings, v, seed, sp, k).is_file() for sp, k in evaluations)


def _run_parallel(
    settings: ExperimentSettings,
    variants: Sequence[Variant],
    evaluations: Mapping[Variant, list[tuple[str, int]]],
    seeds: Sequence[int],
    deadline: float | None = None,
) -> int:
    """Train and evaluate every missing run in ``settings.jobs`` processes; returns how
    many were trained. Runs matched to another run's budget go in a second wave, once
    their sources are done. The results land in the cache, which the caller then reads.

    The longest runs start first (the authors' LSTM, then the NRI-rnn, ...), so the
    last wave is not one long run alone."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    order = {m: i for i, m in enumerate(("lstm-paper", "nri-rnn", "nri-mlp", "lstm"))}

    def todo(wave: int) -> list[tuple[Variant, int]]:
        items = [
            (v, s)
            for s in seeds
            for v in variants
            if (v.source is not None) == (wave == 1) and _incomplete(settings, v, s, evaluations[v])
        ]
        return sorted(items, key=lambda vs: order.get(vs[0].model, len(order)))

    trained = 0
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=settings.jobs, mp_context=ctx) as pool:
        for wave in (0, 1):
            items = todo(wave)
            if not items or _past(deadline):
                continue
            _log(f"{len(items)} runs on {settings.jobs} processes")
            futures = {
                pool.submit(_train_and_evaluate, v, s, evaluations[v], settings, deadline): (v, s)
                for v, s in items
            }
            for f, (v, s) in futures.items():
                try:
                    trained += f.result()
                except Exception as exc:  # reported by the sequential pass, which retries it
                    _log(f"{v.key} seed {s} failed in a worker: {type(exc).__name__}: {exc}")
    return trained


def _run_plan(
    settings: ExperimentSettings,
    tables: tuple[TableSpec, ...],
    started: datetime,
    tic: float,
    generated: list[str],
    generation_seconds: float,
    deadline: float | None = None,
) -> dict[str, Any]:
    variants = plan_variants(tables)
    evaluations = plan_evaluations(tables)
    seeds = settings.seed_list
    warnings: list[str] = []
    if settings.quick:
        warnings.append(
            "quick mode: tiny data, tiny models and a few epochs. The numbers exercise every "
            "table; they are not a reproduction of the paper, and the reading below says how "
            "these particular numbers compare, nothing more."
        )

    trained_now = 0
    if settings.jobs > 1:
        trained_now = _run_parallel(settings, variants, evaluations, seeds, deadline)

    evals: dict[EvalKey, dict[str, Any]] = {}
    runs: dict[str, Any] = {}
    pending: list[str] = []
    total = len(variants) * len(seeds)
    i = 0
    # matched runs last: their sources train first
    ordered = [v for v in variants if v.source is None] + [v for v in variants if v.source]
    progressed = trained_now > 0

    def limit() -> float | None:
        """The deadline, once this call has made progress: a call whose budget ran out
        before anything finished (workers slow to start) still finishes one run."""
        return deadline if progressed else None

    for seed in seeds:
        for v in ordered:
            i += 1
            was_done = (run_dir(settings, v, seed) / DONE_FILE).is_file()
            if not was_done and not _past(limit()):
                _log(f"run {i}/{total}")
            try:
                info = train_run(v, seed, settings, limit())
            except Pending as exc:
                pending.append(str(exc))
                continue
            except RuntimeError as exc:  # e.g. CUDA out of memory: the other runs go on
                warnings.append(f"{v.key} seed {seed} failed: {type(exc).__name__}: {exc}")
                pending.append(f"{v.key} seed {seed} (failed)")
                continue
            trained_now += not was_done
            progressed = progressed or not was_done
            record = {
                "variant": v.to_dict(),
                "seed": seed,
                "train_seconds": info.get("train_seconds"),
                "epoch_seconds": info.get("epoch_seconds"),
                "train_steps": info.get("train_steps"),
                "epochs_run": info.get("epochs_run"),
                "stop": info.get("stop"),
                "diverged": info.get("diverged"),
                "evaluations": {},
            }
            if info.get("diverged"):
                warnings.append(
                    f"{v.key} seed {seed} diverged after {info.get('epochs_run')} epochs"
                    + ("; its best epoch is evaluated" if info.get("has_checkpoint") else "")
                )
            runs[f"{v.key}/seed{seed}"] = record
            if info.get("has_checkpoint") is False:
                continue
            for split, steps in evaluations[v]:
                cached = eval_path(settings, v, seed, split, steps).is_file()
                try:
                    res = evaluate_run(v, seed, split, steps, settings, limit())
                except Pending as exc:
                    pending.append(str(exc))
                    continue
                progressed = progressed or not cached
                if "missing" in res:
                    warnings.append(f"{v.key} seed {seed}: {res['missing']}")
                    continue
                evals[(v.key, seed, split, steps)] = res
                record["evaluations"][f"{split}@{steps}"] = res

    bench = None
    if (settings.out / BENCH_FILE).is_file() or (not pending and not _past(deadline)):
        try:  # timed once everything else is done, so a chunked plan times it last
            bench = run_bench(settings)
        except (subprocess.CalledProcessError, RuntimeError, OSError) as exc:
            warnings.append(f"the inference benchmark failed ({exc}); Table 6 has no numbers")
    elif settings.bench:
        pending.append("the inference benchmark (Table 6)")
    n_runs = total
    if pending:
        warnings.insert(
            0,
            f"incomplete: {n_runs - len(runs)} of {n_runs} runs and "
            f"{sum(1 for p in pending if 'evaluating' in p)} evaluations of finished runs are "
            "still to do (time budget); run the same command again to continue.",
        )

    report_tables = build_tables(tables, evals, seeds, runs)
    report_tables.insert(5, speed_table(bench))
    compute = sum(
        (r.get("train_seconds") or 0.0)
        + sum(e.get("eval_seconds", 0.0) for e in r["evaluations"].values())
        for r in runs.values()
    )
    wall = time.perf_counter() - tic
    epochs = sorted(
        {
            r["epochs_run"]
            for r in runs.values()
            if r["epochs_run"] is not None and r["variant"]["model"] != "last"
        }
    )
    meta = {
        "mode": settings.mode(),
        "protocol": settings.protocol,
        "seeds": len(seeds),
        "device": settings.device,
        "machine": _machine(),
        "data": str(settings.data)
        + (
            f" (generated now in {generation_seconds:.0f} s: {', '.join(generated)})"
            if generated
            else ""
        ),
        "datasets": dataset_sizes(settings.data),
        "test_sets": dict(P.SPLIT_DESCRIPTIONS),
        "training": training_summary(settings),
        "epochs": (
            "-"
            if not epochs
            else f"epochs run per learning model: {epochs[0]}"
            + (f" to {epochs[-1]} (early stopping)" if epochs[-1] != epochs[0] else "")
        ),
        "started": started.isoformat(timespec="seconds"),
        "wall_time": f"{wall:.1f} s for this invocation; {compute:.1f} s of training and "
        "evaluation over all runs (cached ones included)",
        "wall_seconds": wall,
        "generation_seconds": generation_seconds if generated else 0.0,
        "compute_seconds": compute,
        "n_runs": f"{len(runs)} of {n_runs} trained runs ({len(variants)} configurations x "
        f"{len(seeds)} seeds), {sum(len(e) for e in evaluations.values()) * len(seeds)} "
        "evaluations",
        "n_trained_now": trained_now,
        "complete": not pending,
        "pending": pending,
        "settings": {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in dataclasses.asdict(settings).items()
        },
    }
    results = {
        "meta": meta,
        "tables": report_tables,
        "curves": build_curves(tables, evals, seeds),
        "runs": runs,
        "bench": bench,
        "warnings": warnings,
    }
    _write_json(settings.out / RESULTS_FILE, results)
    report = write_report(results, settings.out)
    _log(
        f"wrote {report} and {settings.out / RESULTS_FILE} in {wall:.1f} s"
        + (f"; {len(pending)} items pending" if pending else "")
    )
    return results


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


def parser() -> argparse.ArgumentParser:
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
        sp.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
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


def settings_from_args(args: argparse.Namespace) -> ExperimentSettings:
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
    }
    for name in (
        "epochs",
        "max_train_batches",
        "hidden",
        "batch_size",
        "patience",
        "configs",
        "elasticities",
        "draws",
    ):
        kw[name] = getattr(args, name)
    if args.long_steps is not None:
        kw["long_steps"] = args.long_steps
    if args.prediction_steps is not None:
        kw["prediction_steps"] = args.prediction_steps
    return ExperimentSettings(**kw)


def print_plan(settings: ExperimentSettings) -> str:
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
    args = parser().parse_args(argv)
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


if __name__ == "__main__":
    raise SystemExit(main())
