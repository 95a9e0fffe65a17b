"""Relation indices of the fully connected directed graph and message-passing helpers.

Edges are index tensors (senders, receivers), never one-hot [E, N] matrices, so
gathers are O(E) and aggregation is an ``index_add_`` over receivers.
Edge ``e`` is the directed pair ``senders[e] -> receivers[e]``, ordered
row-major over (i, j) with i != j: (0,1), (0,2), ..., (1,0), (1,2), ...
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "edge2node",
    "edges_to_labels",
    "fully_connected",
    "labels_to_edges",
    "node2edge",
    "num_edges",
]

_CACHE: dict[tuple[int, str], tuple[Tensor, Tensor]] = {}


def num_edges(n: int) -> int:
    """E = n (n - 1), the directed pairs of n nodes."""
    return n * (n - 1)


def fully_connected(n: int, device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
    """Senders [E] and receivers [E] (int64) of the fully connected directed graph on n nodes."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        raise ValueError(f"n must be an int >= 2, got {n!r}")
    dev = torch.device("cpu" if device is None else device)
    key = (n, str(dev))
    if key not in _CACHE:
        with torch.inference_mode(False):  # cached tensors must stay usable under autograd
            idx = torch.arange(n, device=dev)
            s, r = torch.meshgrid(idx, idx, indexing="ij")
            mask = s != r
            _CACHE[key] = (s[mask].contiguous(), r[mask].contiguous())
    return _CACHE[key]


def edges_to_labels(edges: Tensor, senders: Tensor, receivers: Tensor) -> Tensor:
    """Edge labels [B, E] from an adjacency of labels [B, N, N] (``edges[b, i, j]`` = i -> j)."""
    if edges.ndim != 3 or edges.shape[1] != edges.shape[2]:
        raise ValueError(f"edges must be [B, N, N], got shape {tuple(edges.shape)}")
    if senders.shape != receivers.shape or senders.ndim != 1:
        raise ValueError("senders and receivers must be 1-D tensors of equal length")
    return edges[:, senders, receivers]


def labels_to_edges(labels: Tensor, senders: Tensor, receivers: Tensor, n: int) -> Tensor:
    """Inverse of :func:`edges_to_labels`: [B, E] -> [B, N, N], zero on the diagonal."""
    if labels.ndim != 2 or labels.shape[1] != senders.shape[0]:
        raise ValueError(
            f"labels must be [B, E={senders.shape[0]}], got shape {tuple(labels.shape)}"
        )
    out = labels.new_zeros((labels.shape[0], n, n))
    out[:, senders, receivers] = labels
    return out


def node2edge(x: Tensor, senders: Tensor, receivers: Tensor, node_dim: int = 1) -> Tensor:
    """Concatenate sender and receiver features per edge: [..., N, H] -> [..., E, 2H].

    ``node_dim`` is the axis holding the nodes (default 1, i.e. x is [B, N, ..., H]).
    """
    return torch.cat(
        [x.index_select(node_dim, senders), x.index_select(node_dim, receivers)], dim=-1
    )


def edge2node(
    messages: Tensor, receivers: Tensor, n: int, edge_dim: int = 1, mean: bool = False
) -> Tensor:
    """Sum (or mean) of incoming edge messages per receiver: [.., E, ..., H] -> [.., N, ..., H]."""
    shape = list(messages.shape)
    shape[edge_dim] = n
    out = messages.new_zeros(shape)
    out.index_add_(edge_dim, receivers, messages)
    if mean:
        counts = torch.bincount(receivers, minlength=n).clamp_min(1).to(messages.dtype)
        view = [1] * messages.ndim
        view[edge_dim] = n
        out = out / counts.view(view)
    return out
