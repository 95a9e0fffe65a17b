"""NRIModel.for_inference: the fused fp32 rollout is the model's function; bf16 / int8 are close."""

import dataclasses

import pytest
import torch
from helpers import random_input, random_model

from smgraph.models import ModelConfig, ModelInput, build_model
from smgraph.models.nri import NRIModel
from smgraph.models.nri_inference import (
    PRECISIONS,
    bf16_supported,
    int8_full_range,
    packed_linear,
)

pytestmark = pytest.mark.usefixtures("one_thread")

SMALL = {"encoder_hidden": 16, "decoder_hidden": 24, "encoder_frames": 6}
B, N, STEPS = 2, 5, 4
# largest |fast - fp32 model| / max |fp32 model| over the predictions
TOLERANCE = {"fp32": 1e-5, "bf16": 2e-2, "int8": 3e-2}
# the int8 encoder's logits (8 small layers in a row): 3e-2 with 8-bit activations (VNNI);
# 7-bit ones (CPUs without VNNI, where fbgemm's int16 pair sums would saturate) have twice
# the step (measured 4.0e-2 and 6.4e-2 at the test sizes)
ENCODER_TOLERANCE = {**TOLERANCE, "int8": 3e-2 if int8_full_range() else 8e-2}
LOW = [
    pytest.param(
        "bf16", marks=pytest.mark.skipif(not bf16_supported(), reason="no oneDNN bf16 here")
    ),
    "int8",
]


def _random_batchnorm(model: NRIModel, seed: int = 0) -> NRIModel:
    """Draw the encoder's batch-norm statistics and affine weights (a trained model's are not
    the identity that a fresh model's are)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.encoder.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.5)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.weight.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.bias.copy_(torch.randn(m.num_features, generator=g) * 0.2)
    return model


def _model(**kw) -> NRIModel:
    cfg = ModelConfig(name="nri-rnn", n_nodes=N, n_dims=2, n_actions=3, **{**SMALL, **kw})
    model = random_model(cfg, 0).eval()  # the decoder's zero output layer drawn too
    assert isinstance(model, NRIModel)
    return _random_batchnorm(model)


def _input(model: NRIModel, seed: int = 1) -> ModelInput:
    return random_input(model, B, N, STEPS, seed)


def _fast(model: NRIModel, precision: str):
    return model.for_inference(precision)


def _permuted(inp: ModelInput, perm: torch.Tensor) -> ModelInput:
    """``inp`` with its nodes relabelled: new node i is old node perm[i]."""
    return ModelInput(
        positions=inp.positions[:, perm],
        actions=inp.actions,
        context_positions=inp.context_positions[:, perm],
        context_actions=inp.context_actions,
        edges=inp.edges[:, perm][:, :, perm],
    )


def _rel_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


CONFIGS = [
    {},
    {"skip_first": True, "edge_types": 3},
    {"use_velocity": True, "action_frames": 2},
]


@pytest.mark.parametrize("kw", CONFIGS)
@pytest.mark.parametrize("edge_source", ["inferred", "true"])
def test_fp32_rollout_equals_the_model(kw, edge_source):
    model = _model(**kw)
    inp = _input(model)
    with torch.inference_mode():
        ref = model(inp, STEPS, edge_source=edge_source)
    out = _fast(model, "fp32")(inp, STEPS, edge_source)
    assert out.predictions.shape == (B, N, STEPS, 2)
    assert _rel_diff(out.predictions, ref.predictions) < TOLERANCE["fp32"]
    # batch norm folded into the layers: the same logits to float rounding, the same graph
    assert _rel_diff(out.edge_logits, ref.edge_logits) < TOLERANCE["fp32"]
    assert torch.equal(out.edge_logits.argmax(-1), ref.edge_logits.argmax(-1))
    assert _rel_diff(out.edge_prob, ref.edge_prob) < TOLERANCE["fp32"]


@pytest.mark.parametrize("precision", LOW)
@pytest.mark.parametrize("kw", CONFIGS[:2])
def test_low_precision_rollout_is_close_to_fp32(precision, kw):
    model = _model(**kw)
    inp = _input(model)
    with torch.inference_mode():
        ref = model(inp, STEPS).predictions
    out = _fast(model, precision)(inp, STEPS).predictions
    assert out.dtype == torch.float32
    diff = _rel_diff(out, ref)
    assert 0 < diff < TOLERANCE[precision], diff  # rounded, but close


@pytest.mark.parametrize("precision", ["fp32", *LOW])
def test_fast_rollout_is_permutation_equivariant(precision):
    model = _model()
    fast = _fast(model, precision)
    inp = _input(model)
    perm = torch.tensor([3, 0, 4, 1, 2])
    permuted = _permuted(inp, perm)
    for source in ("inferred", "true"):
        a = fast(inp, STEPS, source).predictions[:, perm]
        b = fast(permuted, STEPS, source).predictions
        assert _rel_diff(b, a) < 1e-5


@pytest.mark.parametrize("precision", LOW)
@pytest.mark.parametrize("batchnorm", [True, False])
def test_low_precision_encoder_is_close_to_fp32(precision, batchnorm):
    model = _model(encoder_batchnorm=batchnorm)
    inp = _input(model)
    with torch.inference_mode():
        ref = model.encode(inp.context_positions, inp.context_actions)
    fast = model.for_inference("fp32", encoder_precision=precision)
    logits = fast(inp, STEPS).edge_logits
    exact = _fast(model, "fp32")(inp, STEPS).edge_logits
    assert _rel_diff(exact, ref) < TOLERANCE["fp32"]
    assert 0 < _rel_diff(logits, ref) < ENCODER_TOLERANCE[precision]
    # given edges: the encoder's precision does not touch the rollout
    a = fast(inp, STEPS, "true").predictions
    b = _fast(model, "fp32")(inp, STEPS, "true").predictions
    assert torch.equal(a, b)


def test_snapshot_and_default_behaviour_unchanged():
    model = _model()
    inp = _input(model)
    with torch.inference_mode():
        before = model(inp, STEPS).predictions
    fast = _fast(model, "fp32")
    with torch.no_grad():
        for p in model.parameters():  # encoder and decoder
            p.mul_(1.5)
    model.train()
    with torch.inference_mode():
        after = model.eval()(inp, STEPS).predictions
    assert _rel_diff(fast(inp, STEPS).predictions, before) < 1e-5  # the old weights
    assert _rel_diff(after, before) > 1e-3
    assert model.decoder.messages.w1.dtype == torch.float32


def test_for_inference_errors():
    with pytest.raises(ValueError, match="precision must be one of"):
        _model().for_inference("fp16")
    with pytest.raises(ValueError, match="encoder_precision must be one of"):
        _model().for_inference("int8", encoder_precision="int4")
    torch.manual_seed(0)
    mlp = build_model(ModelConfig(name="nri-mlp", n_dims=2, n_actions=3, **SMALL))
    with pytest.raises(ValueError, match="needs an 'nri-rnn' model"):
        mlp.for_inference()
    with pytest.raises(ValueError, match="hard_eval=True"):
        _model(hard_eval=False).for_inference()
    model = _model()
    inp = _input(model)
    fast = _fast(model, "fp32")
    with pytest.raises(ValueError, match="steps must be an int"):
        fast(inp, 0)
    no_context = ModelInput(inp.positions, inp.actions, edges=inp.edges)
    with pytest.raises(ValueError, match=r"needs inp\.context_positions"):
        fast(no_context, STEPS)
    assert torch.isfinite(fast(no_context, STEPS, "true").predictions).all()
    with pytest.raises(TypeError, match="float32 positions and actions"):
        fast(ModelInput(inp.positions.double(), inp.actions.double(), edges=inp.edges), 2, "true")
    with pytest.raises(ValueError, match="act must be one of"):
        packed_linear(torch.ones(2, 2), None, "fp32", act="gelu")
    with pytest.raises(ValueError, match="precision must be one of"):
        packed_linear(torch.ones(2, 2), None, "fp64")


@pytest.mark.parametrize("precision", PRECISIONS)
def test_packed_linear_matches_addmm(precision):
    """Each precision's linear module against act(x W + b), for every activation (each is
    1-Lipschitz: bounded by the pre-activation's scale); a snapshot of the weights, the same
    output with and without inference mode."""
    if precision == "bf16" and not bf16_supported():
        pytest.skip("no oneDNN bf16 here")
    g = torch.Generator().manual_seed(0)
    w, b, x = (torch.randn(*s, generator=g) for s in ((40, 24), (24,), (7, 40)))
    acts = {"none": lambda y: y, "relu": torch.relu, "tanh": torch.tanh}
    for act, f in acts.items():
        lin = packed_linear(w, b, precision, act=act)
        with torch.inference_mode():
            y = lin(x).float()
        with torch.no_grad():
            y_grad_mode = lin(x).float()
        pre = x @ w + b
        assert y.shape == (7, 24)
        assert float((y - f(pre)).abs().max() / pre.abs().max()) < TOLERANCE[precision], act
        assert torch.equal(y, y_grad_mode)
    w_before = w.clone()
    lin = packed_linear(w, b, precision)
    w.mul_(2.0)  # the module holds its own copy
    with torch.inference_mode():
        assert _rel_diff(lin(x).float(), x @ w_before + b) < TOLERANCE[precision]


def test_int8_linear_does_not_saturate():
    """Large positive activations against full-scale weights: where the CPU lacks VNNI, 8-bit
    activations would overflow fbgemm's int16 pair sums (measured 17% off); 7 bits do not."""
    g = torch.Generator().manual_seed(0)
    w = torch.randn(256, 400, generator=g)
    x = torch.randn(132, 256, generator=g) * 3 + 1
    lin = packed_linear(w, None, "int8")
    with torch.inference_mode():
        assert _rel_diff(lin(x), x @ w) < 2e-2


@pytest.fixture(scope="module")
def default_size():
    """The benchmark's nri-rnn (H = 400, 12 nodes, 10 steps) with drawn batch norms, and per
    edge source its input and the model's predictions."""
    from smgraph.bench import BenchConfig, bench_input

    model = _random_batchnorm(random_model(ModelConfig(name="nri-rnn", n_nodes=12), 0).eval())
    cases = {}
    for source in ("inferred", "true"):
        inp = bench_input(model, model.cfg, source, BenchConfig())
        with torch.inference_mode():
            cases[source] = (inp, model(inp, 10, edge_source=source).predictions)
    return model, cases


def test_default_size_fp32_rollout_equals_the_model_to_1e5(default_size):
    model, cases = default_size
    for source, (inp, ref) in cases.items():
        out = _fast(model, "fp32")(inp, 10, source)
        assert _rel_diff(out.predictions, ref) < 1e-5
        if source == "inferred":
            with torch.inference_mode():
                ref_logits = model.encode(inp.context_positions, inp.context_actions)
            assert _rel_diff(out.edge_logits, ref_logits) < 1e-5


def test_bench_inference_section(tmp_path):
    import json

    from smgraph.bench import run_command, synthetic_hand_windows

    out = tmp_path / "bench.json"
    args = ["--json", str(out), "--repeats", "1", "--warmup", "0", "--steps", "2"]
    inference_args = ["--inference", "--trained-steps", "2", "--profile", "--batch-sizes", "1,2"]
    report = run_command([*args, "--nodes", "8", *inference_args])
    inference = json.loads(out.read_text())["inference"]
    assert inference == report["inference"]
    plain = {r["model"]: r for r in report["results"]}
    assert plain["nri-rnn for_inference int8 encoder int8"]["cpu_median_ms"] > 0
    assert plain["nri-rnn decoder-only for_inference int8"]["edge_source"] == "true"
    variants = {(r["model"], r["variant"]) for r in inference["results"]}
    precisions = [f"for_inference {p}" for p in PRECISIONS if p != "bf16" or bf16_supported()]
    assert ("nri-rnn decoder-only", "for_inference int8") in variants
    assert ("nri-rnn", "for_inference int8 encoder int8") in variants
    assert ("nri-rnn decoder-only", "for_inference native") in variants
    assert plain["nri-rnn for_inference native"]["cpu_median_ms"] > 0
    assert report["machine"]["native_int8_path"] in ("amx", "avx512-vnni", "portable")
    for r in inference["results"]:
        assert r["cpu_median_ms"] > 0 and r["cpu_ratio_vs_fp32"] > 0
        assert ("edge_agreement" in r) == (r["edge_source"] == "inferred")
        precision = r["variant"].split()[1] if r["variant"] != "model fp32" else "fp32"
        precision = "int8" if precision == "native" else precision  # int8 products
        if precision == "fp32":
            assert r["max_rel_diff"] < 1e-5 and r.get("edge_agreement", 1.0) == 1.0
        else:
            assert 0 < r["max_rel_diff"] < TOLERANCE[precision]
            assert r.get("edge_agreement", 1.0) > 0.9
    batched = {(r["batch"], r["variant"]): r for r in inference["batched_decoder_only"]}
    variants = ("model fp32", *precisions, "for_inference native")
    assert set(batched) == {(b, v) for b in (1, 2) for v in variants}
    r = batched[2, "for_inference int8"]
    assert r["cpu_ms_per_rollout"] == pytest.approx(r["cpu_median_ms"] / 2, rel=1e-3)
    prof = inference["profile_decoder_only"]["for_inference fp32"]
    assert prof["self_cpu_ms_per_call"] > 0 and prof["ops"][0]["calls"] > 0
    # 6 steps (4 warm-up + 2): 2 edge types x 5 steps, 6 gates, 6 fused / head, 2 outputs
    for r in inference["products_floor"]:
        assert r["products_per_rollout"] == 24
        assert 0 < r["products_only_cpu_median_ms"] and 0 < r["decoder_only_cpu_median_ms"]
    prof = inference["profile_end_to_end"]["for_inference int8 encoder int8"]
    assert prof["self_cpu_ms_per_call"] > 0 and len(prof["ops"]) > 15
    assert inference["profile_end_to_end"]["for_inference native"]["self_cpu_ms_per_call"] > 0
    trained = inference["trained"]
    assert trained["train_steps"] == 2 and len(trained["train_mse_first_last"]) == 2
    assert trained["true"]["for_inference int8"]["rmse_to_target"] > 0
    pos, actions, edges = synthetic_hand_windows(3, 8, 4, 20, seed=0)
    assert pos.shape == (3, 8, 20, 3) and actions.shape == (3, 20, 4)
    assert int(edges[0].sum()) == 8 and (pos[:, :, 1:] - pos[:, :, :-1]).abs().max() < 1


# ----------------------------------------------------------------- native backend
NATIVE_TOLERANCE = 3e-2  # int8 products, as the int8 precision


def _native(model: NRIModel, encoder_precision: str = "fp32"):
    return model.for_inference("int8", encoder_precision=encoder_precision, backend="native")


@pytest.mark.parametrize("kw", CONFIGS)
@pytest.mark.parametrize("edge_source", ["inferred", "true"])
def test_native_rollout_is_close_to_the_model(kw, edge_source):
    model = _model(**kw)
    inp = _input(model)
    with torch.inference_mode():
        ref = model(inp, STEPS, edge_source=edge_source)
    out = _native(model)(inp, STEPS, edge_source)
    assert out.predictions.shape == (B, N, STEPS, 2) and out.predictions.dtype == torch.float32
    assert 0 < _rel_diff(out.predictions, ref.predictions) < NATIVE_TOLERANCE
    # the encoder is the fp32 one: the same graph as the model's
    assert torch.equal(out.edge_logits.argmax(-1), ref.edge_logits.argmax(-1))
    torch_int8 = _fast(model, "int8")(inp, STEPS, edge_source).predictions
    assert _rel_diff(out.predictions, torch_int8) < NATIVE_TOLERANCE


def test_native_rollout_at_the_default_size(default_size):
    """H = 400, 12 nodes, 10 steps: the shapes the benchmark times (AMX tiles filled)."""
    model, cases = default_size
    for source, (inp, ref) in cases.items():
        out = _native(model)(inp, 10, source).predictions
        assert 0 < _rel_diff(out, ref) < 1e-2


def test_native_rollout_is_permutation_equivariant_and_repeatable():
    model = _model(use_velocity=True)
    fast, again = _native(model), _native(model)
    inp = _input(model)
    perm = torch.tensor([3, 0, 4, 1, 2])
    permuted = _permuted(inp, perm)
    for source in ("inferred", "true"):
        a = fast(inp, STEPS, source).predictions
        assert torch.equal(a, again(inp, STEPS, source).predictions)
        b = fast(permuted, STEPS, source).predictions
        assert _rel_diff(b, a[:, perm]) < 1e-5  # the sums at the receivers in another order


def test_native_rollout_splits_batches_over_threads_bit_for_bit():
    model = _model(use_velocity=True)
    fast = _native(model)
    inp = random_input(model, 5, N, STEPS, seed=3)  # 5 graphs: groups of 2 and 3 on 2 threads
    before = torch.get_num_threads()
    try:
        outs = []
        for threads in (1, 2, 4):
            torch.set_num_threads(threads)
            outs.append(fast(inp, STEPS, "inferred").predictions)
    finally:
        torch.set_num_threads(before)
    assert torch.equal(outs[0], outs[1]) and torch.equal(outs[0], outs[2])
    # and each graph alone gives its rows of the batch (up to the action product's rounding)
    fields = (getattr(inp, f.name) for f in dataclasses.fields(inp))
    one = ModelInput(*(None if v is None else v[3:4] for v in fields))
    assert _rel_diff(fast(one, STEPS, "inferred").predictions[0], outs[0][3]) < 1e-5


def test_native_rollout_errors():
    from smgraph import _native as native

    model = _model()
    with pytest.raises(ValueError, match="backend must be one of"):
        model.for_inference("int8", backend="cuda")
    with pytest.raises(ValueError, match="pass precision='int8'"):
        model.for_inference("fp32", backend="native")
    inp = _input(model)
    fast = _native(model)
    nan = ModelInput(inp.positions.clone(), inp.actions, edges=inp.edges)
    nan.positions[0, 1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="needs finite positions and actions"):
        fast(nan, STEPS, "true")
    broken = _model()
    with torch.no_grad():
        broken.decoder.hidden_gates.weight[0, 0] = float("inf")
    with pytest.raises(ValueError, match=r"non-finite weights in .*hidden_gates\.weight"):
        _native(broken)
    h, d = 8, 2
    w = {
        "fused_w": torch.zeros(h, 5 * h),
        "fused_b": torch.zeros(5 * h),
        "second_w": torch.zeros(2, h, h),
        "second_b": torch.zeros(2, h),
        "gates_w": torch.zeros(h, 3 * h),
        "fc2_w": torch.zeros(h, h),
        "fc2_b": torch.zeros(h),
        "fc3_w": torch.zeros(h, d),
        "fc3_b": torch.zeros(d),
        "w_state": torch.zeros(d, 3 * h),
    }
    arrays = {k: v.numpy() for k, v in w.items()}
    with pytest.raises(ValueError, match=r"fused_w must be \[H, \(2t \+ 1\) H\]"):
        bad = {**arrays, "fused_w": torch.zeros(h, 4 * h).numpy()}
        native.Int8GruRollout(**bad, velocity=False)
    with pytest.raises(ValueError, match="w_state has 48 elements, expected 96"):
        native.Int8GruRollout(**arrays, velocity=True)  # velocities: S = 2 D
    with pytest.raises(TypeError, match="gates_w must be a float32 array"):
        bad = {**arrays, "gates_w": w["gates_w"].double().numpy()}
        native.Int8GruRollout(**bad, velocity=False)
    roll = native.Int8GruRollout(**arrays, velocity=False)
    assert (roll.hid, roll.types, roll.dims) == (h, 2, d)
    frames, gi, agg0 = (torch.zeros(*s).numpy() for s in ((2, 3, d), (3, 1, 3 * h), (3, h)))
    send, recv = torch.tensor([0, 1, 2]).numpy(), torch.tensor([1, 2, 0]).numpy()
    out = roll.run(frames, gi, agg0, send, recv, [0, 1, 3], 3, 2)
    assert out.shape == (3, 2, d)
    with pytest.raises(ValueError, match=r"recv\[1\] = 3 is out of range \(must be below 3\)"):
        roll.run(frames, gi, agg0, send, torch.tensor([1, 3, 0]).numpy(), [0, 1, 3], 3, 2)
    with pytest.raises(ValueError, match="starts: must be 3 non-decreasing offsets"):
        roll.run(frames, gi, agg0, send, recv, [0, 2, 1], 3, 2)
    with pytest.raises(ValueError, match="gi_act has 48 elements, expected 72"):
        roll.run(frames, gi[:2], agg0, send, recv, [0, 1, 3], 3, 2)
    with pytest.raises(ValueError, match="nodes dividing 3 node rows"):
        roll.run(frames, gi, agg0, send, recv, [0, 1, 3], 2, 2)


_PATH_SCRIPT = """
import sys, warnings
import numpy as np, torch
sys.path.insert(0, {tests!r})
from test_nri_inference import _input, _model
from smgraph import _native
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    model = _model(use_velocity=True)
    fast = model.for_inference("int8", backend="native")
np.save({out!r}, fast(_input(model), 4, "true").predictions.numpy())
print(_native.int8_path(), any("portable loop" in str(w.message) for w in caught))
"""


@pytest.mark.parametrize("path", ["avx512-vnni", "portable"])
def test_every_int8_path_gives_the_same_rollout(tmp_path, path):
    """SMGRAPH_INT8_PATH selects a slower path; the integers, so the predictions, are equal."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import numpy as np
    from smgraph._native import int8_path

    here = int8_path()
    model = _model(use_velocity=True)
    ref = _native(model)(_input(model), 4, "true").predictions.numpy()
    out = tmp_path / "preds.npy"
    script = _PATH_SCRIPT.format(tests=str(Path(__file__).parent), out=str(out))
    env = {**os.environ, "SMGRAPH_INT8_PATH": path}
    res = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
    )
    got_path, warned = res.stdout.split()
    order = ["amx", "avx512-vnni", "portable"]
    assert got_path == order[max(order.index(here), order.index(path))]
    assert warned == str(got_path == "portable")
    np.testing.assert_array_equal(np.load(out), ref)
