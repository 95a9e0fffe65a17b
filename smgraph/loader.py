"""The training pipeline's iterator: seeded epochs of windows gathered into batches.

:class:`WindowLoader` cuts every trajectory into windows of ``window`` frames
(the allowed starts ``start_min, start_min + stride, .., start_max``), visits
them in a seeded order per epoch, and gathers each batch with the native
kernels of :mod:`smgraph._native` (parallel, GIL released) straight into the
model layout::

    positions [S, T, N, D] -> Batch.positions [B, N, L, D]
    actions   [S, T, F]    -> Batch.actions   [B, L, F]

Optionally it relabels the nodes of every item by a random permutation
(``new[..., i, :] = old[..., p[i], :]``, edges ``E'[i, j] = E[p[i], p[j]]``,
node metadata ``m'[i] = m[p[i]]``), and gathers a fixed per-sample context
window (e.g. the encoder's first 50 frames) with the same permutation.

Everything is a function of ``(seed, epoch, batch index)``: ``epoch(e,
start_batch=k)`` yields exactly the tail of ``epoch(e)`` without computing the
first ``k`` batches, on any machine and thread count.

Every batch owns fresh arrays (the tensors share memory with them, not with
the loader), so a consumer may keep batches as long as it likes.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from smgraph import _native

__all__ = ["Batch", "WindowLoader"]

_U64_MAX = 2**64 - 1


@dataclass
class Batch:
    """One batch of windows (B items, N nodes, L frames, D coordinates, F actions).

    Attributes:
        positions: float32 ``[B, N, L, D]``.
        actions: float32 ``[B, L, F]``.
        context_positions: float32 ``[B, N, Lc, D]`` of the fixed context window, or None.
        context_actions: float32 ``[B, Lc, F]``, or None.
        edges: uint8 ``[B, N, N]`` edge labels (relabelled with the nodes), or None.
        node_meta: name -> ``[B, N]`` per-node metadata (relabelled with the nodes).
        sample: int64 ``[B]`` trajectory of each item.
        start: int64 ``[B]`` first frame of each item's window.
        permutation: int64 ``[B, N]`` node permutation of each item (new node ``i`` is
            stored node ``permutation[b, i]``), or None without ``permute_nodes``.
    """

    positions: torch.Tensor
    actions: torch.Tensor
    context_positions: torch.Tensor | None
    context_actions: torch.Tensor | None
    edges: torch.Tensor | None
    node_meta: dict[str, torch.Tensor] = field(default_factory=dict)
    sample: torch.Tensor | None = None
    start: torch.Tensor | None = None
    permutation: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """A copy of the batch with every tensor moved to ``device``."""

        def move(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.to(device, non_blocking=non_blocking)

        return Batch(
            positions=move(self.positions),
            actions=move(self.actions),
            context_positions=move(self.context_positions),
            context_actions=move(self.context_actions),
            edges=move(self.edges),
            node_meta={k: move(v) for k, v in self.node_meta.items()},
            sample=move(self.sample),
            start=move(self.start),
            permutation=move(self.permutation),
        )


def _int(name: str, value: object, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    value = int(value)
    if value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in {low}..={high}"
        raise ValueError(f"{name} must be {allowed}, got {value}")
    return value


def _array(name: str, value: object, dtype: np.dtype, axes: str) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise TypeError(f"{name} must be a numpy.ndarray, got {type(value).__name__}")
    if value.dtype != dtype:
        raise TypeError(
            f"{name} must have dtype {np.dtype(dtype).name}, got {value.dtype.name} "
            f"(convert with {name}.astype(np.{np.dtype(dtype).name}))"
        )
    if value.ndim != len(axes.split(",")):
        raise ValueError(f"{name} must have shape [{axes}], got {list(value.shape)}")
    if not value.flags.c_contiguous:
        raise ValueError(f"{name} must be C-contiguous (use np.ascontiguousarray({name}))")
    return value


class WindowLoader:
    """Seeded, resumable epochs of window batches from in-memory trajectories.

    Args:
        positions: float32 ``[S, T, N, D]`` node positions.
        actions: float32 ``[S, T, F]`` actuation signals.
        window: L, frames per window (burn-in + horizon), ``1..=T``.
        batch_size: B, windows per batch (the last batch may be smaller unless ``drop_last``).
        start_min, start_max: allowed window starts, inclusive; ``start_max`` defaults to
            ``T - window``.
        stride: step between allowed starts.
        context: optional ``(start, length)`` of a fixed window of every sample (e.g. the
            encoder's first 50 frames), gathered beside each item with the same permutation.
        edges: optional uint8 ``[S, N, N]`` edge labels.
        node_meta: optional name -> ``[S, N]`` array (any numeric or bool dtype).
        permute_nodes: relabel the nodes of every item by a seeded random permutation.
        shuffle: visit windows in a seeded random order per epoch (else in order: by
            sample, then start).
        drop_last: drop the final batch when it has fewer than ``batch_size`` windows.
        seed: ``0..2**64-1``; orders and permutations are functions of ``(seed, epoch)``.

    Raises:
        TypeError: an argument of the wrong type or dtype.
        ValueError: inconsistent shapes, a window or context that does not fit, or an
            out-of-range number.
    """

    def __init__(
        self,
        positions: np.ndarray,
        actions: np.ndarray,
        window: int,
        batch_size: int = 32,
        start_min: int = 0,
        start_max: int | None = None,
        stride: int = 1,
        context: tuple[int, int] | None = None,
        edges: np.ndarray | None = None,
        node_meta: Mapping[str, np.ndarray] | None = None,
        permute_nodes: bool = False,
        shuffle: bool = True,
        drop_last: bool = False,
        seed: int = 0,
    ) -> None:
        self.positions = _array("positions", positions, np.float32, "S,T,N,D")
        self.actions = _array("actions", actions, np.float32, "S,T,F")
        s, t, n, _ = positions.shape
        if actions.shape[:2] != (s, t):
            raise ValueError(
                f"positions [S, T, N, D] = {list(positions.shape)} and actions [S, T, F] = "
                f"{list(actions.shape)} must agree on S and T"
            )
        self.window = _int("window", window, 1, t)
        self.batch_size = _int("batch_size", batch_size, 1)
        self.stride = _int("stride", stride, 1)
        self.start_min = _int("start_min", start_min, 0, t - self.window)
        default_max = t - self.window
        self.start_max = (
            default_max
            if start_max is None
            else _int("start_max", start_max, self.start_min, default_max)
        )
        self.seed = _int("seed", seed, 0, _U64_MAX)
        for name, flag in (("permute_nodes", permute_nodes), ("shuffle", shuffle)):
            if not isinstance(flag, bool):
                raise TypeError(f"{name} must be a bool, got {type(flag).__name__}")
        if not isinstance(drop_last, bool):
            raise TypeError(f"drop_last must be a bool, got {type(drop_last).__name__}")
        self.permute_nodes, self.shuffle, self.drop_last = permute_nodes, shuffle, drop_last

        self.context: tuple[int, int] | None = None
        if context is not None:
            if not isinstance(context, tuple | list) or len(context) != 2:
                raise TypeError(f"context must be a (start, length) pair, got {context!r}")
            c_len = _int("context length", context[1], 1, t)
            c_start = _int("context start", context[0], 0, t - c_len)
            self.context = (c_start, c_len)

        self.edges = None
        if edges is not None:
            self.edges = _array("edges", edges, np.uint8, "S,N,N")
            if edges.shape != (s, n, n):
                raise ValueError(
                    f"edges must have shape [S, N, N] = {[s, n, n]}, got {list(edges.shape)}"
                )

        self.node_meta: dict[str, np.ndarray] = {}
        for name, meta in (node_meta or {}).items():
            if not isinstance(name, str):
                raise TypeError(f"node_meta keys must be str, got {type(name).__name__}")
            if not isinstance(meta, np.ndarray):
                raise TypeError(
                    f"node_meta[{name!r}] must be a numpy.ndarray, got {type(meta).__name__}"
                )
            if meta.dtype.kind not in "biuf":
                raise TypeError(
                    f"node_meta[{name!r}] must be bool, integer or float, got {meta.dtype}"
                )
            if meta.shape != (s, n):
                raise ValueError(
                    f"node_meta[{name!r}] must have shape [S, N] = {[s, n]}, got {list(meta.shape)}"
                )
            self.node_meta[name] = np.ascontiguousarray(meta)

        w = _native.windows(s, t, self.window, self.stride, self.start_min, self.start_max)
        self._samples = w[:, 0].astype(np.int64)
        self._starts = w[:, 1].astype(np.int64)

    @property
    def num_windows(self) -> int:
        """W, windows per epoch."""
        return len(self._samples)

    @property
    def windows(self) -> np.ndarray:
        """int64 ``[W, 2]`` ``(sample, start)`` of every window, by sample then start."""
        return np.stack([self._samples, self._starts], axis=1)

    def __len__(self) -> int:
        """Batches per epoch."""
        if self.drop_last:
            return self.num_windows // self.batch_size
        return math.ceil(self.num_windows / self.batch_size)

    def __iter__(self) -> Iterator[Batch]:
        return self.epoch(0)

    def order(self, epoch: int) -> np.ndarray:
        """int64 ``[W]``: the window indices in the order epoch ``epoch`` visits them."""
        epoch = _int("epoch", epoch, 0, _U64_MAX)
        if not self.shuffle:
            return np.arange(self.num_windows, dtype=np.int64)
        return _native.epoch_order(self.num_windows, self.seed, epoch)

    def epoch(self, epoch: int, start_batch: int = 0) -> Iterator[Batch]:
        """The batches of epoch ``epoch`` from batch ``start_batch`` on (``0..=len(self)``)."""
        order = self.order(epoch)
        start_batch = _int("start_batch", start_batch, 0, len(self))
        return self._batches(order, int(epoch), start_batch)

    def _batches(self, order: np.ndarray, epoch: int, start_batch: int) -> Iterator[Batch]:
        b = self.batch_size
        # The epoch's windows in visiting order, once; each batch is then a slice.
        samples, starts = self._samples[order], self._starts[order]
        for k in range(start_batch, len(self)):
            rows = slice(k * b, (k + 1) * b)
            yield self._batch(samples[rows], starts[rows], epoch, k * b)

    def _batch(self, samples: np.ndarray, starts: np.ndarray, epoch: int, first_row: int) -> Batch:
        """The batch of windows ``(samples[b], starts[b])``, with the node permutations of
        rows ``first_row, ..`` of epoch ``epoch``."""
        n = self.positions.shape[2]
        perms = (
            _native.node_permutations(len(samples), n, self.seed, epoch, first_row)
            if self.permute_nodes
            else None
        )
        pos, act = _native.gather(self.positions, self.actions, samples, starts, self.window, perms)
        ctx_pos = ctx_act = None
        if self.context is not None:
            c_start, c_len = self.context
            c_starts = np.full(len(samples), c_start, dtype=np.int64)
            ctx_pos, ctx_act = _native.gather(
                self.positions, self.actions, samples, c_starts, c_len, perms
            )
            ctx_pos, ctx_act = torch.from_numpy(ctx_pos), torch.from_numpy(ctx_act)
        edges = None
        if self.edges is not None:
            edges = torch.from_numpy(_native.gather_edges(self.edges, samples, perms))
        meta = {}
        for name, m in self.node_meta.items():
            picked = m[samples] if perms is None else m[samples[:, None], perms]
            meta[name] = torch.from_numpy(picked)
        return Batch(
            positions=torch.from_numpy(pos),
            actions=torch.from_numpy(act),
            context_positions=ctx_pos,
            context_actions=ctx_act,
            edges=edges,
            node_meta=meta,
            sample=torch.from_numpy(samples),
            start=torch.from_numpy(starts),
            permutation=None if perms is None else torch.from_numpy(perms),
        )
