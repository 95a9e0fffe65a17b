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

The modules, in the order a call goes through them: :mod:`~.plan` (the tables and
the runs they need), :mod:`~.settings` (how to run them), :mod:`~.datasets` (the
stores, generated when missing), :mod:`~.cache` (one run or evaluation, cached),
:mod:`~.runner` (the whole plan, in one process or several), :mod:`~.tables` and
:mod:`~.speed` (the numbers into tables), :mod:`~.cli` (the command line);
:mod:`~.journal` logs and writes JSON.
"""

from smgraph.experiments.cache import (
    DONE_FILE,
    FREE_FIELDS,
    Pending,
    eval_path,
    evaluate_run,
    run_dir,
    train_config,
    train_run,
)
from smgraph.experiments.cli import build_parser, main, print_plan, settings_from_args
from smgraph.experiments.datasets import (
    dataset_sizes,
    ensure_datasets,
    generate_command,
    store_identity,
)
from smgraph.experiments.plan import (
    BASELINES,
    METRICS,
    PAPER_NODE_SLOTS,
    RUN_METRICS,
    SPLITS,
    TEST_SPLITS,
    CellSpec,
    ColumnSpec,
    RowSpec,
    TableSpec,
    Variant,
    paper_plan,
    plan_evaluations,
    plan_variants,
)
from smgraph.experiments.runner import RESULTS_FILE, run_paper, run_parallel, training_summary
from smgraph.experiments.settings import QUICK, QUICK_DATA, ExperimentConfig, settings_plan
from smgraph.experiments.speed import (
    BENCH_FILE,
    SPEED_MODELS,
    bench_command,
    run_bench,
    speed_table,
)
from smgraph.experiments.tables import EvalKey, build_curves, build_tables

__all__ = [
    "BASELINES",
    "BENCH_FILE",
    "DONE_FILE",
    "FREE_FIELDS",
    "METRICS",
    "PAPER_NODE_SLOTS",
    "QUICK",
    "QUICK_DATA",
    "RESULTS_FILE",
    "RUN_METRICS",
    "SPEED_MODELS",
    "SPLITS",
    "TEST_SPLITS",
    "CellSpec",
    "ColumnSpec",
    "EvalKey",
    "ExperimentConfig",
    "Pending",
    "RowSpec",
    "TableSpec",
    "Variant",
    "bench_command",
    "build_curves",
    "build_parser",
    "build_tables",
    "dataset_sizes",
    "ensure_datasets",
    "eval_path",
    "evaluate_run",
    "generate_command",
    "main",
    "paper_plan",
    "plan_evaluations",
    "plan_variants",
    "print_plan",
    "run_bench",
    "run_dir",
    "run_paper",
    "run_parallel",
    "settings_from_args",
    "settings_plan",
    "speed_table",
    "store_identity",
    "train_config",
    "train_run",
    "training_summary",
]
