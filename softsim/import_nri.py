"""Import NRI-style ``.npy`` datasets (such as the authors' SOFA soft-hand data) as stores.

Input, for each split name ``X`` found in the directory:

- ``loc_X{suffix}.npy``   float [S, T, D, N]  node positions (D = 3 coordinates)
- ``vel_X{suffix}.npy``   float [S, T, C, N]  extra per-node channels; in the soft-hand
  data they hold the cable actuation of each node's finger
- ``edges_X{suffix}.npy`` int [S, N, N] (or [S, N*N])  ground-truth edges, binary
  (0/1) or already typed (0 none, 1 proximal-to-distal, 2 distal-to-proximal), in
  NRI's order: ``edges[s, i, j]`` labels the edge j -> i (NRI's ``rel_rec`` takes the
  row, ``rel_send`` the column). Stores keep ``edges[s, i, j]`` for i -> j, so the
  importer transposes (a no-op for the symmetric binary soft-hand edges).

Output: one store per split (``OUT/<name>.zarr``, see :mod:`softsim.store`) with
positions in millimetres ([S, T, N, 3]), per-finger actions [S, T, F] (the chosen
``vel`` channel reduced over each finger's nodes), typed edges, and node labels.
Parameters the NRI files do not carry are stored as "unknown" (Young's modulus and
Poisson ratio 0, motion family and slots -1, frequency and phase 0); ``amplitude``
is each finger's largest action of the trial.

Example::

    python -m softsim.import_nri ~/nri_data --suffix _softtt --out data/ \\
        --split test=test_base --position-scale 1.0
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softsim.store import StoreError, write_store

__all__ = ["ImportConfig", "find_splits", "import_split", "load_nri_split", "main"]


@dataclass(frozen=True)
class ImportConfig:
    """How to read an NRI-style set.

    Attributes:
        suffix: file name suffix after the split name (e.g. ``"_softtt"``).
        position_scale: factor from the file's position unit to millimetres (> 0).
        action_channel: the ``vel`` channel holding the actuation (>= 0).
        action_scale: factor from the action unit to millimetres (> 0).
        action_reduce: ``"mean"`` or ``"first"``: how a finger's per-node actions
            become one value per finger.
        node_finger: finger of every node; empty means 3 consecutive nodes per finger.
        node_phalanx: phalanx of every node; empty means 0, 1, 2 repeating.
        edge_labels: ``"auto"`` (binary if no label exceeds 1), ``"binary"`` or
            ``"typed"``; binary edges get type 1 when the sender's phalanx is
            nearer the base than the receiver's, else 2.
        fps: frame rate of the data (Hz, > 0).
        split_map: input split name -> output split name (others keep their name).
    """

    suffix: str = ""
    position_scale: float = 1.0
    action_channel: int = 0
    action_scale: float = 1.0
    action_reduce: str = "mean"
    node_finger: tuple[int, ...] = ()
    node_phalanx: tuple[int, ...] = ()
    edge_labels: str = "auto"
    fps: float = 8.0
    split_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("position_scale", "action_scale", "fps"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        if self.action_channel < 0:
            raise ValueError(f"action_channel must be >= 0, got {self.action_channel}")
        if self.action_reduce not in ("mean", "first"):
            raise ValueError(f"action_reduce must be 'mean' or 'first', got {self.action_reduce!r}")
        if self.edge_labels not in ("auto", "binary", "typed"):
            raise ValueError(
                f"edge_labels must be 'auto', 'binary' or 'typed', got {self.edge_labels!r}"
            )


def _files(directory: Path, split: str, suffix: str) -> dict[str, Path]:
    return {kind: directory / f"{kind}_{split}{suffix}.npy" for kind in ("loc", "vel", "edges")}


def find_splits(directory: str | Path, suffix: str = "") -> list[str]:
    """Split names ``X`` of the ``loc_X{suffix}.npy`` files in ``directory``, sorted."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a directory")
    pattern = re.compile(rf"^loc_(.+){re.escape(suffix)}\.npy$")
    names = sorted(m.group(1) for p in directory.iterdir() if (m := pattern.match(p.name)))
    if not names:
        raise FileNotFoundError(f"{directory}: no loc_*{suffix}.npy files")
    return names


def _node_labels(n_nodes: int, cfg: ImportConfig) -> tuple[np.ndarray, np.ndarray, int]:
    if cfg.node_finger:
        finger = np.asarray(cfg.node_finger, dtype=np.int64)
        if finger.shape != (n_nodes,):
            raise ValueError(f"node_finger has {finger.size} entries, the data has {n_nodes} nodes")
    else:
        if n_nodes % 3:
            raise ValueError(
                f"{n_nodes} nodes is not a multiple of 3: pass node_finger to map nodes to fingers"
            )
        finger = np.arange(n_nodes) // 3
    n_fingers = int(finger.max()) + 1
    if finger.min() < 0 or set(np.unique(finger)) != set(range(n_fingers)):
        raise ValueError(f"node_finger must use every finger 0..F-1, got {finger.tolist()}")
    if cfg.node_phalanx:
        phalanx = np.asarray(cfg.node_phalanx, dtype=np.int64)
        if phalanx.shape != (n_nodes,):
            raise ValueError(
                f"node_phalanx has {phalanx.size} entries, the data has {n_nodes} nodes"
            )
        if phalanx.min() < 0 or phalanx.max() > 2:
            raise ValueError(f"node_phalanx must be in 0..2, got {phalanx.tolist()}")
    else:
        phalanx = np.zeros(n_nodes, dtype=np.int64)
        for f in range(n_fingers):
            nodes = np.flatnonzero(finger == f)
            phalanx[nodes] = np.arange(nodes.size) % 3
    return finger, phalanx, n_fingers


def _typed_edges(edges: np.ndarray, phalanx: np.ndarray, mode: str) -> np.ndarray:
    top = int(edges.max()) if edges.size else 0
    if edges.min() < 0 or top > 2:
        raise ValueError(f"edges must hold labels 0..2, found {int(edges.min())}..{top}")
    binary = mode == "binary" or (mode == "auto" and top <= 1)
    if not binary:
        return edges.astype(np.uint8)
    if top > 1:
        raise ValueError("edge_labels='binary' but edges hold label 2")
    forward = (phalanx[:, None] < phalanx[None, :]).astype(np.uint8)
    typed = np.where(edges > 0, np.where(forward[None], 1, 2), 0).astype(np.uint8)
    return typed


def load_nri_split(
    directory: str | Path, split: str, cfg: ImportConfig
) -> tuple[dict[str, np.ndarray], dict]:
    """Read one NRI split and convert it to store arrays and attributes."""
    directory = Path(directory)
    files = _files(directory, split, cfg.suffix)
    for kind, path in files.items():
        if not path.is_file():
            raise FileNotFoundError(f"split {split!r}: {kind} file {path} is missing")
    loc = np.load(files["loc"], mmap_mode="r")
    vel = np.load(files["vel"], mmap_mode="r")
    edges = np.asarray(np.load(files["edges"]))
    if loc.ndim != 4 or loc.shape[2] != 3:
        raise ValueError(f"{files['loc'].name}: expected shape [S, T, 3, N], got {loc.shape}")
    s, t, _, n = loc.shape
    if vel.ndim != 4 or vel.shape[:2] != (s, t) or vel.shape[3] != n:
        raise ValueError(
            f"{files['vel'].name}: expected shape [{s}, {t}, C, {n}] to match "
            f"{files['loc'].name}, got {vel.shape}"
        )
    if cfg.action_channel >= vel.shape[2]:
        raise ValueError(
            f"action_channel {cfg.action_channel} out of range: {files['vel'].name} has "
            f"{vel.shape[2]} channels"
        )
    if edges.ndim == 2 and edges.shape == (s, n * n):
        edges = edges.reshape(s, n, n)
    if edges.shape != (s, n, n):
        raise ValueError(
            f"{files['edges'].name}: expected shape [{s}, {n}, {n}] (or [{s}, {n * n}]), "
            f"got {edges.shape}"
        )
    if not np.issubdtype(edges.dtype, np.integer):
        if not np.array_equal(edges, np.round(edges)):
            raise ValueError(f"{files['edges'].name}: edge labels must be integers")
        edges = edges.astype(np.int64)
    edges = np.swapaxes(edges, 1, 2)  # NRI: row = receiver; store: row = sender
    finger, phalanx, n_fingers = _node_labels(n, cfg)
    positions = (np.transpose(loc, (0, 1, 3, 2)) * cfg.position_scale).astype(np.float32)
    node_act = np.asarray(vel[:, :, cfg.action_channel, :], dtype=np.float64) * cfg.action_scale
    actions = np.empty((s, t, n_fingers), dtype=np.float32)
    for f in range(n_fingers):
        nodes = np.flatnonzero(finger == f)
        if cfg.action_reduce == "first":
            actions[:, :, f] = node_act[:, :, nodes[0]]
        else:
            actions[:, :, f] = node_act[:, :, nodes].mean(axis=2)
    diag = np.arange(n)
    if edges[:, diag, diag].any():
        raise ValueError(f"{files['edges'].name}: edges has self-loops (non-zero diagonal)")
    arrays = {
        "positions": positions,
        "actions": actions,
        "edges": _typed_edges(edges, phalanx, cfg.edge_labels),
        "node_finger": np.broadcast_to(finger.astype(np.int16), (s, n)).copy(),
        "node_phalanx": np.broadcast_to(phalanx.astype(np.int8), (s, n)).copy(),
        "amplitude": np.maximum(actions.max(axis=1), 0.0),
    }
    attrs = {
        "split": cfg.split_map.get(split, split),
        "fps": float(cfg.fps),
        "source": {
            "format": "nri",
            "directory": str(directory.resolve()),
            "split": split,
            "files": {k: p.name for k, p in files.items()},
            "position_scale": cfg.position_scale,
            "action_channel": cfg.action_channel,
            "action_scale": cfg.action_scale,
            "action_reduce": cfg.action_reduce,
            "edge_labels": cfg.edge_labels,
        },
        "motion_families": [],
    }
    return arrays, attrs


def import_split(
    directory: str | Path, split: str, out: str | Path, cfg: ImportConfig, overwrite: bool = False
) -> Path:
    """Convert one split and write ``out/<output name>.zarr``; returns the store path."""
    arrays, attrs = load_nri_split(directory, split, cfg)
    path = Path(out) / f"{attrs['split']}.zarr"
    write_store(path, arrays, attrs, overwrite=overwrite)
    return path


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from exc


def _mapping(text: str) -> tuple[str, str]:
    if text.count("=") != 1 or not all(text.split("=")):
        raise argparse.ArgumentTypeError(f"expected IN=OUT (e.g. test=test_base), got {text!r}")
    a, b = text.split("=")
    return a, b


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.import_nri --help``)."""
    p = argparse.ArgumentParser(
        prog="python -m softsim.import_nri",
        description="Convert NRI-style loc/vel/edges .npy files into smgraph zarr stores.",
    )
    p.add_argument("directory", type=Path, help="folder with loc_*/vel_*/edges_* .npy files")
    p.add_argument("--suffix", default="", help="file name suffix after the split name")
    p.add_argument("--out", type=Path, default=Path("data"), help="output folder (default data/)")
    p.add_argument("--splits", nargs="*", default=None, help="input splits (default: all found)")
    p.add_argument(
        "--split", dest="split_map", type=_mapping, action="append", default=[],
        metavar="IN=OUT", help="rename a split, e.g. test=test_base (repeatable)",
    )  # fmt: skip
    p.add_argument("--position-scale", type=float, default=1.0, help="factor to millimetres")
    p.add_argument("--action-channel", type=int, default=0, help="vel channel of the actuation")
    p.add_argument("--action-scale", type=float, default=1.0, help="factor to millimetres")
    p.add_argument("--action-reduce", choices=("mean", "first"), default="mean")
    p.add_argument("--node-finger", type=_int_list, default=(), help="finger of each node")
    p.add_argument("--node-phalanx", type=_int_list, default=(), help="phalanx of each node")
    p.add_argument("--edge-labels", choices=("auto", "binary", "typed"), default="auto")
    p.add_argument("--fps", type=float, default=8.0, help="frame rate of the data (Hz)")
    p.add_argument("--overwrite", action="store_true", help="replace existing stores")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see ``--help``)."""
    p = build_parser()
    args = p.parse_args(argv)
    try:
        cfg = ImportConfig(
            suffix=args.suffix,
            position_scale=args.position_scale,
            action_channel=args.action_channel,
            action_scale=args.action_scale,
            action_reduce=args.action_reduce,
            node_finger=args.node_finger,
            node_phalanx=args.node_phalanx,
            edge_labels=args.edge_labels,
            fps=args.fps,
            split_map=dict(args.split_map),
        )
        splits = args.splits if args.splits else find_splits(args.directory, args.suffix)
        for split in splits:
            path = import_split(args.directory, split, args.out, cfg, overwrite=args.overwrite)
            print(f"{split} -> {path}")
    except (FileNotFoundError, ValueError, StoreError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
