"""WindowLoader: coverage, resumability, seeding, permutations, context, bad input."""

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from smgraph import _native
from smgraph.loader import Batch, WindowLoader


def make_data(s=5, t=30, n=6, d=3, f=2, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.standard_normal((s, t, n, d)).astype(np.float32)
    act = rng.standard_normal((s, t, f)).astype(np.float32)
    edges = rng.integers(0, 3, (s, n, n), dtype=np.uint8)
    finger = np.tile(np.arange(n) // 3, (s, 1)).astype(np.int64)
    phalanx = np.tile(np.arange(n) % 3, (s, 1)).astype(np.int8)
    return pos, act, edges, {"node_finger": finger, "node_phalanx": phalanx}


def batches_equal(a: Batch, b: Batch) -> bool:
    pairs = [
        (a.positions, b.positions),
        (a.actions, b.actions),
        (a.sample, b.sample),
        (a.start, b.start),
    ]
    for x, y in [(a.permutation, b.permutation), (a.edges, b.edges)]:
        if (x is None) != (y is None):
            return False
        if x is not None:
            pairs.append((x, y))
    pairs += [(a.node_meta[k], b.node_meta[k]) for k in a.node_meta]
    return all(torch.equal(x, y) for x, y in pairs)


@given(
    s=st.integers(1, 4),
    t=st.integers(1, 25),
    data=st.data(),
    batch_size=st.integers(1, 9),
    stride=st.integers(1, 4),
    shuffle=st.booleans(),
    drop_last=st.booleans(),
    seed=st.integers(0, 2**64 - 1),
)
@settings(max_examples=40, deadline=None)
def test_each_window_exactly_once(s, t, data, batch_size, stride, shuffle, drop_last, seed):
    window = data.draw(st.integers(1, t))
    start_max = data.draw(st.integers(0, t - window))
    start_min = data.draw(st.integers(0, start_max))
    pos, act, _, _ = make_data(s, t, n=3, d=2, f=1)
    loader = WindowLoader(
        pos,
        act,
        window,
        batch_size,
        start_min,
        start_max,
        stride,
        shuffle=shuffle,
        drop_last=drop_last,
        seed=seed,
    )
    want = {(i, st_) for i in range(s) for st_ in range(start_min, start_max + 1, stride)}
    assert loader.num_windows == len(want)
    seen = []
    batches = list(loader.epoch(3))
    assert len(batches) == len(loader)
    for batch in batches:
        if drop_last:
            assert len(batch) == batch_size
        seen += list(zip(batch.sample.tolist(), batch.start.tolist(), strict=True))
        # Each item holds its window.
        for k, (i, st_) in enumerate(zip(batch.sample.tolist(), batch.start.tolist(), strict=True)):
            want_pos = torch.from_numpy(pos[i, st_ : st_ + window]).permute(1, 0, 2)
            assert torch.equal(batch.positions[k], want_pos)
            assert torch.equal(batch.actions[k], torch.from_numpy(act[i, st_ : st_ + window]))
    assert len(seen) == len(set(seen))
    if drop_last:
        assert set(seen) <= want and len(want) - len(seen) < batch_size
    else:
        assert set(seen) == want


def test_batch_layout_and_dtypes():
    pos, act, edges, meta = make_data()
    loader = WindowLoader(pos, act, 7, batch_size=4, edges=edges, node_meta=meta, context=(0, 10))
    batch = next(iter(loader))
    assert batch.positions.shape == (4, 6, 7, 3) and batch.positions.dtype == torch.float32
    assert batch.actions.shape == (4, 7, 2) and batch.actions.dtype == torch.float32
    assert batch.context_positions.shape == (4, 6, 10, 3)
    assert batch.context_actions.shape == (4, 10, 2)
    assert batch.edges.shape == (4, 6, 6) and batch.edges.dtype == torch.uint8
    assert batch.node_meta["node_finger"].dtype == torch.int64
    assert batch.node_meta["node_phalanx"].dtype == torch.int8
    assert batch.sample.dtype == torch.int64 and batch.start.dtype == torch.int64
    assert batch.permutation is None
    assert batch.positions.is_contiguous() and batch.actions.is_contiguous()


@pytest.mark.parametrize("permute_nodes", [False, True])
def test_resume_mid_epoch_equals_tail(permute_nodes):
    pos, act, edges, meta = make_data()
    loader = WindowLoader(
        pos,
        act,
        5,
        batch_size=7,
        edges=edges,
        node_meta=meta,
        permute_nodes=permute_nodes,
        context=(2, 4),
        seed=11,
    )
    full = list(loader.epoch(2))
    for k in (0, 1, len(full) - 1, len(full)):
        tail = list(loader.epoch(2, start_batch=k))
        assert len(tail) == len(full) - k
        assert all(batches_equal(a, b) for a, b in zip(full[k:], tail, strict=True))
        for a, b in zip(full[k:], tail, strict=True):
            assert torch.equal(a.context_positions, b.context_positions)


def test_iter_is_epoch_zero_and_seeding():
    pos, act, _, _ = make_data()
    a = WindowLoader(pos, act, 5, batch_size=8, seed=3, permute_nodes=True)
    b = WindowLoader(pos, act, 5, batch_size=8, seed=3, permute_nodes=True)
    c = WindowLoader(pos, act, 5, batch_size=8, seed=4, permute_nodes=True)
    e0 = list(a)
    assert all(batches_equal(x, y) for x, y in zip(e0, b.epoch(0), strict=True))
    assert not batches_equal(e0[0], next(iter(c)))
    assert not batches_equal(e0[0], next(a.epoch(1)))
    np.testing.assert_array_equal(a.order(5), b.order(5))


def test_no_shuffle_is_in_order():
    pos, act, _, _ = make_data(s=2, t=10)
    loader = WindowLoader(pos, act, 4, batch_size=5, shuffle=False)
    seen = [(int(s), int(t)) for b in loader for s, t in zip(b.sample, b.start, strict=True)]
    assert seen == [(s, t) for s in range(2) for t in range(7)]


def test_permuted_batches_relabel_positions_edges_and_meta_together():
    pos, act, edges, meta = make_data(n=9)
    plain = WindowLoader(pos, act, 6, batch_size=16, edges=edges, node_meta=meta, seed=5)
    perm = WindowLoader(
        pos, act, 6, batch_size=16, edges=edges, node_meta=meta, seed=5, permute_nodes=True
    )
    for a, b in zip(plain.epoch(1), perm.epoch(1), strict=True):
        assert torch.equal(a.sample, b.sample) and torch.equal(a.start, b.start)
        p = b.permutation
        assert p.shape == (len(a), 9) and p.dtype == torch.int64
        assert torch.equal(p.sort(dim=1).values, torch.arange(9).expand(len(a), 9))
        for k in range(len(a)):
            assert torch.equal(b.positions[k], a.positions[k][p[k]])
            assert torch.equal(b.edges[k], a.edges[k][p[k]][:, p[k]])
            for name in meta:
                assert torch.equal(b.node_meta[name][k], a.node_meta[name][k][p[k]])
    # Permutations differ between items, batches and epochs.
    b0, b1 = next(perm.epoch(0)), next(perm.epoch(1))
    assert len({tuple(r) for r in b0.permutation.tolist()}) > 1
    assert not torch.equal(b0.permutation, b1.permutation)
    first, second = list(perm.epoch(0))[:2]
    assert not torch.equal(first.permutation, second.permutation)
    # ... and are those of the epoch's rows: batch k holds rows k*B, ...
    want = _native.node_permutations(16, 9, 5, 0, first_row=16)
    np.testing.assert_array_equal(second.permutation.numpy(), want)


def test_context_is_the_fixed_window_with_the_same_permutation():
    pos, act, _, _ = make_data(t=60)
    loader = WindowLoader(
        pos, act, 15, batch_size=6, start_min=45, context=(0, 50), permute_nodes=True
    )
    for batch in loader:
        assert torch.all(batch.start >= 45)
        for k in range(len(batch)):
            s, p = int(batch.sample[k]), batch.permutation[k]
            want = torch.from_numpy(pos[s, :50]).permute(1, 0, 2)[p]
            assert torch.equal(batch.context_positions[k], want)
            assert torch.equal(batch.context_actions[k], torch.from_numpy(act[s, :50]))


def test_kept_batches_are_not_overwritten():
    pos, act, _, _ = make_data()
    loader = WindowLoader(pos, act, 5, batch_size=4)
    batches = list(loader)
    first = batches[0].positions.clone()
    assert torch.equal(batches[0].positions, first)
    assert batches[0].positions.data_ptr() != batches[1].positions.data_ptr()


def test_batch_to_moves_every_tensor():
    pos, act, edges, meta = make_data()
    b = next(iter(WindowLoader(pos, act, 5, edges=edges, node_meta=meta, permute_nodes=True)))
    moved = b.to("cpu")
    assert batches_equal(b, moved)


def test_empty_dataset():
    pos, act, _, _ = make_data(s=0)
    loader = WindowLoader(pos, act, 5)
    assert len(loader) == 0 and list(loader) == []


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"positions": "x"}, TypeError, r"positions must be a numpy\.ndarray"),
        ({"positions": np.zeros((2, 10, 3, 3))}, TypeError, "positions must have dtype float32"),
        ({"actions": np.zeros((2, 10, 2), np.int32)}, TypeError, "actions must have dtype float32"),
        ({"positions": np.zeros((2, 10, 3), np.float32)}, ValueError, "positions must have shape"),
        ({"positions": np.zeros((2, 10, 3, 6), np.float32)[..., ::2]}, ValueError, "C-contiguous"),
        ({"actions": np.zeros((3, 10, 2), np.float32)}, ValueError, "must agree on S and T"),
        ({"window": 0}, ValueError, r"window must be in 1\.\.=10"),
        ({"window": 11}, ValueError, r"window must be in 1\.\.=10"),
        ({"window": 2.0}, TypeError, "window must be an int"),
        ({"batch_size": 0}, ValueError, "batch_size must be >= 1"),
        ({"stride": 0}, ValueError, "stride must be >= 1"),
        ({"start_min": 9}, ValueError, r"start_min must be in 0\.\.=6"),
        ({"start_min": 3, "start_max": 2}, ValueError, r"start_max must be in 3\.\.=6"),
        ({"start_max": 7}, ValueError, r"start_max must be in 0\.\.=6"),
        ({"seed": -1}, ValueError, "seed must be in"),
        ({"seed": 2**64}, ValueError, "seed must be in"),
        ({"context": (5, 6)}, ValueError, r"context start must be in 0\.\.=4"),
        ({"context": (0, 0)}, ValueError, "context length must be in"),
        ({"context": 5}, TypeError, "context must be a"),
        ({"edges": np.zeros((2, 3, 3), np.int64)}, TypeError, "edges must have dtype uint8"),
        ({"edges": np.zeros((2, 3, 4), np.uint8)}, ValueError, "edges must have shape"),
        ({"node_meta": {"f": np.zeros((2, 4))}}, ValueError, r"node_meta\['f'\] must have shape"),
        ({"node_meta": {"f": np.zeros((2, 3), object)}}, TypeError, "bool, integer or float"),
        ({"node_meta": {"f": [[0, 1, 2]] * 2}}, TypeError, r"numpy\.ndarray"),
        ({"permute_nodes": 1}, TypeError, "permute_nodes must be a bool"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    args = {
        "positions": np.zeros((2, 10, 3, 3), np.float32),
        "actions": np.zeros((2, 10, 2), np.float32),
        "window": 4,
    }
    args.update(kwargs)
    with pytest.raises(error, match=match):
        WindowLoader(**args)


def test_bad_epoch_arguments():
    pos, act, _, _ = make_data()
    loader = WindowLoader(pos, act, 5, batch_size=8)
    with pytest.raises(ValueError, match="epoch must be"):
        loader.epoch(-1)
    with pytest.raises(ValueError, match=rf"start_batch must be in 0\.\.={len(loader)}"):
        loader.epoch(0, start_batch=len(loader) + 1)


def test_loader_bench_runs_and_reports(tmp_path):
    from smgraph import loader_bench

    out = tmp_path / "bench.json"
    loader_bench.main(
        ["--json", str(out), "--samples", "6", "--batch-sizes", "4", "16", "--repeats", "1"]
    )
    report = json.loads(out.read_text())
    methods = {(r["method"], r["batch_size"], r["permute_nodes"]) for r in report["results"]}
    assert ("dataloader", 16, False) in methods and ("native", 4, True) in methods
    windows = 6 * (100 - 15 + 1)
    for r in report["results"]:
        assert r["batches"] == -(-windows // r["batch_size"]) and r["batches_per_s"] > 0
    assert set(report["ratios"]) == {"B=4", "B=4,permuted", "B=16", "B=16,permuted"}


def test_criterion_results_are_folded_in(tmp_path):
    from smgraph.loader_bench import criterion_results

    for name, ns in (("memcpy", 100.0), ("plain", 250.0)):
        d = tmp_path / "gather" / name / "32" / "new"
        d.mkdir(parents=True)
        meta = {"full_id": f"gather/{name}/32", "throughput": {"Bytes": 1000}}
        (d / "benchmark.json").write_text(json.dumps(meta))
        (d / "estimates.json").write_text(
            json.dumps({"mean": {"point_estimate": 2 * ns}, "median": {"point_estimate": ns}})
        )
    got = criterion_results(tmp_path)
    assert got["benchmarks"]["gather/memcpy/32"]["bytes_per_s"] == pytest.approx(1e10)
    assert got["gather_over_memcpy"] == {"plain/B=32_over_memcpy": pytest.approx(0.4)}


def test_read_only_and_memory_mapped_inputs(tmp_path):
    pos, act, edges, _ = make_data()
    mapped = np.memmap(tmp_path / "pos.f32", dtype=np.float32, mode="w+", shape=pos.shape)
    mapped[:] = pos
    for arr in (pos, act, edges):
        arr.flags.writeable = False
    a = next(iter(WindowLoader(pos, act, 5, edges=edges, permute_nodes=True)))
    b = next(iter(WindowLoader(mapped, act, 5, edges=edges, permute_nodes=True)))
    assert batches_equal(a, b)
