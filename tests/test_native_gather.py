"""The batch gather against numpy fancy indexing, and its input checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smgraph import _native


def reference(pos, act, samples, starts, length, perms=None):
    """positions [B, N, L, D] and actions [B, L, F] by nested numpy indexing."""
    b, n = len(samples), pos.shape[2]
    out_p = np.empty((b, n, length, pos.shape[3]), np.float32)
    out_a = np.empty((b, length, act.shape[2]), np.float32)
    for k in range(b):
        p = np.arange(n) if perms is None else perms[k]
        win = pos[samples[k], starts[k] : starts[k] + length]  # [L, N, D]
        out_p[k] = win[:, p].transpose(1, 0, 2)
        out_a[k] = act[samples[k], starts[k] : starts[k] + length]
    return out_p, out_a


@st.composite
def cases(draw):
    s, t = draw(st.integers(1, 5)), draw(st.integers(1, 12))
    n, d, f = draw(st.integers(1, 9)), draw(st.integers(1, 5)), draw(st.integers(0, 4))
    length = draw(st.integers(1, t))
    b = draw(st.integers(0, 12))
    samples = np.array(draw(st.lists(st.integers(0, s - 1), min_size=b, max_size=b)), np.int64)
    starts = np.array(draw(st.lists(st.integers(0, t - length), min_size=b, max_size=b)), np.int64)
    seed = draw(st.integers(0, 2**32 - 1))
    permute = draw(st.booleans())
    return s, t, n, d, f, length, samples, starts, seed, permute


@given(case=cases(), index_dtype=st.sampled_from(["i8", "i4", "u4", "u2"]))
@settings(max_examples=60, deadline=None)
def test_gather_matches_numpy(case, index_dtype):
    s, t, n, d, f, length, samples, starts, seed, permute = case
    rng = np.random.default_rng(seed)
    pos = rng.standard_normal((s, t, n, d)).astype(np.float32)
    act = rng.standard_normal((s, t, f)).astype(np.float32)
    perms = _native.node_permutations(len(samples), n, seed, 0) if permute else None
    got_p, got_a = _native.gather(
        pos, act, samples.astype(index_dtype), starts.astype(index_dtype), length, perms
    )
    want_p, want_a = reference(pos, act, samples, starts, length, perms)
    assert got_p.dtype == np.float32 and got_p.flags.c_contiguous
    np.testing.assert_array_equal(got_p, want_p)
    np.testing.assert_array_equal(got_a, want_a)


@given(case=cases())
@settings(max_examples=40, deadline=None)
def test_gather_edges_matches_numpy(case):
    s, _, n, _, _, _, samples, _, seed, permute = case
    rng = np.random.default_rng(seed)
    edges = rng.integers(0, 3, (s, n, n), dtype=np.uint8)
    perms = _native.node_permutations(len(samples), n, seed, 0) if permute else None
    got = _native.gather_edges(edges, samples, perms)
    want = edges[samples]
    if perms is not None:
        for k, p in enumerate(perms):
            want[k] = want[k][np.ix_(p, p)]
    np.testing.assert_array_equal(got, want)


def test_gather_is_consistent_with_permute_positions():
    # Gathering with a permutation equals permuting the gathered window.
    rng = np.random.default_rng(0)
    pos = rng.standard_normal((6, 30, 12, 3)).astype(np.float32)
    act = rng.standard_normal((6, 30, 4)).astype(np.float32)
    samples, starts = np.array([0, 5, 2, 2]), np.array([0, 15, 7, 3])
    perms = _native.node_permutations(4, 12, 9, 0)
    p_perm, _ = _native.gather(pos, act, samples, starts, 15, perms)
    p_plain, _ = _native.gather(pos, act, samples, starts, 15)
    # [B, N, L, D] -> [B, L, N, D] is the permute_positions layout with S = B, T = L.
    relabelled = _native.permute_positions(
        np.ascontiguousarray(p_plain.transpose(0, 2, 1, 3)), perms
    )
    np.testing.assert_array_equal(p_perm, relabelled.transpose(0, 2, 1, 3))


def test_large_batch_matches_numpy():
    # Big enough to be split across threads.
    rng = np.random.default_rng(1)
    pos = rng.standard_normal((50, 100, 12, 3)).astype(np.float32)
    act = rng.standard_normal((50, 100, 4)).astype(np.float32)
    samples = rng.integers(0, 50, 1024)
    starts = rng.integers(0, 86, 1024)
    perms = _native.node_permutations(1024, 12, 4, 2)
    got_p, got_a = _native.gather(pos, act, samples, starts, 15, perms)
    want_p, want_a = reference(pos, act, samples, starts, 15, perms)
    np.testing.assert_array_equal(got_p, want_p)
    np.testing.assert_array_equal(got_a, want_a)


def test_out_buffers_are_filled_in_place():
    rng = np.random.default_rng(2)
    pos = rng.standard_normal((3, 10, 4, 3)).astype(np.float32)
    act = rng.standard_normal((3, 10, 2)).astype(np.float32)
    op, oa = np.full((2, 4, 5, 3), np.nan, np.float32), np.full((2, 5, 2), np.nan, np.float32)
    got_p, got_a = _native.gather(pos, act, np.array([2, 0]), np.array([5, 1]), 5, None, op, oa)
    assert got_p is op and got_a is oa
    want_p, want_a = reference(pos, act, [2, 0], [5, 1], 5)
    np.testing.assert_array_equal(op, want_p)
    np.testing.assert_array_equal(oa, want_a)
    oe = np.empty((2, 4, 4), np.uint8)
    edges = rng.integers(0, 3, (3, 4, 4), dtype=np.uint8)
    assert _native.gather_edges(edges, np.array([2, 0]), out=oe) is oe
    np.testing.assert_array_equal(oe, edges[[2, 0]])


@pytest.fixture
def data():
    rng = np.random.default_rng(3)
    pos = rng.standard_normal((4, 20, 5, 3)).astype(np.float32)
    act = rng.standard_normal((4, 20, 2)).astype(np.float32)
    return pos, act, np.array([0, 3]), np.array([1, 5])


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        (
            lambda a: {**a, "positions": a["positions"].astype(np.float64)},
            TypeError,
            "positions must be a float32 array, got dtype float64",
        ),
        (
            lambda a: {**a, "actions": a["actions"].astype(np.float16)},
            TypeError,
            "actions must be a float32 array",
        ),
        (
            lambda a: {**a, "positions": a["positions"].tolist()},
            TypeError,
            r"positions must be a numpy\.ndarray, got list",
        ),
        (lambda a: {**a, "positions": a["positions"][:, :, ::-1]}, ValueError, "C-contiguous"),
        (
            lambda a: {**a, "positions": np.asfortranarray(a["positions"])},
            ValueError,
            "C-contiguous",
        ),
        (lambda a: {**a, "positions": a["positions"][0]}, ValueError, "4 dimensions"),
        (lambda a: {**a, "actions": a["actions"][:3]}, ValueError, "disagree on S, T"),
        (
            lambda a: {**a, "samples": np.array([0, 4])},
            ValueError,
            r"samples\[1\] = 4 is out of range: there are 4 samples",
        ),
        (lambda a: {**a, "samples": np.array([0, -1])}, ValueError, r"indices in 0\.\.2"),
        (
            lambda a: {**a, "samples": np.array([0.0, 1.0])},
            TypeError,
            "samples must be an integer array",
        ),
        (
            lambda a: {**a, "starts": np.array([1, 17])},
            ValueError,
            r"starts\[1\] = 17 with window length 4 runs past the 20 frames",
        ),
        (lambda a: {**a, "starts": np.array([1])}, ValueError, "same length"),
        (lambda a: {**a, "length": -1}, ValueError, "length must be in"),
        (
            lambda a: {**a, "permutations": np.array([[0, 1, 2, 3, 4]])},
            ValueError,
            r"permutations must have shape \[2, 5\]",
        ),
        (
            lambda a: {**a, "permutations": np.array([[0, 1, 2, 3, 4], [0, 1, 2, 3, 3]])},
            ValueError,
            r"row 1 is not a permutation of 0\.\.5",
        ),
        (
            lambda a: {**a, "out_positions": np.empty((2, 5, 4, 2), np.float32)},
            ValueError,
            r"out_positions must have shape \[2, 5, 4, 3\]",
        ),
        (
            lambda a: {**a, "out_actions": np.empty((2, 4, 2), np.float64)},
            TypeError,
            "out_actions must be a float32 array",
        ),
        (
            lambda a: {**a, "out_actions": np.empty((2, 2, 4), np.float32).transpose(0, 2, 1)},
            ValueError,
            "out_actions must be C-contiguous",
        ),
    ],
)
def test_bad_input(data, change, error, match):
    pos, act, samples, starts = data
    args = {"positions": pos, "actions": act, "samples": samples, "starts": starts, "length": 4}
    with pytest.raises(error, match=match):
        _native.gather(**change(args))


def test_out_buffer_may_not_alias_an_input(data):
    pos, act, samples, starts = data
    view = pos.reshape(-1)[: 2 * 5 * 4 * 3].reshape(2, 5, 4, 3)  # shares memory with positions
    with pytest.raises(ValueError, match="out_positions"):
        _native.gather(pos, act, samples, starts, 4, out_positions=view)
    ro = np.empty((2, 5, 4, 3), np.float32)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="out_positions"):
        _native.gather(pos, act, samples, starts, 4, out_positions=ro)


def test_gather_edges_bad_input():
    edges = np.zeros((3, 4, 4), np.uint8)
    with pytest.raises(TypeError, match="edges must be a uint8 array"):
        _native.gather_edges(edges.astype(np.int32), np.array([0]))
    with pytest.raises(ValueError, match="square"):
        _native.gather_edges(np.zeros((3, 4, 5), np.uint8), np.array([0]))
    with pytest.raises(ValueError, match=r"samples\[0\] = 3 is out of range"):
        _native.gather_edges(edges, np.array([3]))
    with pytest.raises(ValueError, match="not a permutation"):
        _native.gather_edges(edges, np.array([0]), np.array([[0, 0, 1, 2]]))


def test_misaligned_arrays_are_rejected(data):
    pos, act, samples, starts = data

    def misaligned(a: np.ndarray) -> np.ndarray:
        raw = np.zeros(a.nbytes + 1, np.uint8)
        out = np.frombuffer(raw.data, dtype=a.dtype, count=a.size, offset=1).reshape(a.shape)
        out[...] = a
        assert not out.flags.aligned
        return out

    with pytest.raises(ValueError, match="positions is not aligned"):
        _native.gather(misaligned(pos), act, samples, starts, 4)
    with pytest.raises(ValueError, match="samples is not aligned"):
        _native.gather(pos, act, misaligned(samples), starts, 4)
