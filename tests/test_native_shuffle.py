"""Seeded epoch orders, node permutations and the PCG64 generator behind them."""

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smgraph import _native

U64 = st.integers(0, 2**64 - 1)


def is_bijection(rows: np.ndarray) -> bool:
    n = rows.shape[-1]
    return bool(np.all(np.sort(rows, axis=-1) == np.arange(n)))


@given(state=st.integers(0, 2**128 - 1), inc=st.integers(0, 2**128 - 1), n=st.integers(0, 20))
@settings(max_examples=50, deadline=None)
def test_pcg64_is_numpys_pcg64(state, inc, n):
    g = np.random.PCG64()
    st_ = g.state
    st_["state"] = {"state": state, "inc": inc | 1}
    g.state = st_
    want = g.random_raw(n) if n else np.zeros(0, np.uint64)
    np.testing.assert_array_equal(_native.pcg64_raw(state, inc, n), want)


@given(n=st.integers(0, 3000), seed=U64, epoch=st.integers(0, 2**64 - 1))
@settings(max_examples=50, deadline=None)
def test_epoch_order_is_a_reproducible_bijection(n, seed, epoch):
    a = _native.epoch_order(n, seed, epoch)
    assert a.dtype == np.int64 and a.shape == (n,)
    assert is_bijection(a)
    np.testing.assert_array_equal(a, _native.epoch_order(n, seed, epoch))


@given(seed=U64, epoch=st.integers(0, 2**32))
@settings(max_examples=30, deadline=None)
def test_epochs_and_seeds_differ(seed, epoch):
    a = _native.epoch_order(100, seed, epoch)
    assert not np.array_equal(a, _native.epoch_order(100, seed, epoch + 1))
    assert not np.array_equal(a, _native.epoch_order(100, (seed + 1) % 2**64, epoch))


def test_epoch_order_is_pinned():
    # The order is part of the reproducibility contract: the same on every
    # machine and thread count. A change here changes every training run.
    np.testing.assert_array_equal(_native.epoch_order(10, 0, 0), [1, 3, 7, 0, 5, 9, 2, 4, 6, 8])


def test_epoch_order_is_roughly_uniform():
    # Position of item 0 over many epochs: every slot about equally often.
    n, epochs = 8, 4000
    where = np.array([np.flatnonzero(_native.epoch_order(n, 3, e) == 0)[0] for e in range(epochs)])
    counts = np.bincount(where, minlength=n)
    expected = epochs / n
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 24.3, counts  # chi-squared, 7 dof, p = 0.001


@given(
    rows=st.integers(0, 40),
    n=st.integers(0, 30),
    seed=U64,
    epoch=st.integers(0, 1000),
    split=st.integers(0, 40),
)
@settings(max_examples=50, deadline=None)
def test_node_permutations_are_bijections_and_resumable(rows, n, seed, epoch, split):
    p = _native.node_permutations(rows, n, seed, epoch)
    assert p.shape == (rows, n) and p.dtype == np.int64
    if rows and n:
        assert is_bijection(p)
    split = min(split, rows)
    tail = _native.node_permutations(rows - split, n, seed, epoch, first_row=split)
    np.testing.assert_array_equal(p[split:], tail)


def test_node_permutations_differ_by_epoch_and_row():
    p0 = _native.node_permutations(50, 12, 1, 0)
    p1 = _native.node_permutations(50, 12, 1, 1)
    assert not np.array_equal(p0, p1)
    assert len({tuple(r) for r in p0}) > 45


@given(rows=st.integers(0, 20), n=st.integers(1, 20), seed=U64)
@settings(max_examples=30, deadline=None)
def test_invert_permutations(rows, n, seed):
    p = _native.node_permutations(rows, n, seed, 0)
    inv = _native.invert_permutations(p)
    want = np.argsort(p, axis=1) if rows else np.zeros((0, n), np.int64)
    np.testing.assert_array_equal(inv, want)
    np.testing.assert_array_equal(
        np.take_along_axis(p, inv, axis=1), np.tile(np.arange(n), (rows, 1))
    )


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: _native.epoch_order(-1, 0, 0), "n must be in"),
        (lambda: _native.epoch_order(3, -1, 0), "seed must be in"),
        (lambda: _native.epoch_order(3, 2**64, 0), "seed must be in"),
        (lambda: _native.node_permutations(3, 4, 0, -2), "epoch must be in"),
        (lambda: _native.invert_permutations(np.array([[0, 0, 1]])), "not a permutation"),
        (lambda: _native.invert_permutations(np.array([[0, 3, 1]])), "not a permutation"),
        (lambda: _native.invert_permutations(np.array([[0, -1, 1]])), r"indices in 0\.\.2"),
        (lambda: _native.invert_permutations(np.array([0, 1, 2])), "2 dimensions"),
    ],
)
def test_bad_arguments_raise_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_bad_types_raise_type_error():
    with pytest.raises(TypeError):
        _native.epoch_order(3.5, 0, 0)
    with pytest.raises(TypeError, match="integer array"):
        _native.invert_permutations(np.zeros((2, 3), np.float32))
    with pytest.raises(TypeError, match=r"numpy\.ndarray"):
        _native.invert_permutations([[0, 1, 2]])


def test_thread_count_does_not_change_results():
    # The same permutations and gathered batch with 1 rayon thread as with the default.
    code = (
        "import numpy as np; from smgraph import _native as n;"
        "rng = np.random.default_rng(0);"
        "pos = rng.standard_normal((20, 30, 12, 3), dtype=np.float32);"
        "act = rng.standard_normal((20, 30, 4), dtype=np.float32);"
        "o = n.epoch_order(5000, 3, 1); p = n.node_permutations(2000, 12, 3, 1);"
        "g, a = n.gather(pos, act, o[:2000] % 20, o[:2000] % 16, 15, p);"
        "print(n.num_threads(), hash(o.tobytes()), hash(p.tobytes()), hash(g.tobytes()))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    outs = {}
    for threads in ("1", "3"):
        run = subprocess.run(
            [sys.executable, "-c", code],
            env={**env, "RAYON_NUM_THREADS": threads},
            capture_output=True,
            text=True,
            check=True,
        )
        count, *hashes = run.stdout.split()
        assert count == threads
        outs[threads] = hashes
    assert outs["1"] == outs["3"]
