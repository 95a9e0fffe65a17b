"""A results directory in the layout the runner has always written is reused as it is.

``tests/data/experiments_results_v1.json.gz`` holds, from ``smgraph`` at commit
92ca911 (the experiments runner as one module): every ``done.json`` and
``eval_<split>_<steps>.json`` of the quick plan (the arguments of :data:`TINY`, on
``write_split_stores`` toy stores), the ``tables`` of the ``results.json`` it wrote,
and the :class:`~smgraph.config.TrainConfig` dict of every run of the full plan as a
GPU chunk asks for it (``--device cuda --tf32 --cpu-models last,linear,mlp``, seed 0).
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from helpers import write_split_stores

from smgraph import experiments as E
from smgraph.config import differing_fields

FIXTURE = Path(__file__).parent / "data" / "experiments_results_v1.json.gz"
TINY = ["--quick", "--seeds", "1", "--epochs", "1", "--max-train-batches", "2"]
TINY += ["--hidden", "8", "--batch-size", "8", "--no-bench"]


@pytest.fixture(scope="module")
def recorded() -> dict:
    return json.loads(gzip.decompress(FIXTURE.read_bytes()))


def test_a_recorded_results_directory_trains_and_evaluates_nothing(
    tmp_path: Path, monkeypatch, recorded
):
    import smgraph.evaluate as V
    import smgraph.train as T

    data, out = tmp_path / "data", tmp_path / "results"
    write_split_stores(data)
    for rel, content in recorded["files"].items():
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(content, indent=2) + "\n")
    assert len(list(out.glob("runs/*/seed0/done.json"))) == 24
    monkeypatch.setattr(T, "train", lambda *a, **k: pytest.fail("trained a recorded run"))
    monkeypatch.setattr(V, "evaluate", lambda *a, **k: pytest.fail("evaluated a recorded run"))
    assert E.main(["paper", "--data", str(data), "--out", str(out), *TINY]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["meta"]["n_trained_now"] == 0 and results["meta"]["complete"]
    assert results["tables"] == recorded["tables"]


def test_the_full_plan_asks_for_the_configs_recorded_runs_hold(recorded):
    settings = E.ExperimentConfig(
        device="cuda", jobs=12, tf32=True, cpu_models=("last", "linear", "mlp"), time_budget=420
    )
    expected = recorded["paper_configs"]
    got = {
        f"{v.key}/seed0": E.train_config(v, 0, settings, E.run_dir(settings, v, 0)).to_dict()
        for v in E.plan_variants(E.settings_plan(settings))
    }
    assert sorted(got) == sorted(expected)
    for key, cfg in got.items():
        assert differing_fields(expected[key], cfg, E.FREE_FIELDS) == [], key
