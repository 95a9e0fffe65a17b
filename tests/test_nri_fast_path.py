"""NRI decoders against a straightforward reference computation of the same parameters.

The reference uses none of the decoder's shortcuts: the pair MLP's first layer is a
[E, 2H] x [2H, H] product on cat(h_i, h_j) per edge type, every type is computed for
every edge and weighted by ``rel``, the GRU input is built from scratch each step,
and the first warm-up step goes through the full message MLP of the zero state.
"""

import pytest
import torch
import torch.nn.functional as F
from helpers import random_input, random_model

from smgraph.graph import edges_to_labels, fully_connected
from smgraph.models import ModelConfig, ModelInput
from smgraph.models.base import step_actions
from smgraph.models.nri import EdgeMessages, NRIModel, gumbel_softmax

SMALL = {"encoder_hidden": 16, "decoder_hidden": 24, "encoder_frames": 6}
B, N, STEPS = 2, 5, 4


pytestmark = pytest.mark.usefixtures("one_thread")


def _model(name: str, **kw) -> NRIModel:
    cfg = ModelConfig(name=name, n_nodes=N, n_dims=2, n_actions=3, **{**SMALL, **kw})
    # the output layer starts at zero, which would hide every message: draw it too
    model = random_model(cfg, 0).double()
    assert isinstance(model, NRIModel)
    return model


def _input(model: NRIModel, seed: int = 1) -> ModelInput:
    return random_input(model, B, N, STEPS, seed, torch.float64)


def _ref_messages(msg: EdgeMessages, h: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
    """Dense messages of h [B, N, H_in] summed at the receivers: [B, N, H]."""
    n_in, t, hid = h.shape[-1], msg.types, msg.n_hid
    senders, receivers = fully_connected(h.shape[1])
    pair = torch.cat([h[:, senders], h[:, receivers]], dim=-1)  # [B, E, 2 H_in]
    w1 = msg.w1.view(n_in, 2, t, hid)
    total = 0.0
    for k in range(t):
        w1k = torch.cat([w1[:, 0, k], w1[:, 1, k]], dim=0)  # [2 H_in, H]
        a = msg.act(pair @ w1k + msg.b1[k])
        m = msg.act(a @ msg.w2[k] + msg.b2[k])
        total = total + m * rel[..., msg.first_type + k].unsqueeze(-1)
    agg = h.new_zeros(h.shape[0], h.shape[1], hid)
    return agg.index_add(1, receivers, total)


def _ref_out(out, x: torch.Tensor) -> torch.Tensor:
    x = F.relu(x @ out.fc1.weight + out.fc1.bias)
    x = F.relu(x @ out.fc2.weight + out.fc2.bias)
    return x @ out.fc3.weight + out.fc3.bias


def _ref_rollout(model: NRIModel, inp: ModelInput, rel: torch.Tensor) -> torch.Tensor:
    """Predictions [B, N, steps, D] of the model's decoder, computed the plain way."""
    cfg, dec, bi = model.cfg, model.decoder, model.burn_in
    pos, acts = inp.positions, inp.actions
    n = pos.shape[1]

    def features(x, prev, t):
        parts = [x]
        if cfg.use_velocity:
            parts.append(x - prev if prev is not None else torch.zeros_like(x))
        a = step_actions(acts, t, cfg.action_frames)
        parts.append(a.unsqueeze(1).expand(-1, n, -1))
        return torch.cat(parts, dim=-1)

    preds = []
    if cfg.name == "nri-rnn":
        hid = dec.n_hid
        hidden = pos.new_zeros(pos.shape[0], n, hid)
        prev = None
        for t in range(bi - 1 + STEPS):
            x = pos[:, :, t] if t < bi else preds[-1]
            u = features(x, prev, t)
            gi = u @ dec.input_gates.weight + dec.input_gates.bias
            gh = _ref_messages(dec.messages, hidden, rel) @ dec.hidden_gates.weight
            r = torch.sigmoid(gi[..., :hid] + gh[..., :hid])
            z = torch.sigmoid(gi[..., hid : 2 * hid] + gh[..., hid : 2 * hid])
            cand = torch.tanh(gi[..., 2 * hid :] + r * gh[..., 2 * hid :])
            hidden = (1 - z) * cand + z * hidden
            if t >= bi - 1:
                preds.append(x + _ref_out(dec.out, hidden))
            prev = x
    else:
        x, prev = pos[:, :, bi - 1], (pos[:, :, bi - 2] if bi >= 2 else None)
        for s in range(STEPS):
            u = features(x, prev, bi - 1 + s)
            agg = _ref_messages(dec.messages, u, rel)
            prev, x = x, x + _ref_out(dec.out, torch.cat([u, agg], dim=-1))
            preds.append(x)
    return torch.stack(preds, dim=2)


CASES = [
    pytest.param({}, id="default"),
    pytest.param({"skip_first": True, "edge_types": 3}, id="skip_first-K3"),
    pytest.param({"use_velocity": True, "action_frames": 2}, id="velocity-2frames"),
]


@pytest.mark.parametrize("name", ["nri-rnn", "nri-mlp"])
@pytest.mark.parametrize("kw", CASES)
@pytest.mark.parametrize("mode", ["eval-hard", "eval-soft", "eval-true", "train-true"])
def test_decoder_matches_reference(name: str, kw: dict, mode: str) -> None:
    model = _model(name, hard_eval=mode != "eval-soft", **kw)
    inp = _input(model)
    source = "true" if mode.endswith("true") else "inferred"
    training = mode.startswith("train")
    model.train(training)
    with torch.set_grad_enabled(training):  # the autograd and the in-place paths
        out = model(inp, STEPS, edge_source=source)
    with torch.no_grad():
        if source == "true":
            s, r = fully_connected(N)
            labels = edges_to_labels(inp.edges, s, r)
            rel = F.one_hot(labels, model.cfg.edge_types).double()
        elif mode == "eval-hard":
            rel = F.one_hot(out.edge_logits.argmax(-1), model.cfg.edge_types).double()
        else:
            rel = out.edge_prob
        ref = _ref_rollout(model, inp, rel)
    assert out.predictions.shape == ref.shape
    torch.testing.assert_close(out.predictions.detach(), ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("name", ["nri-rnn", "nri-mlp"])
@pytest.mark.parametrize("kw", CASES)
def test_training_forward_and_gradients_match_reference(name: str, kw: dict) -> None:
    """Soft Gumbel edges in train mode: same predictions and parameter gradients."""
    model = _model(name, **kw).train()
    inp = _input(model)
    torch.manual_seed(5)
    out = model(inp, STEPS)
    grads = torch.autograd.grad(out.predictions.square().sum(), list(model.decoder.parameters()))
    torch.manual_seed(5)  # the same Gumbel noise
    logits = model.encode(inp.context_positions, inp.context_actions)
    rel = gumbel_softmax(logits, model.cfg.tau, hard=False)
    ref = _ref_rollout(model, inp, rel)
    ref_grads = torch.autograd.grad(ref.square().sum(), list(model.decoder.parameters()))
    torch.testing.assert_close(out.predictions, ref, rtol=1e-10, atol=1e-10)
    for (pname, _), g, rg in zip(model.decoder.named_parameters(), grads, ref_grads, strict=True):
        torch.testing.assert_close(g, rg, rtol=1e-9, atol=1e-9, msg=lambda m, p=pname: f"{p}: {m}")


def test_float32_rnn_rollout_matches_reference_to_1e5() -> None:
    """The default precision at the benchmark's width, one-hot eval edges."""
    cfg = ModelConfig(name="nri-rnn", n_nodes=N, n_dims=2, n_actions=3, encoder_frames=6)
    model = random_model(cfg, 0).eval()
    inp = _input(model)
    inp = ModelInput(
        **{k: (v.float() if v.is_floating_point() else v) for k, v in vars(inp).items()}
    )
    with torch.inference_mode():
        out = model(inp, STEPS)
        rel = F.one_hot(out.edge_logits.argmax(-1), cfg.edge_types).float()
        ref = _ref_rollout(model, inp, rel)
    scale = ref.abs().max()
    assert (out.predictions - ref).abs().max() <= 1e-5 * scale


@pytest.mark.parametrize("one_hot", [False, True])
def test_zero_state_messages_equal_full_messages(one_hot: bool) -> None:
    msg = EdgeMessages(7, 9, 3, skip_first=True, act="tanh", dropout=0.0).double()
    s, r = fully_connected(N)
    g = torch.Generator().manual_seed(2)
    logits = torch.randn(B, s.numel(), 3, generator=g, dtype=torch.float64)
    rel = F.one_hot(logits.argmax(-1), 3).double() if one_hot else logits.softmax(-1)
    groups = msg.groups(rel, s, r, N) if one_hot else None
    zero = torch.zeros(B * N, 7, dtype=torch.float64)
    full = msg.flat(zero, B, N, rel, s, r, groups)
    fast = msg.flat_zero(B, N, rel, r, groups)
    torch.testing.assert_close(fast, full, rtol=1e-12, atol=1e-12)
    assert fast.abs().sum() > 0


@pytest.mark.parametrize("name", ["nri-rnn", "nri-mlp"])
@pytest.mark.parametrize("training", [False, True])
def test_sparse_true_graph_matches_reference(name: str, training: bool) -> None:
    """Fewer message-carrying edges than nodes (the per-edge bias branch)."""
    model = _model(name, skip_first=True).train(training)
    inp = _input(model)
    edges = torch.zeros(B, N, N, dtype=torch.long)
    edges[0, 0, 1] = edges[0, 3, 2] = edges[1, 4, 0] = 1
    inp = ModelInput(**{**vars(inp), "edges": edges})
    s, r = fully_connected(N)
    rel = F.one_hot(edges_to_labels(edges, s, r), model.cfg.edge_types).double()
    with torch.set_grad_enabled(training):
        out = model(inp, STEPS, edge_source="true")
    with torch.no_grad():
        ref = _ref_rollout(model, inp, rel)
    torch.testing.assert_close(out.predictions.detach(), ref, rtol=1e-10, atol=1e-10)
