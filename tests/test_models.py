"""Models: interface, alignment of actions, equivariance, any-N, dropout, learning."""

import dataclasses
import json
import math

import pytest
import torch
from helpers import random_input, random_model

from smgraph.graph import edges_to_labels, fully_connected
from smgraph.losses import edge_cross_entropy
from smgraph.metrics import edge_accuracy, edge_f1
from smgraph.models import MODEL_NAMES, ModelConfig, ModelInput, build_model
from smgraph.models.nri import EdgeMessages, NRIModel

pytestmark = pytest.mark.usefixtures("one_thread")


SMALL = {"encoder_hidden": 32, "decoder_hidden": 32, "baseline_hidden": 32, "encoder_frames": 8}
LEARNED = [m for m in MODEL_NAMES if m != "last"]
WITH_DROPOUT = [m for m in LEARNED if m != "linear"]


def make_model(name: str, n_nodes: int = 5, seed: int = 0, **kw) -> torch.nn.Module:
    cfg = ModelConfig(name=name, n_nodes=n_nodes, n_dims=2, n_actions=3, **{**SMALL, **kw})
    if name == "lstm":
        cfg = dataclasses.replace(cfg, lstm_burn_in=6)
    # Residual models start as the last-position model (zero output layers); tests of
    # how predictions depend on the inputs need one that has moved away from it.
    return random_model(cfg, seed)


@pytest.mark.parametrize("name", ["linear", "mlp", "lstm"])
def test_an_untrained_residual_baseline_predicts_the_last_position(name):
    torch.manual_seed(0)
    cfg = ModelConfig(name=name, n_nodes=5, n_dims=2, n_actions=3, **SMALL)
    if name == "lstm":
        cfg = dataclasses.replace(cfg, lstm_burn_in=6)
    model = build_model(cfg).eval()
    inp = make_input(model, steps=3)
    last = inp.positions[:, :, model.burn_in - 1 : model.burn_in]
    assert torch.equal(model(inp, 3).predictions, last.expand(-1, -1, 3, -1))


def make_input(model, b: int = 2, n: int = 5, steps: int = 4, seed: int = 1) -> ModelInput:
    return random_input(model, b, n, steps, seed)


def replace(inp: ModelInput, **kw) -> ModelInput:
    return dataclasses.replace(inp, **kw)


# ---------------------------------------------------------------- config / interface


def test_config_round_trips_through_json():
    cfg = ModelConfig(name="nri-rnn", n_nodes=12, skip_first=True, edge_types=3)
    again = ModelConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"name": "gnn"}, "name must be one of"),
        ({"name": "mlp"}, "n_nodes is required"),
        ({"name": "nri-mlp", "dropout": 1.0}, r"dropout must be in \[0, 1\)"),
        ({"name": "nri-mlp", "tau": 0.0}, "tau must be > 0"),
        ({"name": "nri-mlp", "edge_types": 1, "skip_first": True}, "skip_first"),
        ({"name": "nri-mlp", "action_frames": 3}, "action_frames must be 1 or 2"),
        ({"name": "linear", "n_nodes": 4, "history": 6}, "history must be in"),
        ({"name": "nri-rnn", "burn_in": 0}, "burn_in must be an int >= 1"),
    ],
)
def test_config_rejects_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**kw)


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({"name": "last", "hidden": 3})


def test_build_model_type_error():
    with pytest.raises(TypeError, match="ModelConfig"):
        build_model({"name": "last"})


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_predicts_steps_frames(name):
    model = make_model(name).eval()
    inp = make_input(model)
    out = model(inp, 4)
    assert out.predictions.shape == (2, 5, 4, 2)
    assert torch.isfinite(out.predictions).all()
    assert model.name == name
    if name.startswith("nri"):
        assert out.edge_logits.shape == (2, 20, 2)
        assert torch.allclose(out.edge_prob.sum(-1), torch.ones(2, 20))
    else:
        assert out.edge_logits is None


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_future_frames_are_never_read(name):
    model = make_model(name).eval()
    inp = make_input(model)
    base = model(inp, 4).predictions
    pos = inp.positions.clone()
    pos[:, :, model.burn_in :] = 1e3
    assert torch.equal(model(replace(inp, positions=pos), 4).predictions, base)
    # a window holding only the burn-in frames works the same
    assert torch.equal(
        model(replace(inp, positions=inp.positions[:, :, : model.burn_in]), 4).predictions, base
    )


def test_last_position_repeats_last_observed_frame():
    model = make_model("last")
    inp = make_input(model)
    out = model(inp, 4).predictions
    expect = inp.positions[:, :, model.burn_in - 1 : model.burn_in].expand(-1, -1, 4, -1)
    assert torch.equal(out, expect)
    assert not model.trainable and not list(model.parameters())


def test_input_validation_messages():
    model = make_model("nri-mlp")
    inp = make_input(model)
    with pytest.raises(ValueError, match="actions must cover"):
        model(replace(inp, actions=inp.actions[:, :-1]), 4)
    with pytest.raises(ValueError, match="steps must be an int >= 1"):
        model(inp, 0)
    with pytest.raises(ValueError, match="edge_source must be one of"):
        model(inp, 4, edge_source="given")
    with pytest.raises(ValueError, match=r"needs inp\.edges"):
        model(replace(inp, edges=None), 4, edge_source="true")
    with pytest.raises(ValueError, match=r"needs inp\.context_positions"):
        model(replace(inp, context_positions=None), 4)
    with pytest.raises(ValueError, match="encoder_frames=8"):
        model(replace(inp, context_positions=inp.context_positions[:, :, :5]), 4)
    with pytest.raises(ValueError, match="n_dims=2"):
        model(replace(inp, positions=torch.zeros(2, 5, 9, 3)), 4)
    bad = inp.edges.clone()
    bad[0, 0, 1] = 2
    with pytest.raises(ValueError, match=r"labels must be in \[0, edge_types=2\)"):
        model(replace(inp, edges=bad), 4, edge_source="true")


def test_node_states_and_step_actions_by_hand():
    from smgraph.models.base import node_states, step_actions

    pos = torch.tensor([0.0, 1.0, 3.0]).view(1, 1, 3, 1)
    assert node_states(pos, False) is pos
    assert node_states(pos, True)[0, 0].tolist() == [[0.0, 0.0], [1.0, 1.0], [3.0, 2.0]]
    acts = torch.arange(6.0).view(1, 3, 2)  # frame t holds [2t, 2t+1]
    assert step_actions(acts, 1, 1).tolist() == [[4.0, 5.0]]
    assert step_actions(acts, 1, 2).tolist() == [[2.0, 3.0, 4.0, 5.0]]


# ---------------------------------------------------------------- action alignment


@pytest.mark.parametrize("name", LEARNED)
def test_prediction_of_frame_t_plus_1_reads_actions_of_frame_t_plus_1(name):
    """Changing actions[:, burn_in + j] changes prediction j and leaves 0..j-1 alone."""
    model = make_model(name).eval()
    inp = make_input(model, steps=5)
    base = model(inp, 5).predictions
    bi = model.burn_in
    for j in range(5):
        acts = inp.actions.clone()
        acts[:, bi + j] += 1.0
        out = model(replace(inp, actions=acts), 5).predictions
        assert torch.equal(out[:, :, :j], base[:, :, :j]), f"step {j} leaked into the past"
        assert not torch.allclose(out[:, :, j], base[:, :, j]), f"step {j} ignores its action"
    # actions after the last predicted frame are never read
    acts = inp.actions.clone()
    longer = torch.cat([acts, torch.randn(2, 3, acts.shape[-1])], dim=1)
    assert torch.equal(model(replace(inp, actions=longer), 5).predictions, base)


@pytest.mark.parametrize("name", ["nri-mlp", "linear", "mlp"])
def test_markov_models_ignore_the_action_of_the_last_observed_frame(name):
    """With action_frames=1 the first prediction (frame burn_in) reads actions[:, burn_in] only;
    the action of frame burn_in-1, which produced the observed state, is not re-used."""
    model = make_model(name).eval()
    inp = make_input(model)
    acts = inp.actions.clone()
    acts[:, : model.burn_in] += 5.0
    assert torch.equal(model(replace(inp, actions=acts), 4).predictions, model(inp, 4).predictions)


def test_action_frames_two_reads_the_previous_action_too():
    model = make_model("nri-mlp", action_frames=2).eval()
    inp = make_input(model)
    acts = inp.actions.clone()
    acts[:, model.burn_in - 1] += 1.0
    out = model(replace(inp, actions=acts), 4).predictions
    assert not torch.allclose(out[:, :, 0], model(inp, 4).predictions[:, :, 0])


def test_shifting_actions_one_frame_later_shifts_what_the_step_reads():
    """The first step (frame burn_in-1 -> burn_in) equals the decoder step computed by hand
    from the last observed state and actions[:, burn_in]; with the actions shifted one frame
    later it equals the hand-computed step with the original actions[:, burn_in - 1]."""
    model = make_model("nri-mlp", use_velocity=False).eval()
    inp = make_input(model, steps=1)
    bi = model.burn_in
    b, n = inp.positions.shape[:2]
    s, r = fully_connected(n)
    rel = torch.nn.functional.one_hot(edges_to_labels(inp.edges, s, r), 2).float()
    groups = model.decoder.messages.groups(rel, s, r, n)
    x = inp.positions[:, :, bi - 1].reshape(b * n, -1)

    def by_hand(action):  # action [B, F] -> predicted frame [B, N, D]
        u = torch.cat([x, action.repeat_interleave(n, dim=0)], dim=1)
        return (x + model.decoder.step(u, b, n, rel, s, r, groups)).view(b, n, -1)

    with torch.no_grad():
        first = model(inp, 1, edge_source="true").predictions[:, :, 0]
        later = torch.cat([inp.actions[:, :1], inp.actions[:, :-1]], dim=1)  # later[t] = a[t-1]
        shifted = model(replace(inp, actions=later), 1, edge_source="true").predictions[:, :, 0]
        assert torch.allclose(first, by_hand(inp.actions[:, bi]), atol=1e-6)
        assert torch.allclose(shifted, by_hand(inp.actions[:, bi - 1]), atol=1e-6)
        assert not torch.allclose(first, shifted)


# ---------------------------------------------------------------- graph properties


@pytest.mark.parametrize("name", ["nri-mlp", "nri-rnn"])
@pytest.mark.parametrize("use_velocity", [False, True])
def test_nri_is_permutation_equivariant(name, use_velocity):
    model = make_model(name, use_velocity=use_velocity).eval()
    inp = make_input(model)
    n = 5
    perm = torch.tensor([3, 0, 4, 1, 2])
    out = model(inp, 4)
    pinp = replace(
        inp,
        positions=inp.positions[:, perm],
        context_positions=inp.context_positions[:, perm],
        edges=inp.edges[:, perm][:, :, perm],
    )
    pout = model(pinp, 4)
    assert torch.allclose(pout.predictions, out.predictions[:, perm], atol=1e-5)
    s, r = fully_connected(n)
    # probability of edge (i, j) in the permuted graph = that of (perm[i], perm[j])
    full = torch.zeros(2, n, n, 2)
    full[:, s, r] = out.edge_prob
    assert torch.allclose(pout.edge_prob, full[:, perm][:, :, perm][:, s, r], atol=1e-5)
    tout = model(inp, 4, edge_source="true")
    ptout = model(pinp, 4, edge_source="true")
    assert torch.allclose(ptout.predictions, tout.predictions[:, perm], atol=1e-5)


@pytest.mark.parametrize("name", ["nri-mlp", "nri-rnn"])
def test_nri_takes_any_number_of_nodes(name):
    model = make_model(name, n_nodes=12)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    inp = make_input(model, n=12)
    for _ in range(3):
        out = model(inp, 4)
        loss = ((out.predictions - inp.positions[:, :, model.burn_in :]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    out9 = model(make_input(model, n=9), 4)
    assert out9.predictions.shape == (2, 9, 4, 2)
    assert out9.edge_prob.shape == (2, 72, 2)
    assert torch.isfinite(out9.predictions).all()


@pytest.mark.parametrize("name", ["linear", "mlp", "lstm"])
def test_fixed_size_baselines_reject_another_n(name):
    model = make_model(name, n_nodes=5)
    with pytest.raises(ValueError, match=r"built for n_nodes=5 and cannot take N=4"):
        model(make_input(model, n=4), 4)


def test_sparse_messages_equal_dense_messages_for_one_hot_edges():
    torch.manual_seed(0)
    s, r = fully_connected(6)
    for skip_first in (False, True):
        msg = EdgeMessages(7, 16, 3, skip_first, "tanh", 0.0)
        h = torch.randn(2, 6, 7)
        rel = torch.nn.functional.one_hot(torch.randint(0, 3, (2, 30)), 3).float()
        dense = msg(h, rel, s, r)
        sparse = msg(h, rel, s, r, msg.groups(rel, s, r, 6))
        assert torch.allclose(dense, sparse, atol=1e-5)


def test_skip_first_sends_nothing_along_no_edge():
    model = make_model("nri-mlp", skip_first=True).eval()
    inp = make_input(model)
    none = replace(inp, edges=torch.zeros_like(inp.edges))
    other = replace(inp, positions=inp.positions.clone())
    other.positions[:, 1:] += 3.0  # move every node but node 0
    a = model(none, 4, edge_source="true").predictions[:, 0]
    b = model(replace(other, edges=none.edges), 4, edge_source="true").predictions[:, 0]
    assert torch.equal(a, b)  # node 0 hears no one without edges


# ---------------------------------------------------------------- train / eval behaviour


@pytest.mark.parametrize("name", WITH_DROPOUT)
def test_dropout_is_off_in_eval_mode(name):
    model = make_model(name, dropout=0.5, lstm_layers=2)
    inp = make_input(model)
    model.eval()
    assert torch.equal(model(inp, 4).predictions, model(inp, 4).predictions)
    model.train()
    torch.manual_seed(3)
    a = model(inp, 4).predictions
    b = model(inp, 4).predictions
    assert not torch.allclose(a, b)


def test_edges_soft_in_training_hard_and_deterministic_in_eval():
    model = make_model("nri-mlp")
    inp = make_input(model)
    model.train()
    torch.manual_seed(0)
    a = model(inp, 4).predictions
    b = model(inp, 4).predictions
    assert not torch.allclose(a, b)  # fresh Gumbel noise per call
    model.eval()
    out = model(inp, 4)
    s, r = fully_connected(5)
    hard = replace(
        inp,
        edges=torch.zeros(2, 5, 5, dtype=torch.long).index_put_(
            (torch.arange(2)[:, None], s, r), out.edge_logits.argmax(-1)
        ),
    )
    # eval decodes with the one-hot argmax of the logits: same as feeding those edges
    assert torch.allclose(out.predictions, model(hard, 4, edge_source="true").predictions)


# ---------------------------------------------------------------- learning


def _driven_chain_data(b: int, n: int, length: int, seed: int):
    """Toy driven dynamics: node 0 follows action 0, node i+1 relaxes toward node i."""
    g = torch.Generator().manual_seed(seed)
    actions = torch.randn(b, length, 3, generator=g).cumsum(1) * 0.1
    pos = torch.zeros(b, n, length, 2)
    pos[:, :, 0] = torch.randn(b, n, 2, generator=g) * 0.1
    for t in range(1, length):
        pos[:, 0, t] = 0.5 * pos[:, 0, t - 1] + 0.5 * actions[:, t, :2]
        pos[:, 1:, t] = pos[:, 1:, t - 1] + 0.4 * (pos[:, :-1, t - 1] - pos[:, 1:, t - 1])
    edges = torch.zeros(b, n, n, dtype=torch.long)
    edges[:, torch.arange(n - 1), torch.arange(1, n)] = 1
    return pos, actions, edges


@pytest.mark.parametrize("name", ["nri-mlp", "nri-rnn", "mlp", "lstm"])
def test_model_overfits_a_tiny_dataset(name):
    model = make_model(name, n_nodes=4)
    steps = 4
    length = model.burn_in + steps
    pos, actions, edges = _driven_chain_data(8, 4, length, seed=0)
    inp = ModelInput(pos, actions, edges=edges)
    target = pos[:, :, model.burn_in :]
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    src = "true" if name.startswith("nri") else "inferred"

    def loss_now():
        return ((model(inp, steps, edge_source=src).predictions - target) ** 2).mean()

    with torch.no_grad():
        first = float(loss_now())
    for _ in range(200):
        loss = loss_now()
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = float(loss.detach())
    assert last < first / 10, f"{name}: {first:.3g} -> {last:.3g}"


def _lagged_chains(b: int, lc: int, lag: int, seed: int):
    """2 chains of 3 nodes; node i+1 repeats node i `lag` frames later. Node order shuffled."""
    g = torch.Generator().manual_seed(seed)
    total = lc + 2 * lag
    t = torch.arange(total, dtype=torch.float32)
    pos = torch.zeros(b, 6, lc, 2)
    edges = torch.zeros(b, 6, 6, dtype=torch.long)
    for i in range(b):
        for chain in range(2):
            w = 0.3 + 0.5 * torch.rand(3, 2, generator=g)
            ph = 2 * math.pi * torch.rand(3, 2, generator=g)
            head = (torch.sin(w[None] * t[:, None, None] + ph[None])).sum(1)  # [total, 2]
            for k in range(3):
                start = 2 * lag - k * lag
                pos[i, 3 * chain + k] = head[start : start + lc]
            edges[i, 3 * chain, 3 * chain + 1] = 1
            edges[i, 3 * chain + 1, 3 * chain + 2] = 1
        perm = torch.randperm(6, generator=g)
        pos[i] = pos[i, perm]
        edges[i] = edges[i][perm][:, perm]
    pos = pos + 0.01 * torch.randn(pos.shape, generator=g)
    actions = torch.randn(b, lc, 3, generator=g)
    return pos, actions, edges


def test_supervised_encoder_recovers_lagged_chain_edges():
    torch.manual_seed(0)
    lc = 12
    cfg = ModelConfig(
        name="nri-mlp",
        n_dims=2,
        n_actions=3,
        encoder_hidden=64,
        decoder_hidden=8,
        encoder_frames=lc,
    )
    model = NRIModel(cfg)
    pos, act, edges = _lagged_chains(384, lc, lag=2, seed=0)
    test_pos, test_act, test_edges = _lagged_chains(64, lc, lag=2, seed=1)
    s, r = fully_connected(6)
    labels = edges_to_labels(edges, s, r)
    opt = torch.optim.Adam(model.encoder.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        idx = torch.randint(0, 384, (32,), generator=g)
        loss = edge_cross_entropy(model.encode(pos[idx], act[idx]), labels[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = model.encode(test_pos, test_act).argmax(-1)
    true = edges_to_labels(test_edges, s, r)
    acc = edge_accuracy(pred, true, 2, relabel=False)
    f1 = edge_f1(pred, true, 2, relabel=False)
    assert acc > 0.95, f"accuracy {acc:.3f}"
    assert f1 > 0.8, f"F1 {f1:.3f}"


def test_bench_writes_a_report(tmp_path):
    from smgraph.bench import PAPER_TABLE_VII_MS, hand_edges, run_command

    out = tmp_path / "bench.json"
    report = run_command(["--json", str(out), "--repeats", "1", "--warmup", "0", "--steps", "2"])
    saved = json.loads(out.read_text())
    assert saved["results"] == report["results"]
    names = {r["model"] for r in saved["results"]}
    assert {"last", "linear", "mlp", "lstm", "nri-mlp", "nri-rnn"} <= names
    for r in saved["results"]:
        assert r["median_ms"] > 0 and r["cpu_median_ms"] >= 0
        if r["model"] in PAPER_TABLE_VII_MS:
            assert r["paper_over_ours"] == pytest.approx(r["paper_ms"] / r["median_ms"], rel=1e-2)
    edges = hand_edges(12, 4)[0]
    assert torch.equal(edges, edges.T) and int(edges.sum()) == 16  # 4 chains of 3, both ways


def test_unsupervised_nri_elbo_fits_a_tiny_dataset():
    """End-to-end ELBO (Gaussian NLL + KL to the uniform prior) through soft Gumbel edges."""
    from smgraph.losses import kl_categorical, nll_gaussian

    model = make_model("nri-mlp", n_nodes=4)
    steps, lc = 4, model.cfg.encoder_frames
    pos, actions, _ = _driven_chain_data(8, 4, lc + model.burn_in + steps, seed=0)
    inp = ModelInput(
        pos[:, :, lc:],
        actions[:, lc:],
        context_positions=pos[:, :, :lc],
        context_actions=actions[:, :lc],
    )
    target = inp.positions[:, :, model.burn_in :]
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    torch.manual_seed(0)
    nlls = []
    for _ in range(200):
        out = model(inp, steps)
        nll = nll_gaussian(out.predictions, target, variance=5e-5)
        loss = nll + kl_categorical(out.edge_prob, None, 4)
        opt.zero_grad()
        loss.backward()
        opt.step()
        nlls.append(float(nll.detach()))
    assert all(math.isfinite(v) for v in nlls)
    assert sum(nlls[-10:]) / 10 < nlls[0] / 10
