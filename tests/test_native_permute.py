"""Node, edge and metadata relabelling against numpy references."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smgraph import _native

shapes = st.tuples(st.integers(0, 5), st.integers(1, 6), st.integers(1, 10), st.integers(1, 4))


def random_perms(rng: np.random.Generator, rows: int, n: int) -> np.ndarray:
    return np.array([rng.permutation(n) for _ in range(rows)], dtype=np.int64).reshape(rows, n)


@given(
    shape=shapes, seed=st.integers(0, 2**32 - 1), index_dtype=st.sampled_from(["i8", "i4", "u4"])
)
@settings(max_examples=40, deadline=None)
def test_permute_positions_matches_numpy(shape, seed, index_dtype):
    rng = np.random.default_rng(seed)
    s, _, n, _ = shape
    x = rng.standard_normal(shape).astype(np.float32)
    p = random_perms(rng, s, n).astype(index_dtype)
    got = _native.permute_positions(x, p)
    want = x[np.arange(s)[:, None], :, p].transpose(0, 2, 1, 3)  # new[s, :, i] = x[s, :, p[s, i]]
    np.testing.assert_array_equal(got, want)
    # The inverse permutation undoes it.
    back = _native.permute_positions(got, _native.invert_permutations(p))
    np.testing.assert_array_equal(back, x)


@given(s=st.integers(0, 5), n=st.integers(1, 12), seed=st.integers(0, 2**32 - 1))
@settings(max_examples=40, deadline=None)
def test_permute_edges_is_p_e_pt(s, n, seed):
    rng = np.random.default_rng(seed)
    e = rng.integers(0, 3, size=(s, n, n), dtype=np.uint8)
    p = random_perms(rng, s, n)
    got = _native.permute_edges(e, p)
    for k in range(s):
        pm = np.eye(n, dtype=np.int64)[p[k]]  # pm[i, p[i]] = 1
        np.testing.assert_array_equal(got[k], pm @ e[k].astype(np.int64) @ pm.T)
        np.testing.assert_array_equal(got[k], e[k][np.ix_(p[k], p[k])])


def test_edge_follows_its_nodes():
    # An edge a -> b of the old labelling is inv[a] -> inv[b] in the new one,
    # and node metadata moves with the nodes.
    rng = np.random.default_rng(0)
    n = 12
    e = np.zeros((1, n, n), np.uint8)
    e[0, 3, 4], e[0, 4, 5] = 1, 2
    finger = np.repeat(np.arange(4), 3)[None, :].astype(np.int64)
    p = random_perms(rng, 1, n)
    inv = _native.invert_permutations(p)[0]
    e2 = _native.permute_edges(e, p)[0]
    f2 = _native.permute_node_meta(finger, p)[0]
    assert e2[inv[3], inv[4]] == 1 and e2[inv[4], inv[5]] == 2 and e2.sum() == 3
    assert f2[inv[3]] == f2[inv[4]] == f2[inv[5]] == 1


@given(
    s=st.integers(0, 5),
    n=st.integers(1, 12),
    dtype=st.sampled_from(["u1", "i1", "i2", "u2", "i4", "u4", "i8", "u8", "f4", "f8"]),
    seed=st.integers(0, 2**32 - 1),
)
@settings(max_examples=40, deadline=None)
def test_permute_node_meta_keeps_dtype(s, n, dtype, seed):
    rng = np.random.default_rng(seed)
    m = rng.integers(0, 100, size=(s, n)).astype(dtype)
    p = random_perms(rng, s, n)
    got = _native.permute_node_meta(m, p)
    assert got.dtype == m.dtype
    np.testing.assert_array_equal(got, np.take_along_axis(m, p, axis=1))


def test_out_buffers_are_filled_and_returned():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((3, 4, 5, 3)).astype(np.float32)
    p = random_perms(rng, 3, 5)
    out = np.empty_like(x)
    got = _native.permute_positions(x, p, out=out)
    assert got is out
    np.testing.assert_array_equal(out, _native.permute_positions(x, p))
    e = rng.integers(0, 3, (3, 5, 5), dtype=np.uint8)
    oute = np.empty_like(e)
    assert _native.permute_edges(e, p, out=oute) is oute


def test_bad_input():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((2, 3, 4, 3)).astype(np.float32)
    p = random_perms(rng, 2, 4)
    with pytest.raises(TypeError, match="x must be a float32 array, got dtype float64"):
        _native.permute_positions(x.astype(np.float64), p)
    with pytest.raises(ValueError, match="C-contiguous"):
        _native.permute_positions(x[:, ::2], p)
    with pytest.raises(ValueError, match="4 dimensions"):
        _native.permute_positions(x[0], p)
    with pytest.raises(ValueError, match=r"shape \[2, 4\]"):
        _native.permute_positions(x, p[:1])
    bad = p.copy()
    bad[1, 0] = bad[1, 1]
    with pytest.raises(ValueError, match=r"row 1 is not a permutation of 0\.\.4"):
        _native.permute_positions(x, bad)
    with pytest.raises(ValueError, match="out must have shape"):
        _native.permute_positions(x, p, out=np.empty((2, 3, 4, 2), np.float32))
    with pytest.raises(TypeError, match="out must be a float32"):
        _native.permute_positions(x, p, out=np.empty(x.shape, np.float64))
    ro = np.empty_like(x)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="out"):
        _native.permute_positions(x, p, out=ro)
    with pytest.raises(ValueError, match="out"):
        _native.permute_positions(x, p, out=x)  # aliases the input
    with pytest.raises(TypeError, match="edges must be a uint8"):
        _native.permute_edges(np.zeros((2, 4, 4), np.int64), p)
    with pytest.raises(ValueError, match="square"):
        _native.permute_edges(np.zeros((2, 4, 3), np.uint8), p)
    for dtype in (np.complex64, np.bool_):
        with pytest.raises(TypeError, match="meta must be an integer or float array"):
            _native.permute_node_meta(np.zeros((2, 4), dtype), p)
