"""The experiment plan, aggregation, report generation and the quick pipeline."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import write_split_stores

from smgraph import experiments as E
from smgraph import paper_numbers as P
from smgraph import report as R

# ----------------------------------------------------------------------- paper numbers


def test_paper_numbers_keep_the_papers_bold_winners():
    # Table II: sup. NRI-rnn is best on every column, uns. NRI-rnn second.
    for col in ("mse_5", "mse_10", "msen_10"):
        order = sorted(P.MODEL_COMPARISON, key=lambda k: P.MODEL_COMPARISON[k][col])
        assert order[:2] == ["nri-rnn-supervised", "nri-rnn-unsupervised"], col
    # Table III: MLP best on base and motion, the NRI on the other three.
    expected = {
        "test_base": "mlp",
        "test_motion": "mlp",
        "test_config": "nri-rnn-supervised",
        "test_fingers": "nri-rnn-supervised",
        "test_shuffle": "nri-rnn-supervised",
    }
    for split, winner in expected.items():
        vals = {m: P.ABLATION[m][split] for m in P.ABLATION if P.ABLATION[m][split] is not None}
        assert min(vals, key=vals.get) == winner, split
    assert P.ABLATION["mlp"]["test_fingers"] is None
    # Table VI: longer training rollouts lower every MSE_k at 25 steps.
    for k in (5, 10, 15, 20, 25):
        col = [P.PREDICTION_STEPS[ps][k] for ps in (5, 10, 15, 20, 25)]
        assert col == sorted(col, reverse=True), k
    assert P.CONNECTIVITY["unsupervised"]["edge_f1"] == pytest.approx(0.176)
    assert set(P.ROW_LABELS) == set(P.MODEL_COMPARISON)


def test_paper_numbers_are_read_only():
    with pytest.raises(TypeError):
        P.MODEL_COMPARISON["mlp"]["mse_5"] = 0.0  # type: ignore[index]


# ----------------------------------------------------------------------------- the plan


def test_plan_trains_each_configuration_once_and_reuses_it_across_tables():
    tables = E.paper_plan()
    variants = E.plan_variants(tables)
    assert len(variants) == len(set(variants)) == 24
    sup = E.Variant("nri-rnn", "supervised")
    users = {t.key for t in tables for r in t.rows for c in r.cells if c and c.variant == sup}
    assert {"model_comparison", "ablation", "connectivity", "edge_types", "prediction_steps"} <= (
        users
    )
    evals = E.plan_evaluations(tables)
    assert evals[sup] == [("test_base", 10)] + [(s, 25) for s in E.TEST_SPLITS]
    # the baselines carry no edge settings, so Table 1's and Table 2's MLP are one run
    assert E.Variant("mlp") in variants and evals[E.Variant("mlp")][0] == ("test_base", 10)
    keys = [v.key for v in variants]
    assert len(set(keys)) == len(keys)
    assert "nri-rnn_uns_d2_ps10_skip_prior0.9-0.1" in keys
    assert {"linear-paper_ps10", "mlp-paper_ps10", "lstm-paper_ps10"} <= set(keys)
    assert "nri-rnn_sup_d2_ps10_dense_steps-of-paper" in keys
    assert "nri-rnn_sup_d2_ps10_scalar_smgburnin" in keys
    # every run of the paper's tables is trained under the paper protocol by default
    assert all(v.protocol == "paper" for v in variants if v.match is None)
    matched = [v for v in variants if v.match]
    assert {v.source for v in matched} == {sup} and not evals[matched[0]] == []
    dense = E.paper_plan(protocol="dense")
    assert E.plan_variants(dense)[0].protocol == "dense"


def test_plan_follows_the_prediction_steps_asked_for():
    tables = E.paper_plan(prediction_steps=(5, 10), long_steps=12)
    ps = next(t for t in tables if t.key == "prediction_steps")
    assert [c.key for c in ps.columns] == ["5", "10"]
    assert [r.key for r in ps.rows] == ["mse_5", "mse_10"]
    with pytest.raises(ValueError, match="long_steps"):
        E.paper_plan(prediction_steps=(5, 30), long_steps=25)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"model": "gru"}, "Variant.model"),
        ({"model": "nri-rnn"}, "Variant.edges"),
        ({"model": "mlp", "edges": "supervised"}, "NRI models only"),
        ({"model": "nri-rnn", "edges": "supervised", "edge_types": 4}, "edge_types"),
        ({"model": "mlp", "prediction_steps": 0}, "prediction_steps"),
        ({"model": "nri-rnn", "edges": "supervised", "prior": (0.5, 0.5)}, "prior"),
        ({"model": "nri-rnn", "edges": "unsupervised", "prior": (1.0,)}, "prior"),
    ],
)
def test_variant_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        E.Variant(**kwargs)


def test_cell_spec_rejects_bad_metric_and_k():
    v = E.Variant("mlp")
    with pytest.raises(ValueError, match="split"):
        E.CellSpec(v, "train", 10, "mse", 5)
    with pytest.raises(ValueError, match="metric"):
        E.CellSpec(v, "test_base", 10, "mae", 5)
    with pytest.raises(ValueError, match="k must be"):
        E.CellSpec(v, "test_base", 10, "mse", 11)


def test_cpu_models_train_on_the_cpu_beside_a_gpu():
    settings = E.ExperimentConfig(device="cuda", cpu_models=("linear-paper", "mlp"))
    assert E.train_config(E.Variant("mlp"), 0, settings, Path("x")).device == "cpu"
    assert E.train_config(E.Variant("lstm"), 0, settings, Path("x")).device == "cuda"
    with pytest.raises(ValueError, match="cpu_models"):
        E.ExperimentConfig(cpu_models=("gnn",))


def test_settings_validate_and_choose_seeds_by_mode():
    assert E.ExperimentConfig().seeds == 3
    assert E.ExperimentConfig(quick=True).seeds == 1
    with pytest.raises(ValueError, match="seeds"):
        E.ExperimentConfig(seeds=0)
    with pytest.raises(ValueError, match="device"):
        E.ExperimentConfig(device="tpu")
    with pytest.raises(ValueError, match="epochs"):
        E.ExperimentConfig(epochs=-1)


# ------------------------------------------------------------------------ aggregation


def test_aggregate_mean_sample_std_and_missing_values():
    s = R.aggregate([1.0, 2.0, 3.0, None, float("nan")])
    assert s is not None
    assert s.mean == pytest.approx(2.0) and s.std == pytest.approx(1.0) and s.n == 3
    one = R.aggregate([4.0])
    assert one is not None and one.std is None and one.n == 1
    assert R.aggregate([None]) is None
    assert R.format_stat(s, 1e-1) == "20.000 ± 10.000"
    assert R.format_stat(one) == "4.000"
    assert R.format_stat(None) == "-"


def test_spearman():
    assert R.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert R.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="equal length"):
        R.spearman([1, 2], [1, 2, 3])


# A synthetic world: per-model error levels per split (MSE_k = level * k / 10), with a small
# seed-to-seed spread; the NRI-rnn is best everywhere except test_base and test_motion,
# where the MLP wins (the paper's pattern), and it cannot read test_fingers' 9 nodes for MLP.
LEVELS = {
    "last": 3.0,
    "linear": 2.5,
    "mlp": 2.0,
    "lstm": 2.2,
    "nri-mlp": 1.8,
    "nri-rnn": 1.0,
}


def _fake_result(v: E.Variant, seed: int, split: str, steps: int) -> dict:
    level = LEVELS[v.model.removesuffix("-paper")] * 1e-3
    if v.model.endswith("-paper"):
        level *= 1.2
    if v.model == "nri-rnn" and split in ("test_base", "test_motion") and steps == 25:
        level = 3.0e-3  # loses to the MLP at 25 steps
    if v.edges == "unsupervised":
        level *= 1.1
    if v.edge_types == 3:
        level *= 0.95
    level *= 1.0 - 0.02 * (v.prediction_steps - 10) / 5 if v.model == "nri-rnn" else 1.0
    level *= 1.0 + 0.01 * seed
    mse = [level * k / 10 for k in range(1, steps + 1)]
    f1 = None
    if v.edges is not None:
        f1 = 0.99 if v.edges == "supervised" else (0.95 if v.prior else 0.3)
    return {
        "mse": mse,
        "msen": [m * 10 for m in mse],
        "edge_accuracy": None if f1 is None else (f1 + 1) / 2,
        "edge_f1": f1,
        "steps": steps,
        "split": split,
        "paper": {
            "mse": [m / 4 for m in mse],
            "msen": [m / 4 * (k + 1) / 0.7185 for k, m in enumerate(mse)],
            "edge_accuracy": None if f1 is None else f1 / 2,
            "edge_f1": None if f1 is None else f1 / 3,
        },
    }


def _fake_evals(tables, seeds):
    return {
        (v.key, s, split, steps): _fake_result(v, s, split, steps)
        for v, evs in E.plan_evaluations(tables).items()
        for split, steps in evs
        for s in seeds
    }


def _table(tables, key):
    return next(t for t in tables if t["key"] == key)


def _cell(table, row, col):
    j = [c["key"] for c in table["columns"]].index(col)
    return next(r for r in table["rows"] if r["key"] == row)["cells"][j]


def test_build_tables_aggregates_over_seeds():
    plan = E.paper_plan()
    seeds = [0, 1, 2]
    tables = E.build_tables(plan, _fake_evals(plan, seeds), seeds)
    mc = _table(tables, "model_comparison")
    cell = _cell(mc, "mlp", "mse_10")
    values = [2.0e-3 * (1 + 0.01 * s) for s in seeds]
    assert cell["ours"]["mean"] == pytest.approx(np.mean(values))
    assert cell["ours"]["std"] == pytest.approx(np.std(values, ddof=1))
    assert cell["ours"]["n"] == 3
    assert cell["paper"] == P.MODEL_COMPARISON["mlp"]["mse_10"]
    assert _cell(mc, "mlp", "mse_5")["ours"]["mean"] == pytest.approx(np.mean(values) / 2)
    assert cell["paper_scored"]["mean"] == pytest.approx(np.mean(values) / 4)
    ab = _table(tables, "ablation")
    fingers = _cell(ab, "mlp", "test_fingers")  # padded to 12 slots: no empty cell
    assert fingers["ours"]["n"] == 3 and fingers["paper"] is None
    assert _cell(ab, "lstm-paper", "test_fingers")["paper"] == P.ABLATION["lstm"]["test_fingers"]
    assert _cell(ab, "nri-rnn-supervised", "test_fingers")["ours"]["n"] == 3
    # a split a model still cannot take is a footnote, not a number
    evals = _fake_evals(plan, seeds)
    for s in seeds:
        evals[("mlp_ps10", s, "test_fingers", 25)] = {"unsupported": "9 nodes; n_nodes=12"}
    fingers = _cell(_table(E.build_tables(plan, evals, seeds), "ablation"), "mlp", "test_fingers")
    assert fingers["ours"] is None and "not applicable: 9 nodes" in fingers["note"]
    conn = _table(tables, "connectivity")
    assert _cell(conn, "unsupervised", "edge_f1")["ours"]["mean"] == pytest.approx(0.3)
    assert _cell(conn, "unsupervised", "edge_f1")["paper_scored"]["mean"] == pytest.approx(0.1)
    # run metrics come from the runs' records
    runs = {f"{v.key}/seed{s}": {"train_steps": 100 + s, "epoch_seconds": 2.0} for v in
            E.plan_variants(plan) for s in seeds}  # fmt: skip
    prot = _table(E.build_tables(plan, _fake_evals(plan, seeds), seeds, runs), "protocols")
    assert _cell(prot, "paper", "train_steps")["ours"]["mean"] == pytest.approx(101)


def test_reading_picks_the_winners_from_the_numbers():
    plan = E.paper_plan()
    seeds = [0, 1, 2]
    tables = E.build_tables(plan, _fake_evals(plan, seeds), seeds)
    ab = R.read_table(_table(tables, "ablation"))
    config = next(line for line in ab if line.startswith("test_config"))
    assert "NRI-rnn (sup.) is best" in config and "as in the paper" in config
    base = next(line for line in ab if line.startswith("test_base"))
    assert base.startswith("test_base: MLP is best") and "as in the paper" in base
    mc = R.read_table(_table(tables, "model_comparison"))
    assert "sup. NRI-rnn" in mc[0] and "as in the paper" in mc[0]
    assert any("Spearman" in line for line in mc)
    er = R.read_table(_table(tables, "edge_recovery"))
    assert any("is reached" in line for line in er)
    lh = R.read_table(_table(tables, "long_horizon"))
    assert any("still loses to MLP, trained 10 steps" in line for line in lh)
    et = R.read_table(_table(tables, "edge_types"))
    assert all("3 edge types beats 2 edge types" in line for line in et) and len(et) == 2


def test_reading_says_where_we_disagree_with_the_paper():
    plan = E.paper_plan()
    seeds = [0, 1, 2]
    evals = _fake_evals(plan, seeds)
    for (key, _s, split, _k), res in evals.items():  # the MLP now wins on test_config
        if key == "mlp_ps10" and split == "test_config":
            res["mse"] = [m * 0.1 for m in res["mse"]]
    tables = E.build_tables(plan, evals, seeds)
    config = next(
        line for line in R.read_table(_table(tables, "ablation")) if line.startswith("test_config")
    )
    assert config.startswith("test_config: MLP is best")
    assert "in the paper NRI-rnn (sup.) is best" in config


def test_reading_flags_differences_inside_the_seed_spread():
    a = R.Stat(1.0, 0.5, 3, (0.5, 1.0, 1.5))
    b = R.Stat(1.2, 0.5, 3, (0.7, 1.2, 1.7))
    assert R.compare(a, b) == (True, False)
    assert R.compare(a, R.Stat(3.0, 0.1, 3, ())) == (True, True)
    f = R._versus("A", a, "B", b, None, True)
    assert "within the spread" in f.text and "as in the paper" in f.text and f.agrees
    g = R._versus("A", a, "B", b, None, False)
    assert "in the paper it does not beat it" in g.text and g.agrees is False


def test_write_report_from_synthetic_results(tmp_path: Path):
    plan = E.paper_plan()
    seeds = [0, 1]
    evals = _fake_evals(plan, seeds)
    tables = E.build_tables(plan, evals, seeds)
    bench = {
        "machine": {"processor": "test CPU", "torch": "2.x"},
        "settings": {"threads": 1, "batch": 1},
        "results": [
            {"model": "last", "median_ms": 0.001},
            {"model": "mlp", "median_ms": 0.011},
            {"model": "nri-rnn", "median_ms": 2.0},
            {"model": "nri-rnn decoder-only", "median_ms": 1.0},
        ],
    }
    tables.insert(5, E.speed_table(bench))
    results = {
        "meta": {"mode": "quick", "seeds": 2, "wall_time": "1.0 s"},
        "tables": tables,
        "curves": E.build_curves(plan, evals, seeds),
    }
    report = R.write_report(results, tmp_path)
    text = report.read_text()
    for t in tables:
        assert t["title"] in text
    assert (tmp_path / "cumulative_mse.png").stat().st_size > 1000
    assert "![" in text and "cumulative_mse.png" in text
    assert "643" in text and "faster than the paper" in text
    assert "322x faster than the paper's 643 ms" in text and "test CPU" in text
    speed = _table(tables, "inference_speed")
    assert [r["key"] for r in speed["rows"]] == [*E.SPEED_MODELS, "nri-rnn decoder-only"]
    assert "## Summary" in text and "comparisons the paper makes" in text
    assert "**wall_time**: 1.0 s" in text
    curves = results["curves"]["cumulative_mse"]["lines"]
    assert len(curves) == 11 and len(curves["mlp"]["mean"]) == 10
    assert "## Summary, paper-scored" in text and "Reading (paper-scored):" in text
    assert "| paper-scored | paper |" in text
    assert curves["mlp"]["std"] is not None
    # the numbers in the markdown are the aggregated ones (x1e-3 for MSE_10)
    mc = _table(tables, "model_comparison")
    mean = _cell(mc, "mlp", "mse_10")["ours"]["mean"]
    assert f"{mean / 1e-3:.3f}" in text


def test_speed_table_without_bench_has_paper_numbers_only():
    t = E.speed_table(None)
    assert [r["cells"][0]["ours"] for r in t["rows"]] == [None] * 4
    assert t["rows"][2]["cells"][0]["paper"] == 643.0
    assert "not measured" in t["caption"]


# --------------------------------------------------------------------------- datasets


def test_ensure_datasets_generates_only_when_missing(tmp_path: Path):
    data = tmp_path / "data"
    calls = []

    def fake_generate(cmd):
        calls.append(cmd)
        for split in E.SPLITS:
            (data / f"{split}.zarr").mkdir(parents=True, exist_ok=True)

    settings = E.ExperimentConfig(data=data, out=tmp_path / "out", quick=True)
    missing = E.ensure_datasets(settings, runner=fake_generate)
    assert missing == list(E.SPLITS)
    assert len(calls) == 1 and calls[0][1:3] == ["-m", "softsim.generate"]
    assert E.ensure_datasets(settings, runner=fake_generate) == []
    assert len(calls) == 1
    no_gen = E.ExperimentConfig(data=tmp_path / "empty", generate=False)
    with pytest.raises(FileNotFoundError, match=r"train\.zarr"):
        E.ensure_datasets(no_gen)


def test_ensure_datasets_fails_when_the_generator_writes_nothing(tmp_path: Path):
    import subprocess

    settings = E.ExperimentConfig(data=tmp_path / "data", out=tmp_path / "out")
    with pytest.raises(RuntimeError, match="did not write"):
        E.ensure_datasets(settings, runner=lambda cmd: None)

    def fail(cmd):
        raise subprocess.CalledProcessError(1, cmd)

    with pytest.raises(RuntimeError, match=r"softsim\.generate failed with exit status 1"):
        E.ensure_datasets(settings, runner=fail)


def test_train_config_of_quick_mode_is_tiny():
    settings = E.ExperimentConfig(quick=True, epochs=2)
    cfg = E.train_config(
        E.Variant("nri-rnn", "unsupervised", prior=(0.9, 0.1), skip_first=True),
        1,
        settings,
        Path("runs/x"),
    )
    assert cfg.epochs == 2 and cfg.encoder_hidden == E.QUICK["hidden"]
    assert cfg.prior == [0.9, 0.1] and cfg.skip_first and cfg.seed == 1
    assert cfg.edges == "unsupervised"
    base = E.train_config(E.Variant("lstm"), 0, E.ExperimentConfig(), Path("runs/y"))
    assert base.model == "lstm" and base.encoder_hidden == 256 and base.extra == {}


def test_json_results_are_finite_numbers():
    plan = E.paper_plan()
    tables = E.build_tables(plan, _fake_evals(plan, [0]), [0])
    text = json.dumps(tables)
    back = json.loads(text)
    for t in back:
        for r in t["rows"]:
            for c in r["cells"]:
                if c["ours"] is not None:
                    assert math.isfinite(c["ours"]["mean"]) and c["ours"]["std"] is None


# ------------------------------------------------------------------ the quick pipeline


TINY = [
    "--quick",
    "--seeds",
    "1",
    "--epochs",
    "1",
    "--max-train-batches",
    "2",
    "--hidden",
    "8",
    "--batch-size",
    "8",
    "--no-bench",
]


def test_quick_pipeline_end_to_end_and_resumes(tmp_path: Path, one_thread):
    data, out = tmp_path / "data", tmp_path / "results"
    write_split_stores(data)
    argv = ["paper", "--data", str(data), "--out", str(out), *TINY]
    assert E.main(argv) == 0
    text = (out / "REPORT.md").read_text()
    results = json.loads((out / "results.json").read_text())
    keys = [t["key"] for t in results["tables"]]
    assert keys == [
        "model_comparison",
        "ablation",
        "connectivity",
        "edge_types",
        "prediction_steps",
        "inference_speed",
        "edge_recovery",
        "long_horizon",
        "protocols",
        "smg_fidelity",
    ]
    for t in results["tables"]:
        assert t["title"] in text
    assert (out / "cumulative_mse.png").is_file()
    assert results["meta"]["n_trained_now"] == 24 and len(results["runs"]) == 24
    assert results["meta"]["complete"] and results["meta"]["protocol"] == "paper"
    mc = _table(results["tables"], "model_comparison")
    for row in mc["rows"]:
        for cell in row["cells"]:
            assert cell["ours"] is not None and math.isfinite(cell["ours"]["mean"])
    ab = _table(results["tables"], "ablation")
    for row in ab["rows"]:  # no empty cell: test_fingers padded to 12 slots
        for cell in row["cells"]:
            assert cell["ours"] is not None and cell["paper_scored"] is not None, row["key"]
    conn = _table(results["tables"], "connectivity")
    assert 0.0 <= _cell(conn, "supervised", "edge_f1")["ours"]["mean"] <= 1.0
    assert "wall_time" in text
    assert "| test_config | 6 | unseen configurations" in text  # paper Table I, with sizes
    # a rerun trains nothing and reproduces the same numbers
    assert E.main(argv) == 0
    again = json.loads((out / "results.json").read_text())
    assert again["meta"]["n_trained_now"] == 0
    assert again["tables"] == results["tables"]
    text = (out / "REPORT.md").read_text()
    # other settings on the same results directory are refused, not silently mixed
    other = ["paper", "--data", str(data), "--out", str(out), *TINY[:-1], "--epochs", "2"]
    assert E.main([*other, "--no-bench"]) == 2
    # the report is rebuilt from results.json alone
    (out / "REPORT.md").unlink()
    assert E.main(["report", "--out", str(out)]) == 0
    assert (out / "REPORT.md").read_text() == text


def _diverge(cfg, resume=False, progress=True, deadline=None):
    """A stand-in for :func:`smgraph.train.train` whose loss is NaN at once."""
    import smgraph.train as T

    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    raise T.TrainingDiverged("non-finite training loss nan at epoch 0 batch 0")


def test_a_diverged_run_is_recorded_not_fatal(tmp_path: Path, monkeypatch):
    import smgraph.train as T

    monkeypatch.setattr(T, "train", _diverge)
    settings = E.ExperimentConfig(data=tmp_path / "data", out=tmp_path / "out", quick=True)
    info = E.train_run(E.Variant("linear"), 0, settings)
    assert "non-finite" in info["diverged"] and info["has_checkpoint"] is False
    done = json.loads((E.run_dir(settings, E.Variant("linear"), 0) / E.DONE_FILE).read_text())
    assert done["diverged"] == info["diverged"]
    # cached: a second call does not train again
    monkeypatch.setattr(T, "train", lambda *a, **k: pytest.fail("trained twice"))
    assert E.train_run(E.Variant("linear"), 0, settings)["diverged"] == info["diverged"]


def test_a_cached_run_ignores_only_where_and_how_fast_it_ran(tmp_path: Path, monkeypatch):
    import smgraph.train as T

    monkeypatch.setattr(T, "train", _diverge)
    settings = E.ExperimentConfig(data=tmp_path / "data", out=tmp_path / "out", quick=True)
    E.train_run(E.Variant("linear"), 0, settings)
    done_path = E.run_dir(settings, E.Variant("linear"), 0) / E.DONE_FILE
    monkeypatch.setattr(T, "train", lambda *a, **k: pytest.fail("trained twice"))
    done = json.loads(done_path.read_text())
    done["config"]["threads"] = 2
    done["config"]["device"] = "cpu"
    done_path.write_text(json.dumps(done))
    assert E.train_run(E.Variant("linear"), 0, settings)["config"]["threads"] == 2
    done["config"]["epochs"] = done["config"]["epochs"] + 1
    done_path.write_text(json.dumps(done))
    with pytest.raises(ValueError, match="epochs"):
        E.train_run(E.Variant("linear"), 0, settings)


def _fake_store(path: Path, samples: int, seed: int) -> None:
    from softsim.store import write_store

    arrays = {
        "positions": np.zeros((samples, 2, 3, 3), np.float32),
        "actions": np.zeros((samples, 2, 1), np.float32),
        "edges": np.zeros((samples, 3, 3), np.uint8),
    }
    attrs = {"split": path.stem, "fps": 8.0, "seed": seed, "protocol": {"n_configs": 2}}
    write_store(path, arrays, attrs, overwrite=True)


def test_a_cached_run_or_evaluation_is_not_reused_for_other_data(tmp_path: Path, monkeypatch):
    import smgraph.evaluate as V
    import smgraph.train as T

    data = tmp_path / "data"
    for split in ("train", "valid", "test_base"):
        _fake_store(data / f"{split}.zarr", 4, seed=0)

    def fake_train(cfg, **k):
        Path(cfg.out).mkdir(parents=True)
        (Path(cfg.out) / T.BEST_FILE).touch()

    monkeypatch.setattr(T, "train", fake_train)
    monkeypatch.setattr(V, "evaluate", lambda *a, **k: {"mse": [1.0]})
    settings = E.ExperimentConfig(data=data, out=tmp_path / "out", quick=True)
    v = E.Variant("linear")
    assert E.train_run(v, 0, settings)["data"]["train"]["samples"] == 4
    assert E.evaluate_run(v, 0, "test_base", 2, settings)["mse"] == [1.0]
    # same stores moved elsewhere: both caches are reused
    moved = tmp_path / "moved"
    data.rename(moved)
    settings = E.ExperimentConfig(data=moved, out=tmp_path / "out", quick=True)
    monkeypatch.setattr(T, "train", lambda *a, **k: pytest.fail("trained twice"))
    monkeypatch.setattr(V, "evaluate", lambda *a, **k: pytest.fail("evaluated twice"))
    E.train_run(v, 0, settings)
    E.evaluate_run(v, 0, "test_base", 2, settings)
    # regenerated with another seed: refused, naming the store
    _fake_store(moved / "train.zarr", 4, seed=1)
    with pytest.raises(ValueError, match="other train data"):
        E.train_run(v, 0, settings)
    _fake_store(moved / "test_base.zarr", 5, seed=0)
    with pytest.raises(ValueError, match="other test_base data"):
        E.evaluate_run(v, 0, "test_base", 2, settings)


def test_run_bench_is_cached_and_feeds_table_6(tmp_path: Path):
    settings = E.ExperimentConfig(out=tmp_path, bench_repeats=3)
    calls = []

    def fake_bench(cmd):
        calls.append(cmd)
        path = Path(cmd[cmd.index("--json") + 1])
        entry = {"model": "nri-rnn", "median_ms": 4.0}
        path.write_text(json.dumps({"results": [entry], "machine": {"processor": "cpu X"}}))

    bench = E.run_bench(settings, runner=fake_bench)
    assert calls[0][1:3] == ["-m", "smgraph.bench"]
    assert calls[0][calls[0].index("--repeats") + 1] == "3"
    assert E.run_bench(settings, runner=fake_bench) == bench and len(calls) == 1
    table = E.speed_table(bench)
    nri = next(r for r in table["rows"] if r["key"] == "nri-rnn")
    assert nri["cells"][0]["ours"]["mean"] == 4.0 and "cpu X" in table["caption"]
    assert E.run_bench(E.ExperimentConfig(out=tmp_path / "new", bench=False)) is None


def test_table_6_from_the_real_benchmark(tmp_path: Path):
    settings = E.ExperimentConfig(out=tmp_path, bench_repeats=1)
    bench = E.run_bench(settings)
    assert (tmp_path / E.BENCH_FILE).is_file()
    table = E.speed_table(bench)
    ours = {r["key"]: r["cells"][0]["ours"] for r in table["rows"]}
    for model in E.SPEED_MODELS:
        assert ours[model] is not None and ours[model]["mean"] > 0, model
    assert "ours on" in table["caption"]


def test_an_interrupted_run_is_resumed(tmp_path: Path, one_thread):
    from smgraph.train import train

    data = tmp_path / "data"
    write_split_stores(data, samples=4)
    settings = E.ExperimentConfig(
        data=data, out=tmp_path / "out", quick=True, epochs=2, max_train_batches=2, hidden=8
    )
    v = E.Variant("mlp")
    rdir = E.run_dir(settings, v, 0)
    # one epoch finished, then the process died: last.pt but no done.json
    train(E.train_config(v, 0, settings, rdir).replace(epochs=1), progress=False)
    assert (rdir / "last.pt").is_file() and not (rdir / E.DONE_FILE).is_file()
    info = E.train_run(v, 0, settings)
    assert info["epochs_run"] == 2
    lines = (rdir / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["epoch"] for line in lines] == [0, 1]


def test_summary_counts_the_findings():
    plan = E.paper_plan()
    seeds = [0, 1, 2]
    tables = E.build_tables(plan, _fake_evals(plan, seeds), seeds)
    found = [f for t in tables for f in R.findings(t) if f.agrees is not None]
    n_agree = sum(f.agrees for f in found)
    firm_agree = sum(1 for f in found if f.agrees and f.resolved)
    line = R.summary(tables)[2]
    assert line.startswith(f"Of {len(found)} comparisons") and f", {n_agree} agree" in line
    assert f"({firm_agree} by more than the spread over seeds)" in line
    # the synthetic NRI-mlp disagrees with the paper (it beats the best baseline here)
    assert any("sup. NRI-mlp beats the best baseline" in line for line in R.summary(tables))


def test_parallel_runs_equal_sequential_ones(tmp_path: Path, one_thread):
    data = tmp_path / "data"
    write_split_stores(data, samples=4)
    kw = {"data": data, "quick": True, "epochs": 1, "max_train_batches": 2, "hidden": 8}
    par = E.ExperimentConfig(out=tmp_path / "par", jobs=2, **kw)
    seq = E.ExperimentConfig(out=tmp_path / "seq", **kw)
    variants = [E.Variant("linear")]
    evaluations = {v: [("test_base", 10)] for v in variants}
    assert E.run_parallel(par, variants, evaluations, [0]) == 1
    assert E.run_parallel(par, variants, evaluations, [0]) == 0  # all cached
    for v in variants:
        E.train_run(v, 0, seq)
        a = E.evaluate_run(v, 0, "test_base", 10, par)
        b = E.evaluate_run(v, 0, "test_base", 10, seq)
        assert a["mse"] == pytest.approx(b["mse"], rel=1e-5)


# ------------------------------------------------------------- budgets and chunks


def test_a_paused_run_resumes_where_it_stopped(tmp_path: Path, one_thread):
    import time

    from smgraph.train import TrainingPaused, train

    data = tmp_path / "data"
    write_split_stores(data, samples=4)
    settings = E.ExperimentConfig(data=data, out=tmp_path / "out", quick=True, hidden=8)
    v = E.Variant("mlp")
    cfg = E.train_config(v, 0, settings, E.run_dir(settings, v, 0)).replace(epochs=1)
    train(cfg, progress=False)
    with pytest.raises(TrainingPaused, match="deadline reached before epoch 1"):
        train(cfg.replace(epochs=3), resume=True, progress=False, deadline=time.time() - 1)
    with pytest.raises(E.Pending, match="time budget spent before mlp_ps10 seed 0"):
        E.train_run(v, 0, settings, deadline=time.time() - 1)
    assert not (E.run_dir(settings, v, 0) / E.DONE_FILE).is_file()
    assert E.train_run(v, 0, settings)["epochs_run"] == 3  # QUICK epochs


def test_time_budget_reports_what_finished_and_the_same_command_continues(
    tmp_path: Path, one_thread
):
    data, out = tmp_path / "data", tmp_path / "results"
    write_split_stores(data, samples=4)
    argv = ["paper", "--data", str(data), "--out", str(out), *TINY]
    assert E.main([*argv, "--time-budget", "0.001"]) == 0
    first = json.loads((out / "results.json").read_text())
    assert first["meta"]["complete"] is False and first["meta"]["pending"]
    # a call whose budget is spent before anything finished still trains one run
    assert first["meta"]["n_trained_now"] == 1 and len(first["runs"]) == 1
    assert first["warnings"][0].startswith("incomplete: 23 of 24 runs")
    assert "incomplete" in (out / "REPORT.md").read_text()
    assert E.main(argv) == 0
    done = json.loads((out / "results.json").read_text())
    assert done["meta"]["complete"] and done["meta"]["n_trained_now"] == 23
    # the history of calls and where each run trained are kept
    assert [i["trained_now"] for i in done["meta"]["invocations"]] == [1, 23]
    assert done["meta"]["trained_on"].startswith("24 runs on auto (")  # device as given
    assert "- **invocations**" in (out / "REPORT.md").read_text()
    run = next((out / "runs").glob("*/seed0"))
    assert "CPU threads" in json.loads((run / "done.json").read_text())["machine"]


def test_matched_dense_runs_take_their_sources_budget(tmp_path: Path, one_thread):
    data = tmp_path / "data"
    write_split_stores(data, samples=4)
    settings = E.ExperimentConfig(data=data, out=tmp_path / "out", quick=True, hidden=8)
    source = E.Variant("nri-rnn", "supervised")
    steps = E.Variant("nri-rnn", "supervised", protocol="dense", match="steps")
    seconds = E.Variant("nri-rnn", "supervised", protocol="dense", match="seconds")
    assert steps.source == source and source.source is None
    with pytest.raises(E.Pending, match="waits for nri-rnn_sup_d2_ps10"):
        E.train_run(steps, 0, settings)
    info = E.train_run(source, 0, settings)
    assert info["train_steps"] > 0 and info["epoch_seconds"] > 0
    cfg = E.train_config(steps, 0, settings, tmp_path / "x")
    assert cfg.protocol == "dense" and cfg.max_steps == info["train_steps"]
    assert cfg.eval_t0 == 51  # scored on the paper run's frames
    assert E.train_config(seconds, 0, settings, tmp_path / "y").max_seconds == pytest.approx(
        info["epoch_seconds"]
    )
    assert E.train_run(steps, 0, settings)["train_steps"] == info["train_steps"]
    with pytest.raises(ValueError, match="match"):
        E.Variant("nri-rnn", "supervised", match="steps")  # a paper-protocol run is the source


def test_parallel_runs_train_matched_runs_after_their_sources(tmp_path: Path, one_thread):
    data = tmp_path / "data"
    write_split_stores(data, samples=4)
    kw = {"data": data, "quick": True, "epochs": 1, "max_train_batches": 2, "hidden": 8}
    par = E.ExperimentConfig(out=tmp_path / "par", jobs=2, **kw)
    source = E.Variant("nri-rnn", "supervised")
    matched = E.Variant("nri-rnn", "supervised", protocol="dense", match="steps")
    evaluations = {source: [("test_base", 10)], matched: [("test_base", 10)]}
    assert E.run_parallel(par, [matched, source], evaluations, [0]) == 2
    done = json.loads((E.run_dir(par, matched, 0) / E.DONE_FILE).read_text())
    src = json.loads((E.run_dir(par, source, 0) / E.DONE_FILE).read_text())
    assert done["config"]["max_steps"] == src["train_steps"]


def test_skipped_models_are_neither_trained_nor_evaluated(tmp_path: Path, one_thread):
    data = tmp_path / "data"
    write_split_stores(data, samples=4)
    kw = {"data": data, "quick": True, "epochs": 1, "max_train_batches": 2, "hidden": 8}
    settings = E.ExperimentConfig(out=tmp_path / "out", jobs=2, skip_models=("mlp",), **kw)
    variants = [E.Variant("linear"), E.Variant("mlp")]
    evaluations = {v: [("test_base", 10)] for v in variants}
    assert E.run_parallel(settings, variants, evaluations, [0]) == 1
    assert (E.run_dir(settings, variants[0], 0) / E.DONE_FILE).is_file()
    assert not E.run_dir(settings, variants[1], 0).exists()
    args = E.build_parser().parse_args(["plan", "--skip-models", "lstm-paper,mlp"])
    assert E.settings_from_args(args).skip_models == ("lstm-paper", "mlp")
    with pytest.raises(ValueError, match="skip_models"):
        E.ExperimentConfig(skip_models=("nope",))


def test_a_plan_with_skipped_models_reports_them_pending(tmp_path: Path, one_thread):
    data, out = tmp_path / "data", tmp_path / "results"
    write_split_stores(data, samples=4)
    argv = ["paper", "--data", str(data), "--out", str(out), *TINY]
    assert E.main([*argv, "--skip-models", "lstm-paper"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["meta"]["complete"] is False
    assert res["meta"]["pending"] == ["lstm-paper_ps10 seed 0 (skipped: skip_models)"]
    assert res["warnings"][0].startswith("incomplete: 1 of 24 runs")
    assert "(--skip-models)" in res["warnings"][0]
