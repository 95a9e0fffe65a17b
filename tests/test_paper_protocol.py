"""The paper protocol (the authors' budget), their baselines, SMG's burn-in, budgets.

Every expected number here is worked out from ``joaodalmeida/SMG``'s code by hand:
``models/train.py`` (windows lines 239-243 and 366-370, early stopping 812-833),
``models/modules.py`` (``RNNDecoder.forward``), ``models/linear_baseline.py``,
``models/lstm_baseline.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import write_tiny_stores

import smgraph.train as train_mod
from smgraph.checkpoint import load_checkpoint
from smgraph.config import PAPER_BUDGETS, TrainConfig, paper_budget, paper_defaults
from smgraph.data import (
    Normaliser,
    pad_node_slots,
    prepare_split,
    read_raw,
    subset_raw,
    train_steps_for,
    valid_steps_for,
)
from smgraph.models import ModelConfig, ModelInput, build_model
from smgraph.train import paper_should_stop, train

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_stores(tmp_path_factory.mktemp("data"))


def paper_cfg(data: Path, out: Path, model: str = "nri-rnn", **kw) -> TrainConfig:
    base = paper_defaults(model)
    base.update(
        data=str(data),
        out=str(out),
        model=model,
        device="cpu",
        encoder_hidden=8,
        decoder_hidden=8,
        extra={**base["extra"], "baseline_hidden": 8},
        batch_size=5,
    )
    base.update(kw)
    return TrainConfig(**base)


def metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


# ------------------------------------------------------------------------- the budget


def test_paper_budgets_are_smgs_script_defaults():
    nri = paper_budget("nri-rnn")
    assert (nri.epochs, nri.patience, nri.lr_decay_every, nri.to_end) == (220, 5, 100, False)
    assert paper_budget("nri-mlp") == nri and paper_budget("mlp") == nri  # ours: the NRI's
    lin = paper_budget("linear-paper")
    assert (lin.epochs, lin.patience, lin.lr_decay_every, lin.to_end) == (200, None, 200, True)
    assert paper_budget("mlp-paper") == lin
    lstm = paper_budget("lstm-paper")
    assert (lstm.epochs, lstm.patience, lstm.lr_decay_every, lstm.to_end) == (200, 40, 200, False)
    d = paper_defaults("nri-rnn")
    assert d == {
        "protocol": "paper",
        "epochs": 220,
        "patience": 5,
        "lr_decay_every": 100,
        "lr_gamma": 0.5,
        "lr": 5e-4,
        "batch_size": 32,
        "eval_t0": 51,
        "extra": {"output_init": "torch"},  # SMG's models keep nn.Linear's default init
    }
    assert paper_defaults("mlp")["extra"] == {}  # our baselines keep their zero output layer
    assert set(PAPER_BUDGETS) == {"nri", "linear-paper", "mlp-paper", "lstm-paper"}


def test_cli_protocol_paper_takes_the_budget_and_flags_override():
    cfg = train_mod.config_from_args(train_mod.build_parser().parse_args(["--protocol", "paper"]))
    assert (cfg.protocol, cfg.epochs, cfg.patience, cfg.lr_decay_every) == ("paper", 220, 5, 100)
    assert cfg.eval_t0 == 51 and cfg.batch_size == 32
    assert cfg.extra == {"output_init": "torch"}
    args = ["--protocol", "paper", "--extra", '{"baseline_hidden": 8}']
    cfg = train_mod.config_from_args(train_mod.build_parser().parse_args(args))
    assert cfg.extra == {"output_init": "torch", "baseline_hidden": 8}  # merged, not replaced
    args = ["--protocol", "paper", "--model", "lstm-paper", "--epochs", "7"]
    cfg = train_mod.config_from_args(train_mod.build_parser().parse_args(args))
    assert (cfg.epochs, cfg.patience, cfg.lr_decay_every) == (7, 40, 200)
    assert TrainConfig().protocol == "dense"
    with pytest.raises(ValueError, match="prediction_steps must be >= 2"):
        TrainConfig(protocol="paper", prediction_steps=1)
    with pytest.raises(ValueError, match="smg_burn_in applies to"):
        TrainConfig(model="nri-mlp", smg_burn_in=True)


# ------------------------------------------------------------------------- the windows


def test_paper_windows_are_smgs_fixed_frames_once_per_hand_in_store_order(data: Path):
    """SMG's RNN: data[:, :, -50-5+1 : -50+10] = frames 46..59 (5 burn-in, 9 targets
    51..59); validation data[:, :, -54:] = frames 46..99 (49 targets)."""
    cfg = paper_cfg(data, data / "unused")
    raw = read_raw(data, "train")
    norm = Normaliser.fit(raw["positions"], raw["actions"], "minmax")
    tr = prepare_split("train", raw, norm)
    va = prepare_split("valid", read_raw(data, "valid"), norm)
    train_loader, valid_loader = tr.train_loader(cfg, 5), va.valid_loader(cfg, 5)
    for epoch in (0, 3):
        batches = list(train_loader.epoch(epoch))
        samples = torch.cat([b.sample for b in batches]).tolist()
        assert samples == list(range(tr.n_samples))  # each hand once, in store order
        assert all((b.start == 46).all() for b in batches)
        assert all(b.positions.shape[2] == 14 for b in batches)
        assert all(b.context_positions.shape[2] == 50 for b in batches)
    b = next(iter(train_loader.epoch(0)))
    np.testing.assert_array_equal(b.positions[0].numpy(), tr.positions[0, 46:60].transpose(1, 0, 2))
    vb = list(valid_loader.epoch(0))
    assert sum(len(x) for x in vb) == va.n_samples
    assert all(x.positions.shape[2] == 54 and (x.start == 46).all() for x in vb)
    assert train_steps_for(cfg, 100) == 9
    assert valid_steps_for(cfg, 100) == 49
    # the authors' linear/MLP baselines roll out to the last frame in training
    lin = paper_cfg(data, data / "unused", model="linear-paper")
    assert train_steps_for(lin, 100) == 49
    # our dense protocol is unchanged
    dense = TrainConfig(data=str(data))
    assert train_steps_for(dense, 100) == 10 and dense.window == 15


def test_paper_training_visits_each_hand_once_per_epoch(data: Path, tmp_path: Path):
    run = train(paper_cfg(data, tmp_path / "r", epochs=2, patience=None), progress=False)
    rows = metrics(run)
    n_train = 12  # write_tiny_stores
    assert [r["steps"] for r in rows] == [3, 6]  # ceil(12 / 5) batches an epoch
    assert all(r["stop"] is None for r in rows)
    assert {"valid_nll", "valid_mse", "best_valid_nll", "valid_rises"} <= set(rows[0])
    assert n_train == read_raw(data, "train")["positions"].shape[0]


# --------------------------------------------------------------------- early stopping


def test_paper_should_stop_is_smgs_rule():
    # no improvement for patience epochs is not enough: SMG stops when epoch > best + patience
    assert paper_should_stop(8, 3, 0, 5) is None
    assert "no improvement since epoch 3" in paper_should_stop(9, 3, 0, 5)
    # rises in a row >= patience / 2 = 2.5, i.e. 3
    assert paper_should_stop(5, 5, 2, 5) is None
    assert "rose 3 epochs" in paper_should_stop(5, 5, 3, 5)
    assert paper_should_stop(500, 0, 99, None) is None  # patience None never stops


def _scripted(monkeypatch: pytest.MonkeyPatch, losses: list[float]) -> None:
    it = iter(losses)

    def fake(*args, **kw):
        v = next(it)
        return {"valid_mse": v, "valid_nll": v}

    monkeypatch.setattr(train_mod, "validate", fake)


def test_paper_run_stops_patience_plus_one_epochs_after_its_best(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    # best at epoch 1; epochs 2..7 do not improve and never rise three times in a row
    _scripted(monkeypatch, [5.0, 1.0, 3.0, 2.0, 4.0, 2.0, 3.0, 2.5, 9.0, 9.0])
    run = train(paper_cfg(data, tmp_path / "r", epochs=20, max_train_batches=1), progress=False)
    rows = metrics(run)
    assert [r["epoch"] for r in rows] == list(range(8))  # stops after epoch 7 > 1 + 5
    assert "no improvement since epoch 1" in rows[-1]["stop"]
    assert load_checkpoint(run / "checkpoint.pt")["epoch"] == 1
    # a resumed stopped run does not train on
    train(paper_cfg(data, tmp_path / "r", epochs=20, max_train_batches=1), resume=True)
    assert len(metrics(run)) == 8


def test_paper_run_stops_on_three_rises_in_a_row_epoch_zero_counting(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    # SMG's previous loss starts at 0, so epoch 0 is a rise: 3 rises after epoch 2
    _scripted(monkeypatch, [1.0, 2.0, 3.0, 0.1, 0.1])
    run = train(paper_cfg(data, tmp_path / "r", epochs=20, max_train_batches=1), progress=False)
    rows = metrics(run)
    assert [r["valid_rises"] for r in rows] == [1, 2, 3]
    assert "rose 3 epochs in a row" in rows[-1]["stop"]


def test_dense_protocol_early_stopping_is_unchanged(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    _scripted(monkeypatch, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    cfg = TrainConfig(
        data=str(data), out=str(tmp_path / "d"), encoder_hidden=8, decoder_hidden=8,
        batch_size=8, max_train_batches=1, epochs=6, patience=3, device="cpu",
    )  # fmt: skip
    rows = metrics(train(cfg, progress=False))
    assert len(rows) == 4  # three rises do not stop the dense protocol; patience 3 does


# ------------------------------------------------------------------------------ budgets


def test_max_steps_cuts_an_epoch_and_max_seconds_stops(data: Path, tmp_path: Path):
    cfg = TrainConfig(
        data=str(data), out=str(tmp_path / "s"), encoder_hidden=8, decoder_hidden=8,
        batch_size=4, epochs=5, patience=None, device="cpu", max_steps=7,
    )  # fmt: skip
    rows = metrics(train(cfg, progress=False))
    assert [r["steps"] for r in rows][-1] == 7
    assert rows[-1]["stop"].startswith("training budget spent")
    cfg = cfg.replace(out=str(tmp_path / "t"), max_steps=None, max_seconds=1e-6)
    rows = metrics(train(cfg, progress=False))
    assert len(rows) == 1 and rows[0]["steps"] == 1  # one batch, then the clock has run out


def test_train_subset_trains_and_normalises_on_the_first_hands(data: Path, tmp_path: Path):
    cfg = paper_cfg(data, tmp_path / "k", epochs=1, train_subset=7)
    run = train(cfg, progress=False)
    assert metrics(run)[0]["steps"] == 2  # 7 hands in batches of 5
    raw = subset_raw(read_raw(data, "train"), 7)
    want = Normaliser.fit(raw["positions"], raw["actions"], "minmax")
    got = Normaliser.load_json(run / "normaliser.json")
    np.testing.assert_allclose(got.pos_scale, want.pos_scale)
    with pytest.raises(ValueError, match="train_subset must be an int in"):
        subset_raw(read_raw(data, "train"), 13)


# ----------------------------------------------------------------- normalisation, slots


def test_scalar_normaliser_is_one_offset_and_scale_by_hand():
    pos = np.zeros((1, 2, 1, 3))
    pos[0, 0, 0] = [-10.0, 0.0, 4.0]
    pos[0, 1, 0] = [2.0, 30.0, 5.0]
    act = np.array([[[1.0], [3.0]]])
    norm = Normaliser.fit(pos, act, "scalar")
    # range over all coordinates: -10 .. 30 -> offset 10, half-range 20
    np.testing.assert_allclose(norm.pos_offset, [10.0, 10.0, 10.0])
    np.testing.assert_allclose(norm.pos_scale, [20.0, 20.0, 20.0])
    np.testing.assert_allclose(norm.positions(pos)[0, 1, 0], [-0.4, 1.0, -0.25])
    assert (norm.act_offset, norm.act_scale) == (2.0, 1.0)
    assert Normaliser.from_dict(norm.to_dict()).mode == "scalar"


def test_pad_node_slots_by_hand():
    raw = {
        "positions": np.ones((2, 3, 9, 3), np.float32),
        "actions": np.ones((2, 3, 3), np.float32),
        "edges": np.ones((2, 9, 9), np.uint8),
        "node_finger": np.repeat(np.arange(3), 3)[None].repeat(2, 0),
    }
    out, n = pad_node_slots(raw, 12)
    assert n == 9 and out["positions"].shape == (2, 3, 12, 3)
    assert (out["positions"][:, :, 9:] == 0).all() and (out["positions"][:, :, :9] == 1).all()
    assert (out["edges"][:, 9:] == 0).all() and (out["edges"][:, :, 9:] == 0).all()
    assert out["node_finger"][0].tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    assert out["actions"] is raw["actions"]
    with pytest.raises(ValueError, match="cannot pad 9 nodes to 8"):
        pad_node_slots(raw, 8)


# -------------------------------------------------------------- SMG's burn-in off-by-one


def _rand_input(model, steps: int, n: int = 4, b: int = 2) -> ModelInput:
    g = torch.Generator().manual_seed(3)
    cfg = model.cfg
    length = model.burn_in + steps
    return ModelInput(
        positions=torch.randn(b, n, length, cfg.n_dims, generator=g),
        actions=torch.randn(b, length, cfg.n_actions, generator=g),
        context_positions=torch.randn(b, n, cfg.encoder_frames, cfg.n_dims, generator=g),
        context_actions=torch.randn(b, cfg.encoder_frames, cfg.n_actions, generator=g),
        edges=(torch.rand(b, n, n, generator=g) > 0.5).long() * (1 - torch.eye(n).long()),
    )


@pytest.mark.parametrize("name", ["nri-rnn", "lstm-paper"])
def test_smg_burn_in_feeds_the_first_target_as_truth(name):
    """SMG: ``if step <= burn_in_steps: ins = inputs[:, step]``: 6 true frames for a
    burn-in of 5, so the second prediction starts from the true first target."""
    kw = {"encoder_hidden": 8, "decoder_hidden": 8, "baseline_hidden": 4, "encoder_frames": 6}
    if name == "lstm-paper":
        kw["lstm_burn_in"] = 5
    out = {}
    for smg in (False, True):
        torch.manual_seed(0)
        cfg = ModelConfig(name=name, n_nodes=4, n_dims=2, n_actions=2, smg_burn_in=smg, **kw)
        model = build_model(cfg).eval()
        for p in model.parameters():  # move off the zero-initialised output layer
            torch.nn.init.normal_(p, 0.0, 0.3) if not p.any() else None
        inp = _rand_input(model, 4)
        base = model(inp, 4, edge_source="true" if name == "nri-rnn" else "inferred").predictions
        pos = inp.positions.clone()
        pos[:, :, model.burn_in] += 1.0  # the first target frame
        src = "true" if name == "nri-rnn" else "inferred"
        moved = model(ModelInput(pos, *_rest(inp)), 4, edge_source=src).predictions
        out[smg] = (base, moved)
    base, moved = out[False]
    assert torch.equal(base, moved)  # our models never read a target
    base, moved = out[True]
    assert torch.equal(base[:, :, 0], moved[:, :, 0])  # the first prediction is unchanged
    assert not torch.allclose(base[:, :, 1], moved[:, :, 1])  # the second reads the truth


def _rest(inp: ModelInput) -> tuple:
    return (inp.actions, inp.context_positions, inp.context_actions, inp.edges)


def test_smg_burn_in_is_refused_by_the_fast_rollout():
    cfg = ModelConfig(name="nri-rnn", smg_burn_in=True, encoder_hidden=8, decoder_hidden=8)
    with pytest.raises(ValueError, match="smg_burn_in"):
        build_model(cfg).for_inference()
    with pytest.raises(ValueError, match="smg_burn_in applies to"):
        ModelConfig(name="lstm", n_nodes=4, smg_burn_in=True)


# ------------------------------------------------------------------ the authors' baselines


def _paper_model(name: str, n: int = 4, **kw):
    cfg = ModelConfig(name=name, n_nodes=n, n_dims=2, n_actions=3, baseline_hidden=6, **kw)
    torch.manual_seed(1)
    return build_model(cfg).eval()


def test_linear_paper_is_one_joint_map_to_absolute_positions():
    model = _paper_model("linear-paper")
    # N*5*D + 6*F inputs -> N*D outputs (SMG: 12*5*3 + 6*4 = 204 -> 36)
    assert model.net.in_features == 4 * 5 * 2 + 6 * 3 and model.net.out_features == 8
    with torch.no_grad():
        model.net.weight.zero_()
        model.net.bias.copy_(torch.arange(8.0))
    inp = _rand_input(model, 3)
    pred = model(inp, 3).predictions
    # absolute output, no residual: every step predicts the bias, whatever the input
    assert torch.equal(pred, torch.arange(8.0).view(1, 4, 1, 2).expand(2, 4, 3, 2))
    big = ModelConfig(name="linear-paper", n_nodes=12, n_dims=3, n_actions=4)
    assert build_model(big).net.in_features == 204


@pytest.mark.parametrize("name", ["linear-paper", "mlp-paper", "lstm-paper"])
def test_paper_baselines_read_the_action_of_the_predicted_frame_and_no_future(name):
    model = _paper_model(name, **({"lstm_burn_in": 5} if name == "lstm-paper" else {}))
    inp = _rand_input(model, 4)
    base = model(inp, 4).predictions
    bi = model.burn_in
    for j in range(4):
        acts = inp.actions.clone()
        acts[:, bi + j] += 1.0
        out = model(ModelInput(inp.positions, acts, *_rest(inp)[1:]), 4).predictions
        assert torch.equal(out[:, :, :j], base[:, :, :j])
        assert not torch.allclose(out[:, :, j], base[:, :, j])
    pos = inp.positions.clone()
    pos[:, :, bi:] = 1e3
    assert torch.equal(model(ModelInput(pos, *_rest(inp)), 4).predictions, base)


def test_linear_paper_reads_five_frames_of_states_and_six_of_actions():
    model = _paper_model("linear-paper", burn_in=6)  # the first prediction is from t = 5
    inp = _rand_input(model, 1)
    base = model(inp, 1).predictions
    for frame, reads in ((0, False), (1, True), (5, True)):  # states of frames t-4 .. t
        pos = inp.positions.clone()
        pos[:, :, frame] += 1.0
        got = model(ModelInput(pos, *_rest(inp)), 1).predictions
        assert torch.allclose(got, base) != reads, frame
    for frame in range(7):  # actions of frames t-4 .. t+1 = 1 .. 6
        acts = inp.actions.clone()
        acts[:, frame] += 1.0
        got = model(ModelInput(inp.positions, acts, *_rest(inp)[1:]), 1).predictions
        assert torch.allclose(got, base) == (frame == 0), frame


def test_lstm_paper_is_two_layers_of_width_n_times_hidden():
    cfg = TrainConfig(model="lstm-paper", extra={"baseline_hidden": 256})
    mcfg = cfg.model_config(12, 4, 3)
    assert mcfg.lstm_layers == 2 and mcfg.lstm_burn_in == 50
    model = _paper_model("lstm-paper", n=12, lstm_layers=2, lstm_burn_in=5)
    assert model.rnn.num_layers == 2 and model.rnn.hidden_size == 12 * 6
    assert model.rnn.input_size == 12 * 6 and model.fc2_2.out_features == 12 * 2
    assert model.fc1_1.bias[0].item() == pytest.approx(0.1)  # SMG's init_weights


@pytest.mark.parametrize("smg_burn_in", [False, True])
def test_lstm_paper_runs_its_true_frames_as_one_sequence_like_frame_by_frame(smg_burn_in):
    """The burn-in in one LSTM call gives the frame-by-frame rollout's predictions and
    gradients (to rounding)."""
    model = _paper_model("lstm-paper", lstm_burn_in=5, smg_burn_in=smg_burn_in)
    inp = _rand_input(model, 4)
    fast = model(inp, 4).predictions
    ref = model.rollout_frame_by_frame(inp, 4)
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-6)
    g_fast = torch.autograd.grad(fast.square().sum(), list(model.parameters()))
    g_ref = torch.autograd.grad(ref.square().sum(), list(model.parameters()))
    for a, b in zip(g_fast, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["linear-paper", "mlp-paper", "lstm-paper"])
def test_paper_baselines_train_under_the_paper_protocol(data: Path, tmp_path: Path, name):
    run = train(paper_cfg(data, tmp_path / name, model=name, epochs=2), progress=False)
    rows = metrics(run)
    assert len(rows) == 2 and all(np.isfinite(r["valid_nll"]) for r in rows)
    assert rows[0]["lr"] == pytest.approx(5e-4)


@pytest.mark.parametrize("name", ["nri-rnn", "nri-mlp", "mlp", "lstm", "linear"])
def test_output_init_torch_keeps_pytorchs_default_where_ours_starts_at_zero(name):
    kw = {"n_nodes": 4, "n_dims": 2, "n_actions": 2, "encoder_hidden": 8, "decoder_hidden": 8}
    kw["baseline_hidden"] = 8
    ours = build_model(ModelConfig(name=name, **kw))
    smg = build_model(ModelConfig(name=name, output_init="torch", **kw))
    if name.startswith("nri"):
        a, b = ours.decoder.out.fc3.weight, smg.decoder.out.fc3.weight
    elif name == "linear":
        a, b = ours.weight, smg.weight
    else:
        a = (ours.net[-1] if name == "mlp" else ours.out).weight
        b = (smg.net[-1] if name == "mlp" else smg.out).weight
    assert not a.any() and b.abs().sum() > 0
    with pytest.raises(ValueError, match="output_init"):
        ModelConfig(name=name, output_init="xavier", **kw)
