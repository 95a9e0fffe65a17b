"""Normalisation, action padding and window ranges of smgraph.data, on the toy stores of
``helpers.write_tiny_stores``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import write_tiny_stores

from smgraph.data import (
    Normaliser,
    edge_labels,
    eval_start,
    load_split,
    match_actions,
    read_raw,
    store_path,
    train_window_range,
)


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_stores(tmp_path_factory.mktemp("data"))


def test_minmax_maps_training_range_to_unit_interval(stores: Path) -> None:
    raw = read_raw(stores, "train")
    norm = Normaliser.fit(raw["positions"], raw["actions"], "minmax")
    pos = norm.positions(raw["positions"])
    np.testing.assert_allclose(pos.reshape(-1, 3).min(0), -1.0, atol=1e-5)
    np.testing.assert_allclose(pos.reshape(-1, 3).max(0), 1.0, atol=1e-5)
    act = norm.actions(raw["actions"])
    assert act.min() == pytest.approx(-1.0, abs=1e-5)
    assert act.max() == pytest.approx(1.0, abs=1e-5)
    back = norm.unnormalise_positions(pos)
    np.testing.assert_allclose(back, raw["positions"], atol=1e-3)
    back_t = norm.unnormalise_positions(torch.from_numpy(pos))
    np.testing.assert_allclose(back_t.numpy(), raw["positions"], atol=1e-3)


def test_standard_has_zero_mean_unit_std_per_coordinate() -> None:
    rng = np.random.default_rng(0)
    pos = rng.normal([1.0, -20.0, 300.0], [2.0, 0.5, 40.0], (5, 7, 4, 3))
    act = rng.uniform(0, 9, (5, 7, 2))
    norm = Normaliser.fit(pos, act, "standard")
    out = norm.positions(pos).reshape(-1, 3)
    np.testing.assert_allclose(out.mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(out.std(0), 1, atol=1e-4)
    assert norm.actions(act).std() == pytest.approx(1.0, abs=1e-4)


def test_constant_coordinate_gets_unit_scale() -> None:
    pos = np.zeros((2, 3, 4, 3))
    pos[..., 0] = np.arange(3)[None, :, None]
    norm = Normaliser.fit(pos, np.zeros((2, 3, 1)), "minmax")
    assert norm.pos_scale[1] == 1.0 and norm.act_scale == 1.0
    assert np.all(np.isfinite(norm.positions(pos)))


def test_normaliser_json_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    norm = Normaliser.fit(rng.normal(size=(3, 4, 5, 3)), rng.normal(size=(3, 4, 2)), "minmax")
    norm.save_json(tmp_path / "n.json")
    again = Normaliser.load_json(tmp_path / "n.json")
    np.testing.assert_array_equal(again.pos_offset, norm.pos_offset)
    np.testing.assert_array_equal(again.pos_scale, norm.pos_scale)
    assert (again.act_offset, again.act_scale, again.mode) == (
        norm.act_offset,
        norm.act_scale,
        norm.mode,
    )
    bad = norm.to_dict() | {"version": 99}
    with pytest.raises(ValueError, match="version"):
        Normaliser.from_dict(bad)


def test_normaliser_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="mode"):
        Normaliser.fit(np.zeros((1, 2, 2, 3)), np.zeros((1, 2, 1)), "zscore")
    with pytest.raises(ValueError, match="pos_scale"):
        Normaliser("minmax", [0, 0, 0], [1, 0, 1], 0.0, 1.0)
    with pytest.raises(ValueError, match="positions"):
        Normaliser.fit(np.zeros((2, 3, 3)), np.zeros((1, 2, 1)))
    norm = Normaliser("minmax", [0, 0, 0], [1, 1, 1], 0.0, 1.0)
    with pytest.raises(ValueError, match="D=2"):
        norm.positions(np.zeros((4, 2)))


def test_fewer_fingers_are_zero_padded_in_raw_units(stores: Path) -> None:
    raw = read_raw(stores, "train")
    norm = Normaliser.fit(raw["positions"], raw["actions"], "minmax")
    split = load_split(stores, "test_fingers", norm, n_actions=4)
    assert split.n_nodes == 9 and split.raw_fingers == 3 and split.padded_actions == 1
    assert split.actions.shape[-1] == 4
    np.testing.assert_allclose(split.actions[..., 3], norm.actions(np.zeros(1))[0])
    fingers = read_raw(stores, "test_fingers")
    np.testing.assert_allclose(split.actions[..., :3], norm.actions(fingers["actions"]))
    padded, n = match_actions(np.ones((2, 3, 2), np.float32), 2)
    assert n == 0 and padded.shape == (2, 3, 2)


def test_more_fingers_than_the_model_takes_is_an_error(stores: Path) -> None:
    raw = read_raw(stores, "train")
    norm = Normaliser.fit(raw["positions"], raw["actions"])
    with pytest.raises(ValueError, match=r"4 action channels .* model takes 3"):
        load_split(stores, "train", norm, n_actions=3)


def test_missing_store_names_the_split(stores: Path) -> None:
    with pytest.raises(FileNotFoundError, match="test_motion"):
        store_path(stores, "test_motion")


def test_window_ranges() -> None:
    # decoder part [50, 100): NRI windows of 5 + 10 frames start in [50, 85]
    assert train_window_range(100, 5, 10, 50) == (50, 85)
    # the LSTM's 50 + 10 frames do not fit the decoder part: anywhere with 50 of history
    assert train_window_range(100, 50, 10, 50) == (0, 40)
    with pytest.raises(ValueError, match="does not fit"):
        train_window_range(30, 25, 10, 0)
    # evaluation: the first predicted frame is t0 = 55 for every model
    assert eval_start(100, 5, 25, 55) == 50
    assert eval_start(100, 50, 25, 55) == 5
    assert eval_start(100, 5, 45, 55) == 50
    with pytest.raises(ValueError, match=r"steps must be in \[1, 45\]"):
        eval_start(100, 5, 46, 55)
    with pytest.raises(ValueError, match="burn_in"):
        eval_start(100, 60, 10, 55)


def test_edge_labels_for_two_and_three_types() -> None:
    e = torch.tensor([[[0, 1], [2, 0]]], dtype=torch.uint8)
    assert edge_labels(e, 2).tolist() == [[[0, 1], [1, 0]]]
    assert edge_labels(e, 3).tolist() == [[[0, 1], [2, 0]]]
    assert edge_labels(e, 3).dtype == torch.int64
    with pytest.raises(ValueError, match="edge_types"):
        edge_labels(e, 4)
