"""start_rollout + continue_rollout (a burn-in shared by many action sequences) equal the
models' forward, for every sequence, with gradients to the actions."""

from __future__ import annotations

import pytest
import torch

from smgraph.graph import fully_connected, labels_to_edges
from smgraph.models import ModelConfig, ModelInput, build_model

pytestmark = pytest.mark.usefixtures("one_thread")


def _edges(b: int, n: int) -> torch.Tensor:
    s, r = fully_connected(n)
    labels = torch.randint(0, 2, (b, s.numel()), generator=torch.Generator().manual_seed(1))
    return labels_to_edges(labels, s, r, n)


@pytest.mark.parametrize(
    "name,kw",
    [
        ("nri-rnn", {"burn_in": 5, "use_velocity": True}),
        ("nri-rnn", {"burn_in": 1, "skip_first": True}),
        ("nri-rnn", {"burn_in": 3, "action_frames": 2}),
        ("nri-mlp", {"burn_in": 4, "use_velocity": True}),
        ("lstm", {"lstm_burn_in": 6, "use_velocity": True}),
        ("lstm", {"lstm_burn_in": 1}),
    ],
)
def test_continued_rollouts_equal_forward(name: str, kw: dict) -> None:
    torch.manual_seed(0)
    b, n, r, steps = 2, 6, 3, 4
    cfg = ModelConfig(name=name, n_nodes=n, n_actions=2, encoder_hidden=8, decoder_hidden=8,
                      baseline_hidden=8, **kw)  # fmt: skip
    model = build_model(cfg).eval()
    # non-zero output layers: an untrained model would only repeat its last frame
    for p in model.parameters():
        torch.nn.init.normal_(p, std=0.3)
    bi = model.burn_in
    pos = torch.randn(b, n, bi, 3)
    hist = torch.randn(b, bi, 2)
    plans = torch.randn(b, r, steps, 2, requires_grad=True)
    edges = _edges(b, n) if name.startswith("nri") else None
    source = "true" if edges is not None else "inferred"
    start = model.start_rollout(ModelInput(pos, hist, edges=edges), source)
    acts = torch.cat([hist[:, None].expand(b, r, bi, 2), plans], dim=2).reshape(b * r, -1, 2)
    got = model.continue_rollout(start, acts, steps, repeats=r)
    rep = lambda t: None if t is None else t.repeat_interleave(r, 0)  # noqa: E731
    want = model(ModelInput(rep(pos), acts, edges=rep(edges)), steps, edge_source=source)
    torch.testing.assert_close(got, want.predictions, rtol=1e-5, atol=1e-5)
    (g,) = torch.autograd.grad(got.sum(), plans)
    assert g.abs().sum() > 0


def test_continue_rollout_checks_the_actions() -> None:
    model = build_model(ModelConfig(name="lstm", n_nodes=4, baseline_hidden=8, lstm_burn_in=3))
    start = model.start_rollout(ModelInput(torch.randn(2, 4, 3, 3), torch.randn(2, 3, 4)))
    with pytest.raises(ValueError, match=r"B \* repeats = 4"):
        model.continue_rollout(start, torch.randn(2, 6, 4), 2, repeats=2)
    with pytest.raises(ValueError, match="n_nodes=4"):
        model.start_rollout(ModelInput(torch.randn(2, 5, 3, 3), torch.randn(2, 3, 4)))
