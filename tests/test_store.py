"""The store schema: round trips, incremental writes, and every way a store can be bad."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr

from softsim.store import (
    ARRAY_SPECS,
    REQUIRED_ARRAYS,
    SCHEMA_VERSION,
    StoreError,
    completed,
    create_store,
    open_store,
    validate_store,
    write_samples,
    write_store,
)

S, T, N, F = 6, 7, 12, 4


def _arrays(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    edges = np.zeros((S, N, N), np.uint8)
    for f in range(F):
        for p in range(2):
            i = 3 * f + p
            edges[:, i, i + 1] = 1
            edges[:, i + 1, i] = 2
    return {
        "positions": rng.normal(size=(S, T, N, 3)).astype(np.float32),
        "actions": rng.uniform(0, 20, size=(S, T, F)).astype(np.float32),
        "edges": edges,
        "slots": np.tile(np.array([0, 3, 6, 9], np.int16), (S, 1)),
        "youngs_modulus": np.full(S, 6e5, np.float32),
        "poisson_ratio": np.full(S, 0.45, np.float32),
        "motion_family": np.arange(S, dtype=np.int16) % 3,
        "amplitude": rng.uniform(5, 20, (S, F)).astype(np.float32),
        "frequency": rng.uniform(0.05, 0.5, (S, F)).astype(np.float32),
        "phase": rng.uniform(0, 6.28, (S, F)).astype(np.float32),
        "tension": rng.uniform(0, 1, (S, T, F)).astype(np.float32),
    }


ATTRS = {"split": "train", "fps": 8.0, "seed": 3, "geometry": {"length_mm": 103.0}}


@pytest.fixture
def store(tmp_path):
    path = tmp_path / "train.zarr"
    write_store(path, _arrays(), ATTRS, chunk_samples=4)
    return path


def test_round_trip_shapes_dtypes_and_attrs(store):
    ds = open_store(store)
    src = _arrays()
    for name, value in src.items():
        np.testing.assert_array_equal(getattr(ds, name), value)
    for name in REQUIRED_ARRAYS:
        assert getattr(ds, name).dtype == ARRAY_SPECS[name].dtype, name
    assert ds.positions.shape == (S, T, N, 3)
    assert ds.node_finger.tolist()[0] == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    assert ds.node_phalanx.tolist()[0] == [0, 1, 2] * 4
    np.testing.assert_array_equal(ds.node_permutation, np.tile(np.arange(N), (S, 1)))
    assert ds.complete.all()
    assert (ds.split, ds.fps, ds.n_samples, ds.n_frames, ds.n_nodes, ds.n_fingers) == (
        "train",
        8.0,
        S,
        T,
        N,
        F,
    )
    assert ds.attrs["schema_version"] == SCHEMA_VERSION
    assert ds.attrs["units"]["positions"] == "mm"
    assert ds.attrs["geometry"] == {"length_mm": 103.0}
    assert ds.config_index is None
    info = validate_store(store)
    assert (info["n_samples"], info["n_complete"]) == (S, S)


def test_dimension_names_and_sample_chunks(store):
    group = zarr.open_group(str(store), mode="r")
    assert group["positions"].metadata.dimension_names == ("sample", "frame", "node", "xyz")
    assert group["edges"].metadata.dimension_names == ("sample", "sender", "receiver")
    assert group["positions"].chunks == (4, T, N, 3)
    assert group["positions"].attrs["units"] == "mm"


def test_incremental_writes_and_completion(tmp_path):
    path = tmp_path / "inc.zarr"
    create_store(path, S, T, N, F, ATTRS, optional=("tension",), chunk_samples=2)
    with pytest.raises(StoreError, match="incomplete: 0 of 6 samples written"):
        open_store(path)
    src = _arrays()
    names = [n for n in REQUIRED_ARRAYS if n != "complete"] + ["tension"]
    full = dict(src)
    full.update(
        node_finger=np.tile(np.repeat(np.arange(F, dtype=np.int16), 3), (S, 1)),
        node_phalanx=np.tile(np.tile(np.arange(3, dtype=np.int8), F), (S, 1)),
        node_permutation=np.tile(np.arange(N, dtype=np.int16), (S, 1)),
    )
    write_samples(path, [2, 3], {n: full[n][2:4] for n in names})
    assert completed(path).tolist() == [False, False, True, True, False, False]
    with pytest.raises(StoreError, match="incomplete: 2 of 6"):
        validate_store(path)
    part = open_store(path, require_complete=False)
    np.testing.assert_array_equal(part.positions[2:4], src["positions"][2:4])
    # resume with the same arguments keeps what was written
    create_store(path, S, T, N, F, ATTRS, optional=("tension",), chunk_samples=2)
    assert completed(path).sum() == 2
    write_samples(path, [0, 1, 4, 5], {n: full[n][[0, 1, 4, 5]] for n in names})
    ds = open_store(path)
    np.testing.assert_array_equal(ds.positions, src["positions"])
    np.testing.assert_array_equal(ds.tension, src["tension"])


def test_resume_with_other_attrs_or_sizes_is_refused(tmp_path):
    path = tmp_path / "r.zarr"
    create_store(path, S, T, N, F, ATTRS, chunk_samples=2)
    with pytest.raises(StoreError, match="seed: existing 3, requested 4"):
        create_store(path, S, T, N, F, {**ATTRS, "seed": 4}, chunk_samples=2)
    with pytest.raises(StoreError, match="positions has shape"):
        create_store(path, S + 1, T, N, F, ATTRS, chunk_samples=2)
    # how a store is made (threads, workers) may change between runs
    create_store(path, S, T, N, F, {**ATTRS, "execution": {"workers": 2}}, chunk_samples=2)
    with pytest.raises(StoreError, match="exists"):
        create_store(path, S, T, N, F, ATTRS, resume=False)
    create_store(path, S, T, N, F, {**ATTRS, "seed": 4}, chunk_samples=2, overwrite=True)
    assert zarr.open_group(str(path), mode="r").attrs["seed"] == 4


def test_write_samples_rejects_bad_input(tmp_path):
    path = tmp_path / "w.zarr"
    create_store(path, S, T, N, F, ATTRS)
    src = _arrays()
    with pytest.raises(ValueError, match="missing"):
        write_samples(path, [0], {"positions": src["positions"][:1]})
    with pytest.raises(ValueError, match=r"indices must lie in 0\.\.5"):
        write_samples(path, [6], {})


def test_not_a_store(tmp_path):
    with pytest.raises(StoreError, match="no such directory"):
        open_store(tmp_path / "missing.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(StoreError, match=r"no zarr\.json"):
        open_store(tmp_path / "plain")
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w")
    with pytest.raises(StoreError, match="no schema_version"):
        validate_store(tmp_path / "other.zarr")


def test_other_schema_version(store):
    meta = json.loads((store / "zarr.json").read_text())
    meta["attributes"]["schema_version"] = SCHEMA_VERSION + 1
    (store / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match=f"schema_version {SCHEMA_VERSION + 1} is not supported"):
        open_store(store)


def test_missing_array(store):
    group = zarr.open_group(str(store), mode="r+")
    del group["edges"]
    with pytest.raises(StoreError, match=r"arrays missing: \['edges'\]"):
        open_store(store)


def test_mismatched_shapes(store):
    group = zarr.open_group(str(store), mode="r+")
    del group["actions"]
    group.create_array("actions", shape=(S, T + 1, F), dtype="float32")
    with pytest.raises(StoreError, match=r"actions has shape \(6, 8, 4\), expected \(6, 7, 4\)"):
        open_store(store)


def test_wrong_dtype(store):
    group = zarr.open_group(str(store), mode="r+")
    del group["edges"]
    group.create_array("edges", shape=(S, N, N), dtype="int32")
    with pytest.raises(StoreError, match="edges has dtype int32, expected uint8"):
        validate_store(store)


def test_nan_is_found(store):
    group = zarr.open_group(str(store), mode="r+")
    group["positions"][3, 2, 5, 1] = np.nan
    with pytest.raises(StoreError, match=r"positions has 1 NaN/inf values \(first at index"):
        open_store(store)


def test_edge_labels_and_permutations_in_range(tmp_path):
    bad = _arrays()
    bad["edges"][1, 0, 2] = 3
    with pytest.raises(StoreError, match="edges has label 3"):
        write_store(tmp_path / "e.zarr", bad, ATTRS)
    assert not (tmp_path / "e.zarr").exists()  # atomic: nothing left behind
    assert list(tmp_path.iterdir()) == []
    perm = np.tile(np.arange(N, dtype=np.int16), (S, 1))
    perm[2, 0] = 1
    with pytest.raises(StoreError, match="node_permutation row 2 is not a permutation"):
        write_store(tmp_path / "p.zarr", {**_arrays(), "node_permutation": perm}, ATTRS)


def test_write_store_validates_attrs(tmp_path):
    with pytest.raises(ValueError, match=r"attrs\['fps'\] must be a finite number > 0"):
        write_store(tmp_path / "a.zarr", _arrays(), {"split": "train", "fps": 0})
    with pytest.raises(ValueError, match=r"attrs\['split'\]"):
        write_store(tmp_path / "a.zarr", _arrays(), {"fps": 8})
    with pytest.raises(ValueError, match="set by the store"):
        write_store(tmp_path / "a.zarr", _arrays(), {**ATTRS, "schema_version": 0})
    write_store(tmp_path / "a.zarr", _arrays(), ATTRS)
    with pytest.raises(StoreError, match="exists"):
        write_store(tmp_path / "a.zarr", _arrays(), ATTRS)
    write_store(tmp_path / "a.zarr", _arrays(seed=1), ATTRS, overwrite=True)
    np.testing.assert_array_equal(
        open_store(tmp_path / "a.zarr").positions, _arrays(seed=1)["positions"]
    )
