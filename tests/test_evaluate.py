"""Evaluation: deterministic windows, metrics against a direct computation, other node
counts, clear errors for bad inputs, plots, and the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import write_tiny_stores

from smgraph.config import TrainConfig
from smgraph.data import Normaliser, read_raw
from smgraph.evaluate import evaluate
from smgraph.train import train

ROOT = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_stores(tmp_path_factory.mktemp("data"))


def _train(data: Path, out: Path, model: str, **kw) -> Path:
    cfg = TrainConfig(
        data=str(data),
        out=str(out),
        model=model,
        epochs=1,
        batch_size=8,
        encoder_hidden=8,
        decoder_hidden=8,
        max_train_batches=2,
        device="cpu",
        patience=None,
        **kw,
    )
    return train(cfg, progress=False)


@pytest.fixture(scope="module")
def runs(data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    return {
        "nri": _train(data, root / "nri", "nri-rnn"),
        "uns": _train(data, root / "uns", "nri-mlp", edges="unsupervised", edge_types=3),
        "mlp": _train(data, root / "mlp", "mlp", extra={"baseline_hidden": 8}),
        "last": _train(data, root / "last", "last"),
        "lstm": _train(data, root / "lstm", "lstm", extra={"baseline_hidden": 8}),
    }


def test_result_layout_and_json(data: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    res = evaluate(runs["nri"], data, "test_base", steps=25, json_path=tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text()) == res
    assert res["model"] == "nri-rnn" and res["split"] == "test_base" and res["steps"] == 25
    assert res["t0"] == 55 and res["n_samples"] == 6 and res["n_nodes"] == 12
    for key in ("mse", "msen", "mse_per_step", "mse_mm2_per_step"):
        assert len(res[key]) == 25 and all(np.isfinite(res[key])), key
    # MSE_k is the running mean of the per-step errors
    np.testing.assert_allclose(
        res["mse"], np.cumsum(res["mse_per_step"]) / np.arange(1, 26), rtol=1e-5
    )
    assert 0.0 <= res["edge_accuracy"] <= 1.0 and 0.0 <= res["edge_f1"] <= 1.0
    assert res["edge_relabel"] is False
    uns = evaluate(runs["uns"], data, "test_base", steps=5)
    assert uns["edge_relabel"] is True and 0.0 <= uns["edge_accuracy"] <= 1.0
    assert evaluate(runs["mlp"], data, "test_base", steps=5)["edge_accuracy"] is None


def test_last_position_metrics_match_a_direct_computation(
    data: Path, runs: dict[str, Path]
) -> None:
    steps = 10
    res = evaluate(runs["last"], data, "test_base", steps=steps)
    raw = read_raw(data, "train")
    norm = Normaliser.fit(raw["positions"], raw["actions"], "minmax")
    pos = norm.positions(read_raw(data, "test_base")["positions"]).astype(np.float64)
    last = pos[:, 54]  # frame t0 - 1
    target = pos[:, 55 : 55 + steps]  # frames t0 .. t0 + steps - 1
    want = ((target - last[:, None]) ** 2).mean(axis=(0, 2, 3))
    np.testing.assert_allclose(res["mse_per_step"], want, rtol=1e-4)
    assert res["mse"][-1] == pytest.approx(((target - last[:, None]) ** 2).mean(), rel=1e-4)


def test_every_model_is_scored_on_the_same_frames(data: Path, runs: dict[str, Path]) -> None:
    from smgraph.data import load_split, make_loader
    from smgraph.evaluate import load_run, predict

    truths = []
    for name in ("nri", "lstm", "last"):
        cfg, mcfg, norm, model, _ = load_run(runs[name])
        split = load_split(data, "test_base", norm, mcfg.n_actions)
        start = 55 - model.burn_in
        loader = make_loader(
            split,
            window=model.burn_in + 5,
            batch_size=4,
            start_min=start,
            start_max=start,
            context=(0, 50) if cfg.is_nri else None,
        )
        truths.append(predict(cfg, model, loader, 5, torch.device("cpu"))["truth"])
    assert truths[0].shape == (6, 12, 5, 3)
    for t in truths[1:]:
        np.testing.assert_array_equal(t, truths[0])


def test_nri_evaluates_on_nine_nodes(data: Path, runs: dict[str, Path]) -> None:
    res = evaluate(runs["nri"], data, "test_fingers", steps=10)
    assert res["n_nodes"] == 9 and res["padded_actions"] == 1
    assert all(np.isfinite(res["mse"])) and res["edge_accuracy"] is not None
    oracle = evaluate(runs["nri"], data, "test_fingers", steps=10, edge_source="true")
    assert oracle["edge_source"] == "true"


def test_fixed_size_model_on_other_node_count_is_a_clear_error(
    data: Path, runs: dict[str, Path]
) -> None:
    with pytest.raises(ValueError, match=r"9 nodes but model 'mlp' was built for n_nodes=12"):
        evaluate(runs["mlp"], data, "test_fingers", steps=5)


def test_bad_inputs_are_clear_errors(data: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no run directory"):
        evaluate(tmp_path / "nope", data, "test_base")
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "config.json").write_text((runs["nri"] / "config.json").read_text())
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        evaluate(empty, data, "test_base")
    with pytest.raises(FileNotFoundError, match="test_motion"):
        evaluate(runs["nri"], data, "test_motion")
    with pytest.raises(ValueError, match=r"steps must be in \[1, 45\]"):
        evaluate(runs["nri"], data, "test_base", steps=46)
    with pytest.raises(ValueError, match="steps must be an int"):
        evaluate(runs["nri"], data, "test_base", steps=0)


def test_config_that_does_not_match_the_checkpoint(runs: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "tampered"
    shutil.copytree(runs["nri"], run)
    cfg = TrainConfig.from_json(run / "config.json")
    cfg.replace(decoder_hidden=16).to_json(run / "config.json")
    with pytest.raises(ValueError, match="decoder_hidden: checkpoint 8 vs config 16"):
        evaluate(run, tmp_path, "test_base")


def test_plots_are_written(data: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    res = evaluate(runs["nri"], data, "test_base", steps=5, plots=True, plots_dir=tmp_path)
    names = sorted(Path(p).name for p in res["plots"])
    assert names == ["adjacency.png", "error_per_step.png", "trajectories.png"]
    for p in res["plots"]:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = evaluate(runs["lstm"], data, "test_base", steps=5, plots=True, plots_dir=tmp_path / "l")
    assert len(res["plots"]) == 2  # no adjacency without edges


def test_cli_evaluates_end_to_end(
    data: Path, runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    out = tmp_path / "out.json"
    cmd = [sys.executable, "-m", "smgraph.evaluate", str(runs["nri"]), "--data", str(data)]
    cmd += ["--split", "test_fingers", "--steps", "10", "--json", str(out), "--plots"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    res = json.loads(out.read_text())
    assert res["n_nodes"] == 9 and len(res["mse"]) == 10
    assert (runs["nri"] / "plots" / "test_fingers" / "trajectories.png").is_file()
    from smgraph.evaluate import main

    assert main([str(tmp_path / "nope"), "--data", str(data)]) == 2
    assert "no run directory" in capsys.readouterr().err
