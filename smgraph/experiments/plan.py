"""The plan: a typed description of every table of the report, and the runs it needs.

Each :class:`TableSpec` row holds :class:`CellSpec` cells, each naming the trained
configuration (:class:`Variant`: model, edges, edge types, prediction steps, ...),
the test split, the evaluation length and the metric. :func:`plan_variants` lists
the distinct configurations, :func:`plan_evaluations` the distinct (split, steps)
evaluations of each, so one trained model serves every table whose settings
coincide.

About 600 lines because :func:`paper_plan` spells out the ten tables one after the
other, each beside the paper's numbers it is read against; split, a table would
lose sight of the cells it shares with the others.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from smgraph import paper_numbers as P
from smgraph.config import (
    EDGE_MODES,
    MODEL_NAMES,
    NRI_MODELS,
    PROTOCOLS,
    SMG_BURN_IN_MODELS,
)

__all__ = [
    "BASELINES",
    "METRICS",
    "PAPER_NODE_SLOTS",
    "RUN_METRICS",
    "SPLITS",
    "TEST_SPLITS",
    "CellSpec",
    "ColumnSpec",
    "RowSpec",
    "TableSpec",
    "Variant",
    "paper_plan",
    "plan_evaluations",
    "plan_variants",
]

#: Models without an edge encoder: ours and the authors' baselines.
BASELINES = tuple(m for m in MODEL_NAMES if m not in NRI_MODELS)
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


@dataclass(frozen=True)
class Variant:
    """One trained configuration (everything but the seed).

    model: one of :data:`smgraph.config.MODEL_NAMES`. edges: ``"supervised"`` or
    ``"unsupervised"`` for the NRI models, ``None`` for the baselines. edge_types: 2
    or 3. prediction_steps: predicted frames per training window (the paper protocol
    trains on ``prediction_steps - 1``, SMG's slice). skip_first: the decoder skips
    edge type 0. prior: KL prior over edge types (unsupervised NRI only), ``None`` =
    uniform. protocol: ``"paper"`` or ``"dense"`` (:mod:`smgraph.config`).
    normalisation: ``"minmax"`` (ours) or ``"scalar"`` (SMG's). smg_burn_in: SMG's
    burn-in off-by-one (``nri-rnn``, ``lstm-paper``). match: a dense run given the
    budget its paper-protocol twin (:attr:`source`) used: ``"steps"`` (as many
    gradient steps) or ``"seconds"`` (as much training time).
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
        if self.model not in MODEL_NAMES:
            raise ValueError(f"Variant.model must be one of {MODEL_NAMES}, got {self.model!r}")
        if self.model in NRI_MODELS:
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
