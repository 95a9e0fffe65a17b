"""The dataset store: one zarr v3 group per split, the contract between softsim and smgraph.

One file (about 760 lines): the schema below, its validation, writing and reading are
one contract; apart, each would restate the table.

A store holds ``S`` hands (samples) of ``T`` frames, ``N`` keypoint nodes and ``F``
fingers. Every array is chunked along the sample axis and carries zarr dimension
names, so ``xarray.open_zarr(path)`` opens a store as it is.

=================  =========  ===========================  =========================================
array              dtype      shape                        meaning
=================  =========  ===========================  =========================================
positions          float32    [S, T, N, 3]                 keypoints, millimetres, hand frame
actions            float32    [S, T, F]                    cable shortening per finger, millimetres
edges              uint8      [S, N, N]                    0 none, 1 proximal-to-distal,
                                                           2 distal-to-proximal; [s, i, j] is i -> j
node_finger        int16      [S, N]                       finger (0..F-1) of each node
node_phalanx       int8       [S, N]                       0 proximal, 1 middle, 2 distal
node_permutation   int16      [S, N]                       new[:, i] = old[:, p[i]] (identity unless
                                                           the split shuffles nodes)
slots              int16      [S, F]                       dodecagon slot (0..11) of each finger,
                                                           -1 unknown
youngs_modulus     float32    [S]                          pascal, 0 unknown
poisson_ratio      float32    [S]                          1, 0 unknown
motion_family      int16      [S]                          index into attrs["motion_families"],
                                                           -1 unknown
amplitude          float32    [S, F]                       peak cable shortening, millimetres
frequency          float32    [S, F]                       hertz
phase              float32    [S, F]                       radians
complete           bool       [S]                          sample fully written (written last)
=================  =========  ===========================  =========================================

Optional arrays (present when the writer has them): ``tension`` float32 [S, T, F]
newtons, ``config_index``, ``elasticity_index``, ``draw`` int16 [S] and ``noise_std``
float32 [S] millimetres.

Group attributes always include ``schema_version``, ``split``, ``fps``, ``frames``,
``units`` and ``package_version``; writers add seed, geometry, simulator settings
and the like.

Writes are crash safe: zarr's local store writes every chunk file atomically, and
:func:`write_samples` writes the ``complete`` mask after all data arrays, so a
sample interrupted half-way is never seen as complete.

One file because it is the contract: the schema (:data:`ARRAY_SPECS`), the writers
that follow it and the validating reader that checks it stand side by side, so that
none of them can change without the others in view.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import zarr

__all__ = [
    "ARRAY_SPECS",
    "OPTIONAL_ARRAYS",
    "REQUIRED_ARRAYS",
    "SCHEMA_VERSION",
    "UNCOMPARED_ATTRS",
    "UNITS",
    "ArraySpec",
    "Dataset",
    "StoreError",
    "completed",
    "create_store",
    "default_arrays",
    "jsonable",
    "open_store",
    "store_info",
    "validate_store",
    "write_samples",
    "write_store",
]

SCHEMA_VERSION = 1
"""Version of the layout described in this module; bump on any incompatible change."""

N_SLOTS = 12
"""Finger slots on the palm's dodecagon."""

N_EDGE_TYPES = 3
"""Edge labels: 0 none, 1 proximal-to-distal, 2 distal-to-proximal."""


class StoreError(ValueError):
    """A path is not a valid store; the message names the problem."""


@dataclass(frozen=True)
class ArraySpec:
    """Name, dtype, symbolic shape and zarr dimension names of one store array."""

    name: str
    dtype: np.dtype
    shape: tuple[str, ...]  # symbols among S, T, N, F, 3
    dimension_names: tuple[str, ...]
    units: str
    description: str
    fill_value: Any = 0

    def concrete_shape(self, sizes: Mapping[str, int]) -> tuple[int, ...]:
        """The shape for sizes ``{"S": .., "T": .., "N": .., "F": ..}``."""
        return tuple(int(sizes[d]) if d in sizes else int(d) for d in self.shape)


def _spec(name, dtype, shape, dims, units, description, fill_value=0) -> ArraySpec:
    """An :class:`ArraySpec`; ``shape`` and ``dims`` as space-separated words."""
    return ArraySpec(
        name, np.dtype(dtype), tuple(shape.split()), tuple(dims.split()), units, description,
        fill_value,
    )  # fmt: skip


# name, dtype, shape, dimension names, units; description (and fill value)
ARRAY_SPECS: dict[str, ArraySpec] = {
    s.name: s
    for s in (
        _spec("positions", "float32", "S T N 3", "sample frame node xyz", "mm",
              "keypoint positions in the hand frame"),
        _spec("actions", "float32", "S T F", "sample frame finger", "mm",
              "cable shortening per finger; actions[:, t] is the command at frame t"),
        _spec("edges", "uint8", "S N N", "sample sender receiver", "1",
              "edge labels: 0 none, 1 proximal-to-distal, 2 distal-to-proximal; "
              "[s, i, j] is i -> j"),
        _spec("node_finger", "int16", "S N", "sample node", "1",
              "finger index of each node"),
        _spec("node_phalanx", "int8", "S N", "sample node", "1",
              "phalanx of each node: 0 proximal, 1 middle, 2 distal"),
        _spec("node_permutation", "int16", "S N", "sample node", "1",
              "node order applied to the sample: new[:, i] = old[:, p[i]]"),
        _spec("slots", "int16", "S F", "sample finger", "1",
              "dodecagon slot (0..11) of each finger, -1 unknown", -1),
        _spec("youngs_modulus", "float32", "S", "sample", "Pa",
              "Young's modulus of the fingers, 0 unknown"),
        _spec("poisson_ratio", "float32", "S", "sample", "1",
              "Poisson ratio of the fingers, 0 unknown"),
        _spec("motion_family", "int16", "S", "sample", "1",
              "index into attrs['motion_families'], -1 unknown", -1),
        _spec("amplitude", "float32", "S F", "sample finger", "mm",
              "peak cable shortening of each finger's motion"),
        _spec("frequency", "float32", "S F", "sample finger", "Hz",
              "base frequency of each finger's motion"),
        _spec("phase", "float32", "S F", "sample finger", "rad",
              "phase of each finger's motion"),
        _spec("complete", "bool", "S", "sample", "1",
              "sample fully written", False),
        _spec("tension", "float32", "S T F", "sample frame finger", "N",
              "cable tension per finger"),
        _spec("config_index", "int16", "S", "sample", "1",
              "index of the hand configuration in attrs['configurations']", -1),
        _spec("elasticity_index", "int16", "S", "sample", "1",
              "index of the elasticity in attrs['elasticities']", -1),
        _spec("draw", "int16", "S", "sample", "1",
              "index of the random draw of motion parameters", -1),
        _spec("noise_std", "float32", "S", "sample", "mm",
              "standard deviation of the Gaussian noise added to positions"),
    )
}  # fmt: skip

REQUIRED_ARRAYS: tuple[str, ...] = (
    "positions",
    "actions",
    "edges",
    "node_finger",
    "node_phalanx",
    "node_permutation",
    "slots",
    "youngs_modulus",
    "poisson_ratio",
    "motion_family",
    "amplitude",
    "frequency",
    "phase",
    "complete",
)
OPTIONAL_ARRAYS: tuple[str, ...] = (
    "tension",
    "config_index",
    "elasticity_index",
    "draw",
    "noise_std",
)

UNITS: dict[str, str] = {name: spec.units for name, spec in ARRAY_SPECS.items()}

_RESERVED_ATTRS = ("schema_version", "frames", "units", "package_version")

UNCOMPARED_ATTRS: tuple[str, ...] = ("package_version", "execution")
"""Attributes that may differ when a store is resumed: the package version and
``execution`` (how a store was made: device, threads, workers, batch sizes; nothing
that changes its content)."""


def _package_version() -> str:
    try:
        return version("smgraph")
    except PackageNotFoundError:
        return "0.0.0+unknown"


@dataclass
class Dataset:
    """A whole split loaded into memory (shapes as in the module docstring)."""

    positions: np.ndarray
    actions: np.ndarray
    edges: np.ndarray
    node_finger: np.ndarray
    node_phalanx: np.ndarray
    node_permutation: np.ndarray
    slots: np.ndarray
    youngs_modulus: np.ndarray
    poisson_ratio: np.ndarray
    motion_family: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    complete: np.ndarray
    attrs: dict[str, Any] = field(default_factory=dict)
    tension: np.ndarray | None = None
    config_index: np.ndarray | None = None
    elasticity_index: np.ndarray | None = None
    draw: np.ndarray | None = None
    noise_std: np.ndarray | None = None

    @property
    def split(self) -> str:
        return str(self.attrs["split"])

    @property
    def fps(self) -> float:
        return float(self.attrs["fps"])

    @property
    def n_samples(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_nodes(self) -> int:
        return int(self.positions.shape[2])

    @property
    def n_fingers(self) -> int:
        return int(self.actions.shape[2])

    def arrays(self) -> dict[str, np.ndarray]:
        """All arrays present, by store name."""
        names = REQUIRED_ARRAYS + OPTIONAL_ARRAYS
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


# ---------------------------------------------------------------------------- helpers


def _sizes(n_samples: int, n_frames: int, n_nodes: int, n_fingers: int) -> dict[str, int]:
    for name, value, low in (
        ("n_samples", n_samples, 1),
        ("n_frames", n_frames, 1),
        ("n_nodes", n_nodes, 1),
        ("n_fingers", n_fingers, 1),
    ):
        if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if n_nodes > np.iinfo(np.int16).max:
        raise ValueError(f"n_nodes must be <= {np.iinfo(np.int16).max}, got {n_nodes}")
    return {"S": int(n_samples), "T": int(n_frames), "N": int(n_nodes), "F": int(n_fingers)}


def _default_chunk(n_frames: int, n_nodes: int) -> int:
    """Samples per chunk: about 2 MB of positions per chunk."""
    per_sample = max(1, n_frames * n_nodes * 3 * 4)
    return max(1, (2 << 20) // per_sample)


def default_arrays(
    n_samples: int, n_nodes: int, n_fingers: int, names: Iterable[str] | None = None
) -> dict[str, np.ndarray]:
    """Defaults for the descriptive arrays: 3 consecutive nodes per finger, identity
    permutation, unknown slots / elasticity / motion (see the module docstring)."""
    sizes = {"S": n_samples, "N": n_nodes, "F": n_fingers}
    out: dict[str, np.ndarray] = {}
    wanted = set(names) if names is not None else None
    node = np.arange(n_nodes)
    for name in (
        "node_finger",
        "node_phalanx",
        "node_permutation",
        "slots",
        "youngs_modulus",
        "poisson_ratio",
        "motion_family",
        "amplitude",
        "frequency",
        "phase",
        "complete",
    ):
        if wanted is not None and name not in wanted:
            continue
        spec = ARRAY_SPECS[name]
        if name == "node_finger":
            if n_nodes != 3 * n_fingers:
                raise ValueError(
                    f"node_finger must be given when n_nodes ({n_nodes}) != 3 * n_fingers "
                    f"({3 * n_fingers})"
                )
            row = node // 3
        elif name == "node_phalanx":
            row = node % 3
        elif name == "node_permutation":
            row = node
        elif name == "complete":
            out[name] = np.ones(n_samples, dtype=bool)
            continue
        else:
            out[name] = np.full(spec.concrete_shape(sizes), spec.fill_value, dtype=spec.dtype)
            continue
        out[name] = np.broadcast_to(row.astype(spec.dtype), (n_samples, n_nodes)).copy()
    return out


def _open_group(path_or_group: str | os.PathLike | zarr.Group, mode: str) -> zarr.Group:
    if isinstance(path_or_group, zarr.Group):
        return path_or_group
    path = Path(path_or_group)
    if not path.exists():
        raise StoreError(f"{path}: not a store (no such directory)")
    if not (path / "zarr.json").is_file():
        raise StoreError(f"{path}: not a store (no zarr.json: not a zarr v3 group)")
    try:
        group = zarr.open_group(str(path), mode=mode, zarr_format=3)
    except Exception as exc:  # zarr raises several types for unreadable metadata
        raise StoreError(f"{path}: not a store ({type(exc).__name__}: {exc})") from exc
    return group


def _where(group: zarr.Group) -> str:
    return str(getattr(group.store, "root", group.store))


def _check_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    attrs = dict(attrs)
    for key in _RESERVED_ATTRS:
        if key in attrs:
            raise ValueError(f"attrs[{key!r}] is set by the store; do not pass it")
    split = attrs.get("split")
    if not isinstance(split, str) or not split:
        raise ValueError(f"attrs['split'] must be a non-empty string, got {split!r}")
    fps = attrs.get("fps")
    if (
        isinstance(fps, bool)
        or not isinstance(fps, int | float)
        or not np.isfinite(fps)
        or fps <= 0
    ):
        raise ValueError(f"attrs['fps'] must be a finite number > 0, got {fps!r}")
    return attrs


def _full_attrs(attrs: Mapping[str, Any], n_frames: int) -> dict[str, Any]:
    full = _check_attrs(attrs)
    full["fps"] = float(full["fps"])
    full["schema_version"] = SCHEMA_VERSION
    full["frames"] = int(n_frames)
    full["units"] = dict(UNITS)
    full["package_version"] = _package_version()
    return jsonable(full)


def jsonable(value: Any) -> Any:
    """Attributes as plain JSON types: dataclass instances -> dicts of their fields,
    mappings -> dicts with string keys, tuples and arrays -> lists, numpy scalars ->
    python; anything else as it is."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def _create_arrays(
    group: zarr.Group, sizes: Mapping[str, int], names: Iterable[str], chunk_samples: int
) -> None:
    for name in names:
        spec = ARRAY_SPECS[name]
        shape = spec.concrete_shape(sizes)
        chunks = (min(chunk_samples, shape[0]), *shape[1:])
        group.create_array(
            name,
            shape=shape,
            dtype=spec.dtype,
            chunks=chunks,
            fill_value=spec.fill_value,
            dimension_names=spec.dimension_names,
            attributes={"units": spec.units, "description": spec.description},
        )


# ------------------------------------------------------------------------------ write


def create_store(
    path: str | os.PathLike,
    n_samples: int,
    n_frames: int,
    n_nodes: int,
    n_fingers: int,
    attrs: Mapping[str, Any],
    resume: bool = True,
    *,
    optional: Iterable[str] = (),
    chunk_samples: int | None = None,
    overwrite: bool = False,
) -> zarr.Group:
    """Create an empty store (every sample incomplete) to fill with :func:`write_samples`.

    With ``resume`` and an existing store of the same sizes, arrays and attrs, the
    existing store is returned as it is (its completed samples kept). A store that
    differs raises :class:`StoreError` naming the differences, unless ``overwrite``
    (which deletes it first). ``optional`` names extra arrays from
    :data:`OPTIONAL_ARRAYS`; ``chunk_samples`` is the chunk length along samples.
    """
    sizes = _sizes(n_samples, n_frames, n_nodes, n_fingers)
    optional = tuple(optional)
    for name in optional:
        if name not in OPTIONAL_ARRAYS:
            raise ValueError(f"optional array {name!r} unknown; allowed: {OPTIONAL_ARRAYS}")
    if chunk_samples is None:
        chunk_samples = _default_chunk(n_frames, n_nodes)
    if isinstance(chunk_samples, bool) or not isinstance(chunk_samples, int) or chunk_samples < 1:
        raise ValueError(f"chunk_samples must be an integer >= 1, got {chunk_samples!r}")
    full = _full_attrs(attrs, n_frames)
    full["chunk_samples"] = int(min(chunk_samples, n_samples))
    path = Path(path)
    if path.exists():
        if overwrite:
            shutil.rmtree(path)
        elif resume:
            group = _open_group(path, mode="r+")
            _check_same(group, sizes, REQUIRED_ARRAYS + optional, full)
            return group
        else:
            raise StoreError(f"{path}: exists; pass resume=True to continue it or overwrite=True")
    path.parent.mkdir(parents=True, exist_ok=True)
    # Built in a temporary sibling and renamed: an interrupted creation leaves no
    # half-made store at ``path`` (only a hidden ``.<name>.*.tmp`` folder).
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        group = zarr.open_group(str(tmp / "store.zarr"), mode="w-", zarr_format=3)
        _create_arrays(group, sizes, REQUIRED_ARRAYS + optional, chunk_samples)
        group.attrs.update(full)
        os.replace(tmp / "store.zarr", path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return zarr.open_group(str(path), mode="r+", zarr_format=3)


def _check_same(
    group: zarr.Group, sizes: Mapping[str, int], names: tuple[str, ...], attrs: Mapping[str, Any]
) -> None:
    where = _where(group)
    have = dict(group.attrs)
    if have.get("schema_version") != SCHEMA_VERSION:
        raise StoreError(
            f"{where}: schema_version {have.get('schema_version')!r} != {SCHEMA_VERSION}; "
            "cannot resume, overwrite it"
        )
    present = set(group.array_keys())
    if set(names) != present:
        raise StoreError(
            f"{where}: arrays differ from the requested store "
            f"(existing {sorted(present)}, requested {sorted(names)}); cannot resume"
        )
    for name in names:
        shape = ARRAY_SPECS[name].concrete_shape(sizes)
        if tuple(group[name].shape) != shape:
            raise StoreError(
                f"{where}: {name} has shape {tuple(group[name].shape)}, requested {shape}; "
                "cannot resume"
            )
    keys = (set(have) | set(attrs)) - set(UNCOMPARED_ATTRS)
    diff = sorted(k for k in keys if have.get(k) != attrs.get(k))
    if diff:
        detail = "; ".join(
            f"{k}: existing {have.get(k)!r}, requested {attrs.get(k)!r}" for k in diff
        )
        raise StoreError(f"{where}: attributes differ from the existing store ({detail})")


def completed(path_or_group: str | os.PathLike | zarr.Group) -> np.ndarray:
    """The completion mask, bool [S]."""
    group = _open_group(path_or_group, mode="r")
    if "complete" not in set(group.array_keys()):
        raise StoreError(f"{_where(group)}: not a store (array 'complete' missing)")
    return np.asarray(group["complete"][:], dtype=bool)


def write_samples(
    path_or_group: str | os.PathLike | zarr.Group,
    indices: np.ndarray | Iterable[int] | slice,
    arrays: Mapping[str, np.ndarray],
) -> None:
    """Write samples ``indices`` of every array (each [len(indices), ...]) and then mark
    them complete. All arrays of the store except ``complete`` must be given; writing
    whole chunks (multiples of attrs["chunk_samples"]) keeps each chunk file atomic."""
    group = _open_group(path_or_group, mode="r+")
    n_samples = group["complete"].shape[0]
    if isinstance(indices, slice):
        idx = np.arange(n_samples)[indices]
    else:
        idx = np.asarray(list(indices) if not isinstance(indices, np.ndarray) else indices)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"indices must be a non-empty 1-d sequence of integers, got {idx!r}")
    if idx.min() < 0 or idx.max() >= n_samples:
        raise ValueError(f"indices must lie in 0..{n_samples - 1}, got {idx.min()}..{idx.max()}")
    if np.unique(idx).size != idx.size:
        raise ValueError("indices must not repeat")
    names = [n for n in group.array_keys() if n != "complete"]
    missing = sorted(set(names) - set(arrays))
    extra = sorted(set(arrays) - set(names))
    if missing or extra:
        raise ValueError(
            f"arrays must be exactly the store's: missing {missing}, unexpected {extra}"
        )
    prepared = {}
    for name in names:
        spec = ARRAY_SPECS[name]
        target = (idx.size, *group[name].shape[1:])
        value = np.asarray(arrays[name])
        if value.shape != target:
            raise ValueError(f"arrays[{name!r}] must have shape {target}, got {value.shape}")
        prepared[name] = value.astype(spec.dtype, copy=False)
        _check_values(name, prepared[name], group[name].shape, str(name))
    contiguous = bool(np.all(np.diff(idx) == 1))
    for name in names:
        if contiguous:
            group[name][int(idx[0]) : int(idx[-1]) + 1] = prepared[name]
        else:
            group[name].set_orthogonal_selection((idx,), prepared[name])
    if contiguous:
        group["complete"][int(idx[0]) : int(idx[-1]) + 1] = True
    else:
        group["complete"].set_orthogonal_selection((idx,), np.ones(idx.size, dtype=bool))


def write_store(
    path: str | os.PathLike,
    arrays: Mapping[str, np.ndarray],
    attrs: Mapping[str, Any],
    *,
    chunk_samples: int | None = None,
    overwrite: bool = False,
) -> None:
    """Write a whole store at once, atomically (a temporary sibling directory renamed).

    ``positions``, ``actions`` and ``edges`` are required; the other required arrays
    default as in :func:`default_arrays`; optional arrays are written when given.
    """
    path = Path(path)
    for name in ("positions", "actions", "edges"):
        if name not in arrays:
            raise ValueError(f"arrays[{name!r}] is required")
    unknown = sorted(set(arrays) - set(ARRAY_SPECS))
    if unknown:
        raise ValueError(f"unknown arrays {unknown}; allowed: {sorted(ARRAY_SPECS)}")
    pos = np.asarray(arrays["positions"])
    act = np.asarray(arrays["actions"])
    if pos.ndim != 4 or pos.shape[-1] != 3:
        raise ValueError(f"positions must have shape [S, T, N, 3], got {pos.shape}")
    if act.ndim != 3:
        raise ValueError(f"actions must have shape [S, T, F], got {act.shape}")
    n_samples, n_frames, n_nodes, _ = pos.shape
    n_fingers = act.shape[2]
    full = dict(arrays)
    missing = [n for n in REQUIRED_ARRAYS if n not in full]
    if missing:
        full.update(default_arrays(n_samples, n_nodes, n_fingers, missing))
    if path.exists() and not overwrite:
        raise StoreError(f"{path}: exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        target = tmp / "store.zarr"
        optional = [n for n in OPTIONAL_ARRAYS if n in full]
        group = create_store(
            target,
            int(n_samples),
            int(n_frames),
            int(n_nodes),
            int(n_fingers),
            attrs,
            resume=False,
            optional=optional,
            chunk_samples=chunk_samples,
        )
        complete = np.asarray(full.pop("complete"), dtype=bool)
        if complete.shape != (n_samples,):
            raise ValueError(f"complete must have shape ({n_samples},), got {complete.shape}")
        write_samples(group, np.arange(n_samples), full)
        if not complete.all():
            group["complete"][:] = complete
        if path.exists():
            shutil.rmtree(path)
        os.replace(target, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ------------------------------------------------------------------------- validation


def _check_values(name: str, value: np.ndarray, shape: tuple[int, ...], where: str) -> None:
    """Value-range checks of one array (raises StoreError)."""
    n_nodes = shape[1] if name in ("node_finger", "node_phalanx", "node_permutation") else None
    if value.dtype.kind == "f":
        bad = ~np.isfinite(value)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            raise StoreError(
                f"{where}: {name} has {int(bad.sum())} NaN/inf values (first at index {first})"
            )
    if value.size == 0:
        return
    if name == "edges":
        if value.max() >= N_EDGE_TYPES:
            raise StoreError(f"{where}: edges has label {int(value.max())}; allowed 0..2")
        diag = np.diagonal(value, axis1=1, axis2=2)
        if diag.any():
            raise StoreError(f"{where}: edges has self-loops (non-zero diagonal)")
    elif name == "node_phalanx":
        if value.min() < 0 or value.max() > 2:
            raise StoreError(f"{where}: node_phalanx outside 0..2")
    elif name == "node_permutation":
        ok = np.sort(value, axis=1) == np.arange(n_nodes)
        if not ok.all():
            row = int(np.argwhere(~ok.all(axis=1))[0, 0])
            raise StoreError(f"{where}: node_permutation row {row} is not a permutation")
    elif name == "slots":
        if value.min() < -1 or value.max() >= N_SLOTS:
            raise StoreError(f"{where}: slots outside -1..{N_SLOTS - 1}")
    elif name == "motion_family" and value.min() < -1:
        raise StoreError(f"{where}: motion_family below -1")
    elif name in ("youngs_modulus", "poisson_ratio", "amplitude", "frequency", "noise_std"):
        if value.min() < 0:
            raise StoreError(f"{where}: {name} has negative values")


def _load(group: zarr.Group, name: str, where: str) -> np.ndarray:
    try:
        return np.asarray(group[name][...])
    except Exception as exc:  # a corrupt chunk
        raise StoreError(f"{where}: array {name} unreadable ({type(exc).__name__}: {exc})") from exc


def _check_schema(attrs: Mapping[str, Any], where: str) -> None:
    if "schema_version" not in attrs:
        raise StoreError(f"{where}: not a store (no schema_version attribute)")
    if attrs["schema_version"] != SCHEMA_VERSION:
        raise StoreError(
            f"{where}: schema_version {attrs['schema_version']!r} is not supported "
            f"(this software reads version {SCHEMA_VERSION})"
        )


def _validate(group: zarr.Group, require_complete: bool) -> dict[str, np.ndarray]:
    where = _where(group)
    attrs = dict(group.attrs)
    _check_schema(attrs, where)
    for key in ("split", "fps", "frames"):
        if key not in attrs:
            raise StoreError(f"{where}: attribute {key!r} missing")
    present = set(group.array_keys())
    missing = [n for n in REQUIRED_ARRAYS if n not in present]
    if missing:
        raise StoreError(f"{where}: arrays missing: {missing}")
    unknown = sorted(present - set(ARRAY_SPECS))
    if unknown:
        raise StoreError(f"{where}: unknown arrays {unknown}")
    pos = group["positions"]
    act = group["actions"]
    if len(pos.shape) != 4 or pos.shape[3] != 3:
        raise StoreError(f"{where}: positions has shape {pos.shape}, expected [S, T, N, 3]")
    if len(act.shape) != 3:
        raise StoreError(f"{where}: actions has shape {act.shape}, expected [S, T, F]")
    sizes = {"S": pos.shape[0], "T": pos.shape[1], "N": pos.shape[2], "F": act.shape[2]}
    if attrs["frames"] != sizes["T"]:
        raise StoreError(
            f"{where}: attrs frames {attrs['frames']} != positions frames {sizes['T']}"
        )
    for name in sorted(present):
        spec = ARRAY_SPECS[name]
        arr = group[name]
        expected = spec.concrete_shape(sizes)
        if tuple(arr.shape) != expected:
            raise StoreError(
                f"{where}: {name} has shape {tuple(arr.shape)}, expected {expected} "
                f"(S={sizes['S']}, T={sizes['T']}, N={sizes['N']}, F={sizes['F']})"
            )
        if np.dtype(arr.dtype) != spec.dtype:
            raise StoreError(f"{where}: {name} has dtype {arr.dtype}, expected {spec.dtype}")
    data = {name: _load(group, name, where) for name in present}
    complete = data["complete"]
    if require_complete and not complete.all():
        raise StoreError(
            f"{where}: incomplete: {int(complete.sum())} of {complete.size} samples written"
        )
    # Boolean indexing copies: only an unfinished store needs it.
    done = complete.all()
    for name, value in data.items():
        if name == "complete":
            continue
        _check_values(name, value if done else value[complete], group[name].shape, where)
    nf = data["node_finger"] if done else data["node_finger"][complete]
    if nf.size and (nf.min() < 0 or nf.max() >= sizes["F"]):
        raise StoreError(f"{where}: node_finger outside 0..{sizes['F'] - 1}")
    return data


def validate_store(path: str | os.PathLike, require_complete: bool = True) -> dict[str, Any]:
    """Check that ``path`` is a store of this schema version: every array present with
    consistent shapes and dtypes, no NaN/inf, labels in range and (with
    ``require_complete``) every sample written. Returns the attributes plus the sizes
    ``n_samples``, ``n_frames``, ``n_nodes``, ``n_fingers`` and ``n_complete``; raises
    :class:`StoreError` naming the first problem found."""
    group = _open_group(path, mode="r")
    data = _validate(group, require_complete)
    info = dict(group.attrs)
    s, t, n, _ = data["positions"].shape
    info.update(
        n_samples=s,
        n_frames=t,
        n_nodes=n,
        n_fingers=data["actions"].shape[2],
        n_complete=int(data["complete"].sum()),
    )
    return info


def store_info(path: str | os.PathLike) -> dict[str, Any]:
    """The attributes and sizes of a store from its metadata alone, no array read:
    the group attributes plus ``n_samples``, ``n_frames``, ``n_nodes`` and
    ``n_fingers``. Raises :class:`StoreError` for a directory that is not a store of
    this schema version (the arrays themselves are checked by :func:`validate_store`)."""
    group = _open_group(path, mode="r")
    where = _where(group)
    info = dict(group.attrs)
    _check_schema(info, where)
    shapes = {}
    for name in ("positions", "actions"):
        try:
            shapes[name] = tuple(int(x) for x in group[name].shape)
        except KeyError:
            raise StoreError(f"{where}: arrays missing: [{name!r}]") from None
    s, t, n = shapes["positions"][:3]
    info.update(n_samples=s, n_frames=t, n_nodes=n, n_fingers=shapes["actions"][-1])
    return info


def open_store(path: str | os.PathLike, require_complete: bool = True) -> Dataset:
    """Load and validate a whole store. With ``require_complete=False`` an unfinished
    store opens too: all S rows are returned and ``Dataset.complete`` tells which are
    written (the others hold fill values)."""
    group = _open_group(path, mode="r")
    data = _validate(group, require_complete)
    return Dataset(attrs=dict(group.attrs), **data)
