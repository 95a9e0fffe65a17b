"""The dataset protocol: configuration counts and split, signals, split sizes, permutations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from softsim.hand import hand_edges, node_finger, node_phalanx
from softsim.protocol import (
    ELASTICITIES_TRAIN,
    ELASTICITIES_UNSEEN,
    MOTION_FAMILIES,
    SPLITS,
    MotionRanges,
    ProtocolConfig,
    actuation,
    configuration_split,
    configurations,
    permute_sample,
    sample_actions,
    split_plan,
    unit_signal,
)


def _necklaces(n: int, k: int) -> int:
    """Binary necklaces of length n with k ones (Burnside over rotations)."""
    total = 0
    for r in range(n):
        d = math.gcd(r, n)
        cycle = n // d
        if k % cycle == 0:
            total += math.comb(d, k // cycle)
    return total // n


@pytest.mark.parametrize(("k", "expected"), [(4, 43), (3, 19), (2, 6), (6, 80)])
def test_configuration_counts_match_necklace_counting(k, expected):
    reps = configurations(k)
    assert len(reps) == expected == _necklaces(12, k)
    # each representative is the smallest of its rotations, and rotations never collide
    seen = set()
    for c in reps:
        rots = {tuple(sorted((s + r) % 12 for s in c)) for r in range(12)}
        assert c == min(rots)
        assert not (rots & seen)
        seen |= rots
    assert len(seen) == math.comb(12, k)


def test_configuration_split_is_deterministic_and_disjoint():
    train, unseen = configuration_split()
    again = configuration_split()
    assert (train, unseen) == again
    assert (len(train), len(unseen)) == (30, 13)
    assert not set(train) & set(unseen)
    assert sorted(train + unseen) == configurations(4)


def test_elasticities_unseen_are_new():
    assert len(ELASTICITIES_TRAIN) == 4
    train_e = {e.youngs_modulus for e in ELASTICITIES_TRAIN}
    train_nu = {e.poisson_ratio for e in ELASTICITIES_TRAIN}
    for e in ELASTICITIES_UNSEEN:
        assert e not in ELASTICITIES_TRAIN
        assert e.youngs_modulus not in train_e or e.poisson_ratio not in train_nu
    for e in ELASTICITIES_TRAIN + ELASTICITIES_UNSEEN:
        assert 300e3 <= e.youngs_modulus <= 1.2e6 and 0.3 <= e.poisson_ratio <= 0.49


@pytest.mark.parametrize("family", range(len(MOTION_FAMILIES)))
def test_unit_signals_stay_in_zero_one(family):
    theta = np.linspace(-50.0, 200.0, 20001)
    u = unit_signal(family, theta)
    assert u.min() >= 0.0 and u.max() <= 1.0 + 1e-12
    assert u.max() - u.min() > 0.9  # each family spans nearly the whole pull


def test_actuation_starts_at_rest_and_respects_amplitude():
    amp = np.array([5.0, 10.0, 20.0])
    a = actuation("sine", amp, np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0]), 100, 8.0)
    assert a.shape == (3, 100)
    np.testing.assert_array_equal(a[:, 0], 0.0)
    assert (a >= 0).all() and (a <= amp[:, None] + 1e-9).all()
    with pytest.raises(ValueError, match="motion family must be one of"):
        unit_signal("square", np.zeros(3))


def test_split_sizes_of_the_full_protocol():
    cfg = ProtocolConfig()
    sizes = {s: len(split_plan(s, cfg)) for s in SPLITS}
    assert sizes == {
        "train": 1080,
        "valid": 120,
        "test_base": 208,
        "test_motion": 360,
        "test_config": 468,
        "test_fingers": 228,
        "test_shuffle": 360,
    }


def test_splits_use_the_right_pools():
    cfg = ProtocolConfig()
    train_c, unseen_c = configuration_split()
    plans = {s: split_plan(s, cfg) for s in SPLITS}
    assert {p.slots for p in plans["train"]} == set(train_c)
    assert {p.slots for p in plans["test_config"]} == set(unseen_c)
    assert {p.slots for p in plans["test_fingers"]} == set(configurations(3))
    assert {p.motion_family for p in plans["train"]} == {0, 1, 2}
    assert {p.motion_family for p in plans["valid"]} == {0, 1, 2}
    assert {p.motion_family for p in plans["test_motion"]} == {4, 5, 6}
    assert 3 in {p.motion_family for p in plans["test_base"]}
    base_el = {(p.youngs_modulus, p.poisson_ratio) for p in plans["test_base"]}
    train_el = {(e.youngs_modulus, e.poisson_ratio) for e in ELASTICITIES_TRAIN}
    assert not base_el & train_el
    assert all(p.noise_std > 0 for p in plans["test_motion"])
    assert all(p.noise_std == 0 for p in plans["train"])
    assert all((p.permutation == np.arange(12)).all() for p in plans["train"])
    assert sum((p.permutation != np.arange(12)).any() for p in plans["test_shuffle"]) > 350


def test_samples_are_reproducible_and_independent_across_splits():
    cfg = ProtocolConfig(n_configs=2, n_elasticities=1, draws=2)
    a, b = split_plan("train", cfg), split_plan("train", cfg)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.amplitude, y.amplitude)
        np.testing.assert_array_equal(sample_actions(x, cfg), sample_actions(y, cfg))
    # a bigger split keeps the samples it shares with a smaller one (same index)
    big = split_plan("train", ProtocolConfig(n_configs=5, n_elasticities=1, draws=2))
    np.testing.assert_array_equal(big[3].phase, a[3].phase)
    other = split_plan("valid", cfg)
    assert not np.allclose(other[0].amplitude, a[0].amplitude)
    assert not np.allclose(split_plan("train", ProtocolConfig(seed=1))[0].phase, big[0].phase)
    lo, hi = cfg.motion.frequency
    for p in a:
        assert (p.amplitude >= cfg.motion.amplitude[0] * cfg.max_pull_mm).all()
        assert (p.amplitude <= cfg.max_pull_mm).all()
        assert ((p.frequency >= lo) & (p.frequency <= hi)).all()


def test_permute_sample_convention():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(5, 12, 3))
    edges, nf, nph = hand_edges(4), node_finger(4), node_phalanx(4)
    p = rng.permutation(12)
    pos2, e2, nf2, nph2 = permute_sample(p, pos, edges, nf, nph)
    for i, j in itertools.product(range(12), range(12)):
        assert e2[i, j] == edges[p[i], p[j]]
    np.testing.assert_array_equal(pos2[:, 3], pos[:, p[3]])
    # edges still join consecutive phalanges of one finger
    for i, j in zip(*np.nonzero(e2), strict=True):
        assert nf2[i] == nf2[j] and abs(int(nph2[i]) - int(nph2[j])) == 1
        assert e2[i, j] == (1 if nph2[i] < nph2[j] else 2)
    inv = np.argsort(p)
    back = permute_sample(inv, pos2, e2, nf2, nph2)
    np.testing.assert_array_equal(back[0], pos)
    np.testing.assert_array_equal(back[1], edges)


def test_protocol_config_errors_name_the_parameter():
    with pytest.raises(ValueError, match="43 configurations up to rotation, and 13 of them"):
        ProtocolConfig(n_configs=31)
    with pytest.raises(ValueError, match=r"n_elasticities must be 1\.\.4"):
        ProtocolConfig(n_elasticities=5)
    with pytest.raises(ValueError, match="draws must be >= 1"):
        ProtocolConfig(draws=0)
    with pytest.raises(TypeError, match="frames must be an int"):
        ProtocolConfig(frames=10.0)
    with pytest.raises(ValueError, match="fps must be > 0"):
        ProtocolConfig(fps=0.0)
    with pytest.raises(ValueError, match="amplitude range"):
        MotionRanges(amplitude=(0.5, 1.5))
    with pytest.raises(ValueError, match="split must be one of"):
        split_plan("test", ProtocolConfig())
