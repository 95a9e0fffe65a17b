"""Scoring as the paper scored (smgraph.paper_scoring and evaluate's ``paper`` section),
each option against a hand computation on toy stores."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import write_tiny_stores

from smgraph import paper_numbers as P
from smgraph import paper_scoring as S
from smgraph.config import TrainConfig, paper_defaults
from smgraph.data import Normaliser, read_raw
from smgraph.evaluate import evaluate
from smgraph.metrics import edge_accuracy, edge_f1
from smgraph.models.nri import NRIModel
from smgraph.train import train

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_tiny_stores(tmp_path_factory.mktemp("data"))


def _run(data, out, model, protocol="paper", **kw):
    base = paper_defaults(model) if protocol == "paper" else {}
    base.update(
        data=str(data), out=str(out), model=model, epochs=1, batch_size=6, device="cpu",
        encoder_hidden=8, decoder_hidden=8, extra={"baseline_hidden": 8}, max_train_batches=1,
    )  # fmt: skip
    base.update(kw)
    return train(TrainConfig(**base), progress=False)


@pytest.fixture(scope="module")
def runs(data, tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    return {
        "last": _run(data, root / "last", "last"),
        "sup": _run(data, root / "sup", "nri-rnn"),
        "uns": _run(data, root / "uns", "nri-rnn", edges="unsupervised"),
        "mlp": _run(data, root / "mlp", "mlp-paper"),
    }


def _scalar(data):
    raw = read_raw(data, "train")
    return Normaliser.fit(raw["positions"], raw["actions"], "scalar")


# ------------------------------------------------------------------------------- MSEn


def test_msen_length_sums_the_per_frame_mse_over_the_finger_length():
    truth = np.zeros((1, 2, 3, 1))
    pred = np.array([1.0, 2.0, 3.0]).reshape(1, 1, 3, 1).repeat(2, axis=1)
    # per-frame MSE 1, 4, 9; MSEn_k = cumulative sum / 0.7185
    np.testing.assert_allclose(S.mse_per_step(pred, truth), [1.0, 4.0, 9.0])
    np.testing.assert_allclose(S.msen_length(pred, truth), np.array([1, 5, 14]) / 0.7185)


def test_the_papers_msen_is_the_length_normalised_list_summed():
    """Table II: MSEn_10 / MSE_10 lies in 14.1..15.2 for every model, 10 / 0.7185 = 13.9;
    the last-position row 10 * 1.656e-3 / 0.7185 = 0.0230 vs the printed 0.0233."""
    ratios = [r["msen_10"] / r["mse_10"] for r in P.MODEL_COMPARISON.values()]
    assert all(13.9 < x < 15.3 for x in ratios)
    last = P.MODEL_COMPARISON["last"]
    assert 10 * last["mse_10"] / S.SMG_FINGER_LENGTH == pytest.approx(last["msen_10"], rel=0.02)


def test_msen_distance_and_displacement_by_hand():
    # one point moving along x: history frames (last 2 = data_decoder's first) then targets
    history = np.array([0.0, 1.0, 2.0]).reshape(1, 1, 3, 1)
    truth = np.array([4.0, 7.0, 7.0, 9.0]).reshape(1, 1, 4, 1)
    pred = truth + np.array([0.0, 1.0, 2.0, 3.0]).reshape(1, 1, 4, 1)
    # dd = [1, 2, 4, 7, 7, 9] (offset 2); ind = 1, 2 with squared errors 1, 4
    # ind 1: moved |2-1| != 0, path 1 -> 1/1; ind 2: path 1 + 2 = 3 -> 4/3
    np.testing.assert_allclose(S.msen_distance(pred, truth, history, offset=2), [1.0, 4 / 3])
    # displacement: |dd[1]-dd[0]| = 1 -> 1; |dd[2]-dd[0]| = 3 -> 4/3
    np.testing.assert_allclose(S.msen_displacement(pred, truth, history, offset=2), [1.0, 4 / 3])
    # a point that does not move is skipped (NaN when no point moved)
    still = np.zeros((1, 1, 4, 1))
    assert np.isnan(S.msen_distance(still + 1, still, np.zeros((1, 1, 2, 1)), 2)).all()


def test_last_position_paper_scores_by_hand(data, runs):
    """Scalar units, first predicted frame 51 (the paper protocol), 10 steps."""
    res = evaluate(runs["last"], data, "test_base", steps=10)
    norm = _scalar(data)
    pos = norm.positions(read_raw(data, "test_base")["positions"]).astype(np.float64)
    last, target = pos[:, 50], pos[:, 51:61]  # [S, N, D], [S, 10, N, D]
    per_step = ((target - last[:, None]) ** 2).mean(axis=(0, 2, 3))
    paper = res["paper"]
    np.testing.assert_allclose(paper["mse_per_step"], per_step, rtol=1e-4)
    np.testing.assert_allclose(paper["mse"][9], per_step.mean(), rtol=1e-4)
    np.testing.assert_allclose(paper["msen"][9], per_step.sum() / 0.7185, rtol=1e-4)
    assert res["t0"] == 51 and paper["node_slots"] == 12
    # ours stays per coordinate: another number from the same prediction
    assert res["mse"][9] != pytest.approx(paper["mse"][9], rel=1e-3)


# ------------------------------------------------------------------------------- edges


def test_edge_scores_unrelabelled_per_hand_by_hand():
    true = np.array([[1, 1, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]])
    pred = np.array([[1, 0, 1, 0, 0, 0], [0, 1, 1, 0, 0, 0]])
    # hand 0: tp 1, fp 1, fn 1, acc 4/6, F1 2/4; hand 1: tp 0, fp 2, fn 1, acc 3/6,
    # F1 SMG's 2 / (fp + fn) = 2/3
    acc, f1 = S.edge_scores(pred, true)
    assert acc == pytest.approx((4 / 6 + 3 / 6) / 2)
    assert f1 == pytest.approx((0.5 + 2 / 3) / 2)
    # the types swapped: unrelabelled (paper) 0, relabelled (ours) perfect
    flipped = 1 - true
    assert S.edge_scores(flipped, true)[0] == 0.0
    t, f = torch.from_numpy(true), torch.from_numpy(flipped)
    assert edge_accuracy(f, t, 2, relabel=True) == 1.0 and edge_f1(f, t, 2, relabel=True) == 1.0


def test_unsupervised_paper_edges_are_not_relabelled(data, runs):
    res = evaluate(runs["uns"], data, "test_base", steps=5)
    assert res["edge_relabel"] is True and res["paper"]["edge_relabel"] is False
    assert res["paper"]["edge_source"] == "inferred"
    assert 0.0 <= res["paper"]["edge_accuracy"] <= res["edge_accuracy"] + 1e-12


# ---------------------------------------------------------------- true-edge decoding


def test_supervised_nri_is_paper_scored_along_the_true_edges(data, runs, monkeypatch):
    sources = []
    real = NRIModel.forward

    def spy(self, inp, steps, edge_source="inferred"):
        sources.append(edge_source)
        return real(self, inp, steps, edge_source)

    monkeypatch.setattr(NRIModel, "forward", spy)
    sup = evaluate(runs["sup"], data, "test_base", steps=5, batch_size=64)
    assert sources == ["inferred", "true"]  # ours, then the paper's pass
    assert sup["edge_source"] == "inferred" and sup["paper"]["edge_source"] == "true"
    sources.clear()
    evaluate(runs["uns"], data, "test_base", steps=5, batch_size=64)
    assert sources == ["inferred"]  # one pass serves both scorings
    # the paper's pass equals the oracle evaluation's own pass, in scalar units
    oracle = evaluate(runs["sup"], data, "test_base", steps=5, edge_source="true")
    np.testing.assert_allclose(oracle["paper"]["mse"], sup["paper"]["mse"], rtol=1e-6)


# -------------------------------------------------------------------- 12 node slots


def test_fixed_size_models_are_scored_on_twelve_slots(data, runs):
    with pytest.raises(ValueError, match="9 nodes but model 'mlp-paper'"):
        evaluate(runs["mlp"], data, "test_fingers", steps=5)
    res = evaluate(runs["mlp"], data, "test_fingers", steps=5, pad_nodes=12)
    assert (res["n_nodes"], res["node_slots"], res["padded_actions"]) == (9, 12, 1)
    assert res["paper"]["node_slots"] == 12
    assert all(np.isfinite(res["mse"])) and all(np.isfinite(res["paper"]["mse"]))


def test_padded_slots_by_hand_with_the_last_position(data, runs):
    """Padded nodes stand still at 0 mm: the last position predicts them exactly, so the
    paper's 12-slot MSE is 9/12 of the 9-node one (in SMG's scalar units)."""
    res = evaluate(runs["last"], data, "test_fingers", steps=5, pad_nodes=12)
    assert res["node_slots"] == 9 and res["paper"]["node_slots"] == 12  # own pass: 9 nodes
    norm = _scalar(data)
    pos = norm.positions(read_raw(data, "test_fingers")["positions"]).astype(np.float64)
    err9 = ((pos[:, 51:56] - pos[:, 50:51]) ** 2).mean()
    np.testing.assert_allclose(res["paper"]["mse"][4], err9 * 9 / 12, rtol=1e-4)
