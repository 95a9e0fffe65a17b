"""LearnedDynamics: the model's own predictions in millimetres, batched over candidates,
the burn-in shared by them; clear errors for a model that cannot control a hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from smgraph.control.dynamics import History, LearnedDynamics
from smgraph.data import Normaliser
from smgraph.models import ModelConfig, ModelInput, build_model

pytestmark = pytest.mark.usefixtures("one_thread")


def _norm() -> Normaliser:
    return Normaliser("minmax", [30.0, 0.0, -60.0], [40.0, 40.0, 35.0], 6.5, 6.5)


def _model(name: str, n: int = 12, **kw):
    torch.manual_seed(0)
    cfg = ModelConfig(name=name, n_nodes=n, encoder_hidden=8, decoder_hidden=8,
                      baseline_hidden=8, encoder_frames=6, **kw)  # fmt: skip
    m = build_model(cfg).eval()
    for p in m.parameters():
        torch.nn.init.normal_(p, std=0.2)
    return m


def _history(e: int, n: int, f: int, length: int) -> History:
    rng = np.random.default_rng(0)
    pos = rng.normal([30.0, 0.0, -60.0], 10.0, (e, length, n, 3))
    return History(pos, rng.uniform(0, 13, (e, length, f)))


@pytest.mark.parametrize("name,kw", [("nri-rnn", {"skip_first": True}), ("nri-mlp", {}),
                                     ("lstm", {"lstm_burn_in": 6}), ("mlp", {})])  # fmt: skip
def test_rollout_is_the_models_prediction_in_mm(name: str, kw: dict) -> None:
    e, k, h, f, n = 2, 3, 4, 4, 12
    model = _model(name, **kw)
    norm = _norm()
    dyn = LearnedDynamics(model, norm, n, f)
    hist = _history(e, n, f, 8)
    plans = torch.as_tensor(np.random.default_rng(1).uniform(0, 13, (e, k, h, f)))
    ctx = dyn.prepare(hist)
    got = dyn.rollout(ctx, plans)
    assert got.shape == (e, k, h, n, 3)
    # the model called directly on each candidate, the encoder on the history
    bi = model.burn_in
    for i in range(e):
        for j in range(k):
            pos = torch.from_numpy(norm.positions(hist.positions[i : i + 1, -bi:])).permute(
                0, 2, 1, 3
            )
            acts = np.concatenate([hist.commands[i, -bi:], plans[i, j].numpy()])[None]
            ctx_p = torch.from_numpy(norm.positions(hist.positions[i : i + 1, -6:])).permute(
                0, 2, 1, 3
            )
            ctx_a = torch.from_numpy(norm.actions(hist.commands[i : i + 1, -6:]))
            inp = ModelInput(pos, torch.from_numpy(norm.actions(acts)), ctx_p, ctx_a)
            with torch.no_grad():
                want = model(inp, h).predictions[0].transpose(0, 1)
            torch.testing.assert_close(got[i, j], norm.unnormalise_positions(want), rtol=1e-4,
                                       atol=1e-3)  # fmt: skip
    # differentiable in the plans
    p = plans.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(dyn.rollout(ctx, p).sum(), p)
    assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_a_graph_model_takes_a_smaller_hand_with_its_cables_at_zero() -> None:
    dyn = LearnedDynamics(_model("nri-rnn"), _norm(), 9, 3)
    ctx = dyn.prepare(_history(1, 9, 3, 6))
    assert dyn.rollout(ctx, torch.full((1, 2, 3, 3), 5.0)).shape == (1, 2, 3, 9, 3)


def test_models_that_cannot_control_the_hand_are_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"built for n_nodes=12.*9 nodes.*graph model"):
        LearnedDynamics(_model("mlp"), _norm(), 9, 3)
    with pytest.raises(ValueError, match="5 fingers but the model takes 4"):
        LearnedDynamics(_model("nri-rnn", 15), _norm(), 15, 5)
    with pytest.raises(ValueError, match="3 per finger"):
        LearnedDynamics(_model("nri-rnn"), _norm(), 10, 3)
    dyn = LearnedDynamics(_model("nri-rnn"), _norm(), 12, 4)
    with pytest.raises(ValueError, match="reads 6 frames of history, got 3"):
        dyn.prepare(_history(1, 12, 4, 3))
    with pytest.raises(ValueError, match="has 9 nodes"):
        dyn.prepare(_history(1, 9, 3, 8))
