"""Atomic checkpoints: write to a temporary file in the same directory, then ``os.replace``.

A checkpoint is one ``torch.save`` dict (see :func:`save_checkpoint`). A reader never
sees a half-written file: a run killed while saving leaves the previous checkpoint
in place and at most a stray ``*.tmp`` file, which the next save overwrites.
"""

from __future__ import annotations

import os
import random
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

#: Bumped when the layout of the checkpoint dict changes incompatibly.
CHECKPOINT_VERSION = 1
REQUIRED_KEYS = ("version", "model", "model_config", "train_config", "normaliser", "epoch")


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """``torch.save`` ``obj`` to ``path`` atomically (tmp file + fsync + ``os.replace``)."""
    path = _atomic_write(path, "wb", lambda f: torch.save(obj, f))
    _fsync_dir(path.parent)
    return path


def atomic_write_text(text: str, path: str | Path) -> Path:
    """Write a text file atomically."""
    return _atomic_write(path, "w", lambda f: f.write(text))


def _atomic_write(path: str | Path, mode: str, write: Callable[[IO[Any]], Any]) -> Path:
    """``write`` an open temporary sibling of ``path`` (``.<name>.<pid>.tmp``), fsync it
    and rename it onto ``path``; the temporary file never outlives a failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # directories cannot be opened on some platforms
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def rng_state() -> dict[str, Any]:
    """The state of every global random generator training touches (Python, torch, CUDA).

    NumPy randomness in smgraph goes through seeded ``np.random.Generator`` objects only.
    """
    state: dict[str, Any] = {
        "python": random.getstate(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore generators saved by :func:`rng_state`."""
    random.setstate(state["python"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    path: str | Path,
    *,
    model: torch.nn.Module,
    model_config: dict[str, Any],
    train_config: dict[str, Any],
    normaliser: dict[str, Any],
    epoch: int,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    best_valid: float = float("inf"),
    best_epoch: int = -1,
    bad_epochs: int = 0,
    metrics: dict[str, Any] | None = None,
) -> Path:
    """Save everything needed to evaluate the model or to resume its training.

    ``epoch`` is the last completed epoch (``-1`` before the first one).
    """
    payload = {
        "version": CHECKPOINT_VERSION,
        "model": model.state_dict(),
        "model_config": model_config,
        "train_config": train_config,
        "normaliser": normaliser,
        "epoch": int(epoch),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "best_valid": float(best_valid),
        "best_epoch": int(best_epoch),
        "bad_epochs": int(bad_epochs),
        "metrics": metrics or {},
        "rng": rng_state(),
    }
    return atomic_torch_save(payload, path)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint dict; clear errors for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        # weights_only=False: the payload holds the RNG states (tuples, NumPy arrays)
        payload = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        raise ValueError(f"{path} is not a readable smgraph checkpoint: {exc}") from exc
    if not isinstance(payload, dict):
        raise ValueError(f"{path} is not an smgraph checkpoint (a {type(payload).__name__})")
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise ValueError(f"{path} is not an smgraph checkpoint: missing {missing}")
    if payload["version"] != CHECKPOINT_VERSION:
        raise ValueError(
            f"{path} has checkpoint version {payload['version']}, "
            f"this smgraph reads version {CHECKPOINT_VERSION}"
        )
    return payload
