"""The NRI importer round-trips a small synthetic NRI-style set and reports bad input."""

from __future__ import annotations

import numpy as np
import pytest

from softsim.hand import hand_edges
from softsim.import_nri import ImportConfig, find_splits, import_split, load_nri_split, main
from softsim.store import open_store

S, T, N, C = 5, 9, 12, 2


def _write_nri(directory, split="train", suffix="_softtt", binary=True, s=S):
    rng = np.random.default_rng(hash(split) % 2**32)
    loc = rng.normal(size=(s, T, 3, N)) * 0.03  # metres
    pull = rng.uniform(0, 0.02, size=(s, T, N // 3))  # per finger, metres
    vel = np.zeros((s, T, C, N))
    vel[:, :, 1, :] = np.repeat(pull, 3, axis=2)
    vel[:, :, 0, :] = rng.normal(size=(s, T, N))
    typed = hand_edges(N // 3)
    # NRI's order: edges[s, i, j] labels j -> i, the transpose of the store's i -> j
    edges = np.broadcast_to((typed > 0) if binary else typed.T, (s, N, N)).astype(np.int64)
    np.save(directory / f"loc_{split}{suffix}.npy", loc)
    np.save(directory / f"vel_{split}{suffix}.npy", vel)
    np.save(directory / f"edges_{split}{suffix}.npy", edges)
    return loc, pull, typed


CFG = ImportConfig(suffix="_softtt", position_scale=1000.0, action_channel=1, action_scale=1000.0)


def test_round_trip(tmp_path):
    loc, pull, typed = _write_nri(tmp_path)
    path = import_split(tmp_path, "train", tmp_path / "out", CFG)
    ds = open_store(path)
    assert (ds.n_samples, ds.n_frames, ds.n_nodes, ds.n_fingers) == (S, T, N, 4)
    np.testing.assert_allclose(ds.positions, np.transpose(loc, (0, 1, 3, 2)) * 1000, rtol=1e-6)
    np.testing.assert_allclose(ds.actions, pull * 1000, rtol=1e-6)
    np.testing.assert_array_equal(ds.edges, np.broadcast_to(typed, (S, N, N)))
    np.testing.assert_allclose(ds.amplitude, pull.max(axis=1) * 1000, rtol=1e-6)
    assert ds.node_finger[0].tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    assert (ds.motion_family == -1).all() and (ds.youngs_modulus == 0).all()
    assert ds.attrs["source"]["files"]["loc"] == "loc_train_softtt.npy"


def test_typed_edges_kept_and_split_renamed(tmp_path):
    _, _, typed = _write_nri(tmp_path, split="test", binary=False)
    cfg = ImportConfig(suffix="_softtt", action_channel=1, split_map={"test": "test_base"})
    path = import_split(tmp_path, "test", tmp_path, cfg)
    assert path.name == "test_base.zarr"
    ds = open_store(path)
    assert ds.split == "test_base"
    np.testing.assert_array_equal(ds.edges[0], typed)


def test_a_directed_nri_edge_becomes_the_same_edge_in_the_store(tmp_path):
    _write_nri(tmp_path, split="train", binary=True, s=1)
    edges = np.zeros((1, N, N), np.int64)
    edges[0, 0, 1] = 1  # NRI: node 1 (middle) -> node 0 (proximal)
    np.save(tmp_path / "edges_train_softtt.npy", edges)
    ds = open_store(import_split(tmp_path, "train", tmp_path / "out", CFG))
    assert ds.edges[0, 1, 0] == 2 and ds.edges.sum() == 2  # distal-to-proximal, 1 -> 0


def test_command_line(tmp_path, capsys):
    _write_nri(tmp_path, "train")
    _write_nri(tmp_path, "valid")
    assert find_splits(tmp_path, "_softtt") == ["train", "valid"]
    out = tmp_path / "data"
    args = [str(tmp_path), "--suffix", "_softtt", "--out", str(out), "--action-channel", "1"]
    assert main(args) == 0
    assert open_store(out / "valid.zarr").n_samples == S
    assert main(args) == 2  # exists
    assert "exists" in capsys.readouterr().err
    assert main([*args, "--overwrite"]) == 0


def test_missing_and_mismatched_files(tmp_path):
    _write_nri(tmp_path)
    (tmp_path / "vel_train_softtt.npy").unlink()
    with pytest.raises(FileNotFoundError, match=r"vel file .*vel_train_softtt\.npy is missing"):
        load_nri_split(tmp_path, "train", CFG)
    _write_nri(tmp_path)
    np.save(tmp_path / "edges_train_softtt.npy", np.zeros((S + 1, N, N), np.int64))
    with pytest.raises(ValueError, match=r"edges_train_softtt.npy: expected shape \[5, 12, 12\]"):
        load_nri_split(tmp_path, "train", CFG)
    _write_nri(tmp_path)
    np.save(tmp_path / "vel_train_softtt.npy", np.zeros((S, T + 1, C, N)))
    with pytest.raises(ValueError, match=r"vel_train_softtt.npy: expected shape \[5, 9, C, 12\]"):
        load_nri_split(tmp_path, "train", CFG)
    _write_nri(tmp_path)
    with pytest.raises(ValueError, match="action_channel 2 out of range"):
        load_nri_split(tmp_path, "train", ImportConfig(suffix="_softtt", action_channel=2))
    with pytest.raises(ValueError, match="node_finger has 3 entries"):
        load_nri_split(tmp_path, "train", ImportConfig(suffix="_softtt", node_finger=(0, 0, 1)))
    with pytest.raises(FileNotFoundError, match="no loc_"):
        find_splits(tmp_path, "_other")
    with pytest.raises(ValueError, match="position_scale must be a finite number > 0"):
        ImportConfig(position_scale=0.0)
