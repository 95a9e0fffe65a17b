"""smgraph.plan_cost: timing one run per family and pricing the plan from it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import write_tiny_stores

from smgraph import experiments as E
from smgraph import plan_cost as C

pytestmark = pytest.mark.usefixtures("one_thread")


def _families(s_per_batch: float = 1.0) -> dict:
    return {
        name: {
            "train_s_per_batch": s_per_batch,
            "valid_s": 2.0,
            "batches_per_epoch": 34,
            "epoch_s": 36.0,
            "eval_s": 1.0,
        }
        for name, _ in C.FAMILIES
    }


def test_estimate_prices_every_run_of_the_plan_by_its_budget():
    est = C.estimate(_families(), seeds=3, typical_epochs={"nri-rnn": 10})
    runs = {r["variant"]: r for r in est["runs"]}
    assert len(runs) == len(E.plan_variants(E.paper_plan()))
    sup = runs["nri-rnn_sup_d2_ps10"]
    # 34 batches of 1 s (a 14-frame window) + 2 s of validation; 6 evaluations of 1 s
    assert sup["epoch_s"] == pytest.approx(36.0)
    assert sup["min"] == pytest.approx(3 * 36 + 6) and sup["max"] == pytest.approx(220 * 36 + 6)
    assert sup["typical"] == pytest.approx(10 * 36 + 6)
    ps25 = runs["nri-rnn_sup_d2_ps25"]  # a 29-frame window costs 29/14 of a 14-frame one
    assert ps25["epoch_s"] == pytest.approx(34 * 29 / 14 + 2)
    assert runs["lstm-paper_ps10"]["min"] == pytest.approx(20 * 36 + 6)  # patience 40 / 2
    lin = runs["linear-paper_ps10"]  # no early stopping: every budget spends its 200 epochs
    assert lin["min"] == lin["typical"] == lin["max"]
    assert runs["nri-rnn_sup_d2_ps10_dense_steps-of-paper"]["typical"] == pytest.approx(
        10 * 36 + 1
    )  # priced as its source, one evaluation
    assert runs["last_ps10"]["max"] == pytest.approx(36 + 1)
    total = sum(r["typical"] for r in est["runs"]) * 3
    assert est["total_s"]["typical"] == pytest.approx(total)


def test_measure_times_each_family_on_tiny_stores(tmp_path: Path):
    data = write_tiny_stores(tmp_path, {**dict.fromkeys(E.TEST_SPLITS, 4), "train": 8, "valid": 4})
    fams = C.measure(data, batches=1, hidden=8, families=("last", "nri-rnn"))
    assert set(fams) == {"last", "nri-rnn"}
    nri = fams["nri-rnn"]
    assert nri["timed_batches"] == 1 and nri["batches_per_epoch"] == 1  # 8 hands, batch 32
    assert nri["train_s_per_batch"] > 0 and nri["valid_s"] > 0 and nri["eval_s"] > 0
    assert fams["last"]["train_s_per_batch"] == 0.0


def test_cli_writes_json(tmp_path: Path):
    data = write_tiny_stores(tmp_path, {**dict.fromkeys(E.TEST_SPLITS, 4), "train": 8, "valid": 4})
    out = tmp_path / "cost.json"
    argv = ["--data", str(data), "--json", str(out), "--batches", "1", "--hidden", "8"]
    assert C.main([*argv, "--families", "linear", "--epochs-typical", '{"linear": 4}']) == 0
    report = json.loads(out.read_text())
    assert set(report["families"]) == {"linear"}
    assert report["machine"]["cpu_threads"] >= 1
    runs = {r["variant"]: r for r in report["estimate"]["runs"]}
    assert set(runs) == {"linear_ps10"}
    assert runs["linear_ps10"]["typical"] == pytest.approx(
        4 * runs["linear_ps10"]["epoch_s"] + report["families"]["linear"]["eval_s"]
    )
