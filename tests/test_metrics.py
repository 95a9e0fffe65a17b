"""Metrics and losses against hand-computed answers."""

import math

import pytest
import torch

from smgraph.losses import edge_cross_entropy, kl_categorical, nll_gaussian
from smgraph.metrics import (
    best_relabelling,
    edge_accuracy,
    edge_f1,
    mse_k,
    mse_per_step,
    msen_k,
)


def _traj():
    # B=1, N=2, S=2, D=1
    target = torch.tensor([[[[1.0], [2.0]], [[0.0], [0.0]]]])
    pred = torch.tensor([[[[0.0], [4.0]], [[1.0], [-1.0]]]])
    return pred, target


def test_mse_per_step_and_mse_k_by_hand():
    pred, target = _traj()
    # step 0 errors: (1, 1) -> 1; step 1 errors: (4, 1) -> 2.5
    assert mse_per_step(pred, target).tolist() == [1.0, 2.5]
    assert mse_k(pred, target, 1) == 1.0
    assert mse_k(pred, target, 2) == pytest.approx(1.75)


def test_msen_k_by_hand_and_last_position_scores_one():
    pred, target = _traj()
    last = torch.tensor([[[0.0], [1.0]]])
    # motion over 2 steps: node0 (1, 4), node1 (1, 1) -> 7; error 1+4+1+1 = 7
    assert msen_k(pred, target, last, 2) == pytest.approx(1.0)
    # k = 1: error 1 + 1 = 2, motion 1 + 1 = 2
    assert msen_k(pred, target, last, 1) == pytest.approx(1.0)
    target2 = torch.tensor([[[[2.0], [4.0]], [[1.0], [1.0]]]])
    # error (4 + 0 + 0 + 4) = 8; motion (4 + 16 + 0 + 0) = 20
    assert msen_k(pred, target2, last, 2) == pytest.approx(8 / 20)
    g = torch.Generator().manual_seed(0)
    tgt = torch.randn(3, 4, 5, 2, generator=g)
    last_obs = torch.randn(3, 4, 2, generator=g)
    repeat = last_obs.unsqueeze(2).expand_as(tgt)
    assert msen_k(repeat, tgt, last_obs, 5) == pytest.approx(1.0)


def test_metric_argument_errors():
    pred, target = _traj()
    with pytest.raises(ValueError, match="k must be an int in"):
        mse_k(pred, target, 3)
    with pytest.raises(ValueError, match="pred and target"):
        mse_per_step(pred, target[:, :1])
    with pytest.raises(ValueError, match="does not move"):
        msen_k(pred, torch.zeros_like(target), torch.zeros(1, 2, 1), 2)
    with pytest.raises(ValueError, match="last_observed"):
        msen_k(pred, target, torch.zeros(1, 3, 1), 2)


def test_relabelling_invariant_accuracy_on_swapped_labels():
    true = torch.tensor([[0, 1, 1, 0, 0, 1]])
    swapped = 1 - true
    assert edge_accuracy(swapped, true, 2, relabel=True) == 1.0
    assert edge_accuracy(swapped, true, 2, relabel=False) == 0.0
    assert edge_f1(swapped, true, 2, relabel=True) == 1.0
    assert edge_f1(swapped, true, 2, relabel=False) == 0.0
    assert best_relabelling(swapped, true, 2).tolist() == [1, 0]


def test_relabelling_three_types_cyclic():
    true = torch.tensor([[0, 1, 2, 2, 1, 0, 0]])
    pred = (true + 1) % 3  # 0->1, 1->2, 2->0
    assert edge_accuracy(pred, true, 3, relabel=True) == 1.0
    assert edge_accuracy(pred, true, 3, relabel=False) == 0.0
    assert best_relabelling(pred, true, 3).tolist() == [2, 0, 1]


def test_edge_f1_by_hand():
    true = torch.tensor([[1, 1, 0, 0, 1, 0]])
    pred = torch.tensor([[1, 0, 1, 0, 1, 0]])
    # TP = 2, FP = 1, FN = 1 -> F1 = 4 / 6
    assert edge_f1(pred, true, 2, relabel=False) == pytest.approx(2 / 3)
    assert edge_accuracy(pred, true, 2, relabel=False) == pytest.approx(4 / 6)
    none = torch.zeros(1, 4, dtype=torch.long)
    assert edge_f1(none, none, 2, relabel=False) == 1.0


def test_edge_metric_errors():
    with pytest.raises(ValueError, match="must lie in"):
        edge_accuracy(torch.tensor([[2]]), torch.tensor([[0]]), 2, relabel=False)
    with pytest.raises(ValueError, match=r"\[B, E\]"):
        edge_f1(torch.tensor([[0, 1]]), torch.tensor([[0]]), 2, relabel=True)


def test_nll_gaussian_matches_nri_normalisation():
    pred = torch.zeros(2, 3, 4, 1)
    target = torch.ones(2, 3, 4, 1)
    var = 0.5
    # each element contributes 1 / (2 * 0.5) = 1; 24 elements / (B * N = 6) = 4
    assert float(nll_gaussian(pred, target, var)) == pytest.approx(4.0)
    const = 0.5 * math.log(2 * math.pi * var) * 24 / 6
    assert float(nll_gaussian(pred, target, var, add_const=True)) == pytest.approx(4.0 + const)
    with pytest.raises(ValueError, match="variance"):
        nll_gaussian(pred, target, 0.0)


def test_kl_categorical_by_hand():
    uniform = torch.full((1, 6, 2), 0.5)
    assert float(kl_categorical(uniform, None, n_nodes=3)) == pytest.approx(0.0, abs=1e-6)
    q = torch.tensor([[[0.9, 0.1], [0.9, 0.1]]])
    prior = torch.tensor([0.5, 0.5])
    per_edge = 0.9 * math.log(0.9 / 0.5) + 0.1 * math.log(0.1 / 0.5)
    assert float(kl_categorical(q, prior, n_nodes=2)) == pytest.approx(2 * per_edge / 2, rel=1e-5)
    sparse = torch.tensor([0.9, 0.1])
    assert float(kl_categorical(q, sparse, n_nodes=2)) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="prior must have shape"):
        kl_categorical(q, torch.tensor([0.2, 0.3, 0.5]), n_nodes=2)


def test_edge_cross_entropy_by_hand():
    logits = torch.tensor([[[0.0, math.log(3.0)], [0.0, 0.0]]])
    labels = torch.tensor([[1, 0]])
    expect = (-math.log(3 / 4) - math.log(1 / 2)) / 2
    assert float(edge_cross_entropy(logits, labels)) == pytest.approx(expect, rel=1e-6)
