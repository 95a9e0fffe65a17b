"""The training loop: config validation, checkpoints, resume, NaN stop, early stopping, CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import write_tiny_stores

import smgraph.train as train_mod
from smgraph.checkpoint import atomic_torch_save, load_checkpoint, save_checkpoint
from smgraph.config import TrainConfig, differing_fields
from smgraph.train import TrainingDiverged, train

ROOT = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_stores(tmp_path_factory.mktemp("data"))


def tiny(data: Path, out: Path, **kw) -> TrainConfig:
    """A config that trains in well under a second per epoch."""
    base = {
        "data": str(data),
        "out": str(out),
        "model": "nri-rnn",
        "epochs": 2,
        "batch_size": 8,
        "encoder_hidden": 8,
        "decoder_hidden": 8,
        "max_train_batches": 3,
        "device": "cpu",
        "patience": None,
    }
    base.update(kw)
    return TrainConfig(**base)


def metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


# -- config ----------------------------------------------------------------------------


def test_config_json_round_trip(tmp_path: Path) -> None:
    cfg = TrainConfig(
        model="nri-mlp", edges="unsupervised", edge_types=3, prior=[0.9, 0.05, 0.05], seed=3
    )
    assert TrainConfig.from_json(cfg.to_json()) == cfg
    cfg.to_json(tmp_path / "c.json")
    assert TrainConfig.from_json(tmp_path / "c.json") == cfg
    assert TrainConfig(model="lstm").resolved_burn_in == 50
    assert TrainConfig(model="nri-rnn").window == 15


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"model": "gnn"}, "model must be one of"),
        ({"edges": "semi"}, "edges must be one of"),
        ({"edge_types": 4}, "edge_types must be 2 or 3"),
        ({"lr": 0.0}, "lr must be"),
        ({"lr_gamma": 1.5}, r"lr_gamma must be in \(0, 1\]"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"prediction_steps": 0}, "prediction_steps must be >= 1"),
        ({"edges": "unsupervised", "prior": [0.5, 0.6]}, "prior must sum to 1"),
        ({"edges": "unsupervised", "prior": [1.0]}, "prior must have edge_types=2"),
        ({"prior": [0.5, 0.5]}, "prior applies to unsupervised NRI only"),
        ({"dropout": 1.0}, r"dropout must be in \[0, 1\)"),
        ({"burn_in": 60}, "eval_t0=55 must be >= burn_in=60"),
        ({"device": "tpu"}, "device must be cpu, cuda, cuda:N or auto"),
        ({"extra": {"bogus": 1}}, "not model options"),
        ({"model": "mlp", "skip_first": True}, "skip_first applies to NRI"),
    ],
)
def test_config_rejects_bad_values(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TrainConfig(**changes)


def test_config_type_errors_and_unknown_fields() -> None:
    with pytest.raises(TypeError, match="epochs must be an int"):
        TrainConfig(epochs=2.5)
    with pytest.raises(TypeError, match="skip_first must be a bool"):
        TrainConfig(skip_first=1)
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        TrainConfig.from_dict({"modle": "mlp"})


def test_differing_fields() -> None:
    old = TrainConfig().to_dict()
    new = TrainConfig(epochs=7, lr=3e-4, threads=2).to_dict()
    assert differing_fields(old, new) == ["epochs", "lr", "threads"]
    assert differing_fields(old, new, ("epochs", "threads")) == ["lr"]
    assert differing_fields(old, dict(old)) == []
    # a key on one side only differs unless its value there is None
    assert differing_fields({"a": 1}, {}) == ["a"]
    assert differing_fields({"a": None}, {}) == []


# -- checkpoints -----------------------------------------------------------------------


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=0.5)
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    sched.step()
    path = save_checkpoint(
        tmp_path / "c.pt",
        model=model,
        model_config={"name": "x"},
        train_config={"lr": 1e-3},
        normaliser={"mode": "minmax"},
        epoch=4,
        optimizer=opt,
        scheduler=sched,
        best_valid=0.25,
        best_epoch=3,
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]  # no temporary left
    state = load_checkpoint(path)
    again = torch.nn.Linear(3, 2)
    again.load_state_dict(state["model"])
    for a, b in zip(model.parameters(), again.parameters(), strict=True):
        assert torch.equal(a, b)
    assert state["epoch"] == 4 and state["best_valid"] == 0.25 and state["best_epoch"] == 3
    assert state["optimizer"]["param_groups"][0]["lr"] == pytest.approx(5e-4)
    assert state["scheduler"]["last_epoch"] == 1
    assert state["normaliser"] == {"mode": "minmax"}


def test_interrupted_save_keeps_the_previous_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import smgraph.checkpoint as ckpt

    atomic_torch_save({"epoch": 1}, tmp_path / "c.pt")

    def dies_half_way(obj, f):
        f.write(b"partial bytes")
        raise KeyboardInterrupt  # the process is killed while writing

    monkeypatch.setattr(ckpt.torch, "save", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        atomic_torch_save({"epoch": 2}, tmp_path / "c.pt")
    monkeypatch.undo()
    assert torch.load(tmp_path / "c.pt") == {"epoch": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]


def test_load_checkpoint_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    atomic_torch_save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="missing"):
        load_checkpoint(tmp_path / "foreign.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        load_checkpoint(tmp_path / "junk.pt")


# -- training --------------------------------------------------------------------------


def test_train_writes_run_and_learns(data: Path, tmp_path: Path) -> None:
    # the decoder starts as the last-position model; width 16 learns past it in 36 steps
    cfg = tiny(data, tmp_path / "run", epochs=3, max_train_batches=12, lr=2e-3)
    cfg = cfg.replace(encoder_hidden=16, decoder_hidden=16)
    run = train(cfg, progress=False)
    names = {p.name for p in run.iterdir()}
    assert {"config.json", "checkpoint.pt", "last.pt", "metrics.jsonl", "normaliser.json"} <= names
    rows = metrics(run)
    assert [r["epoch"] for r in rows] == [0, 1, 2]
    assert rows[-1]["train_loss"] < rows[0]["train_loss"]
    assert {"train_nll", "train_edge_ce", "valid_mse", "valid_edge_accuracy"} <= set(rows[0])
    best = load_checkpoint(run / "checkpoint.pt")
    assert best["epoch"] == min(range(3), key=lambda e: rows[e]["valid_mse"])
    assert load_checkpoint(run / "last.pt")["epoch"] == 2
    assert TrainConfig.from_json(run / "config.json") == cfg


def test_resume_equals_uninterrupted_run(data: Path, tmp_path: Path) -> None:
    full = train(tiny(data, tmp_path / "full"), progress=False)
    part = train(tiny(data, tmp_path / "part", epochs=1), progress=False)
    assert len(metrics(part)) == 1
    train(tiny(data, tmp_path / "part", epochs=2), resume=True, progress=False)
    a, b = metrics(full), metrics(part)
    assert [r["epoch"] for r in b] == [0, 1]
    for ra, rb in zip(a, b, strict=True):
        assert ra["train_loss"] == rb["train_loss"]
        assert ra["valid_mse"] == rb["valid_mse"]
    wa = load_checkpoint(full / "last.pt")["model"]
    wb = load_checkpoint(part / "last.pt")["model"]
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


def test_resume_checks(data: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"no last\.pt"):
        train(tiny(data, tmp_path / "none"), resume=True, progress=False)
    train(tiny(data, tmp_path / "run", epochs=1), progress=False)
    with pytest.raises(FileExistsError, match="already holds a run"):
        train(tiny(data, tmp_path / "run", epochs=1), progress=False)
    with pytest.raises(ValueError, match=r"lr: 0\.0005 -> 0\.001"):
        train(tiny(data, tmp_path / "run", lr=1e-3), resume=True, progress=False)


def test_nan_loss_stops_and_keeps_last_good_checkpoint(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = train_mod.loss_terms
    calls = {"n": 0}

    def poisoned(cfg, model, inp, prior, steps=None):
        loss, parts, out = real(cfg, model, inp, prior, steps)
        calls["n"] += 1
        if calls["n"] > 3:  # the first epoch (3 batches) is clean
            loss = loss * float("nan")
        return loss, parts, out

    monkeypatch.setattr(train_mod, "loss_terms", poisoned)
    out = tmp_path / "run"
    with pytest.raises(TrainingDiverged, match=r"non-finite training loss .* epoch 1 batch 0"):
        train(tiny(data, out, epochs=3), progress=False)
    assert load_checkpoint(out / "last.pt")["epoch"] == 0
    best = load_checkpoint(out / "checkpoint.pt")
    assert best["epoch"] == 0
    assert all(torch.isfinite(v).all() for v in best["model"].values() if v.is_floating_point())
    assert len(metrics(out)) == 1


def test_early_stopping_keeps_best_epoch(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scores = iter([0.5, 0.3, 0.4, 0.6, 0.7, 0.8])
    monkeypatch.setattr(train_mod, "validate", lambda *a, **k: {"valid_mse": next(scores)})
    run = train(tiny(data, tmp_path / "run", epochs=6, patience=2), progress=False)
    rows = metrics(run)
    assert [r["epoch"] for r in rows] == [0, 1, 2, 3]  # epochs 2 and 3 did not improve
    assert load_checkpoint(run / "checkpoint.pt")["epoch"] == 1
    assert rows[-1]["best_epoch"] == 1


@pytest.mark.parametrize(
    ("model", "edges", "extra"),
    [
        ("nri-mlp", "unsupervised", {"prior": [0.9, 0.1]}),
        ("lstm", "supervised", {}),
        ("last", "supervised", {}),
        ("mlp", "supervised", {"extra": {"baseline_hidden": 8}}),
    ],
)
def test_every_model_trains(data: Path, tmp_path: Path, model: str, edges: str, extra) -> None:
    run = train(tiny(data, tmp_path / model, model=model, edges=edges, **extra), progress=False)
    rows = metrics(run)
    assert rows and all(r["valid_mse"] > 0 for r in rows)
    if model == "last":
        assert len(rows) == 1 and rows[0]["lr"] == 0.0  # nothing to learn: scored once
    if model == "nri-mlp":
        assert "train_kl" in rows[0]


def test_cli_trains_end_to_end(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "smgraph.train", "--data", str(data), "--out", str(out)]
    cmd += ["--model", "nri-rnn", "--edges", "supervised", "--edge-types", "3", "--epochs", "1"]
    cmd += ["--encoder-hidden", "8", "--decoder-hidden", "8", "--max-train-batches", "2"]
    cmd += ["--device", "auto", "--no-progress"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert Path(done.stdout.strip()) == out
    assert TrainConfig.from_json(out / "config.json").edge_types == 3
    # resume from the run's own config, one more epoch (the same CLI code, in-process)
    assert train_mod.main(["--out", str(out), "--resume", "--epochs", "2", "--no-progress"]) == 0
    assert [r["epoch"] for r in metrics(out)] == [0, 1]
    assert train_mod.main(["--data", str(data), "--edge-types", "5"]) == 2
    assert "edge_types must be 2 or 3" in capsys.readouterr().err


def test_every_config_field_is_a_flag() -> None:
    import dataclasses

    from smgraph.train import build_parser, config_from_args

    parser = build_parser()
    dests = {a.dest for a in parser._actions}
    assert {f.name for f in dataclasses.fields(TrainConfig)} <= dests
    args = parser.parse_args(
        ["--lr-gamma", "0.25", "--prior", "0.9,0.1", "--edges", "unsupervised"]
    )
    cfg = config_from_args(args)
    assert cfg.lr_gamma == 0.25 and cfg.prior == [0.9, 0.1] and cfg.epochs == TrainConfig().epochs
