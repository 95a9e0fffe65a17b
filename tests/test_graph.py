"""Relation indices of the fully connected graph and the index-based message helpers."""

import pytest
import torch

from smgraph.graph import (
    edge2node,
    edges_to_labels,
    fully_connected,
    labels_to_edges,
    node2edge,
    num_edges,
)


def test_fully_connected_order_is_row_major_without_diagonal():
    s, r = fully_connected(3)
    assert s.tolist() == [0, 0, 1, 1, 2, 2]
    assert r.tolist() == [1, 2, 0, 2, 0, 1]
    assert s.dtype == torch.int64
    assert num_edges(3) == 6


@pytest.mark.parametrize("n", [2, 5, 12])
def test_fully_connected_covers_every_directed_pair_once(n):
    s, r = fully_connected(n)
    pairs = set(zip(s.tolist(), r.tolist(), strict=True))
    assert len(pairs) == n * (n - 1) == s.numel()
    assert all(i != j for i, j in pairs)


@pytest.mark.parametrize("bad", [1, 0, -3, 2.0, True])
def test_fully_connected_rejects_bad_n(bad):
    with pytest.raises(ValueError, match="n must be an int >= 2"):
        fully_connected(bad)


def test_cached_indices_usable_under_autograd_after_inference_mode():
    with torch.inference_mode():
        fully_connected(7)
    s, r = fully_connected(7)
    x = torch.randn(1, 7, 3, requires_grad=True)
    node2edge(x, s, r).sum().backward()
    assert x.grad is not None


def test_edges_labels_round_trip():
    g = torch.Generator().manual_seed(0)
    n = 5
    edges = torch.randint(0, 3, (2, n, n), generator=g)
    edges[:, torch.arange(n), torch.arange(n)] = 0
    s, r = fully_connected(n)
    labels = edges_to_labels(edges, s, r)
    assert labels.shape == (2, n * (n - 1))
    assert labels[1, 0] == edges[1, 0, 1] and labels[0, -1] == edges[0, n - 1, n - 2]
    assert torch.equal(labels_to_edges(labels, s, r, n), edges)


def test_node2edge_and_edge2node_match_one_hot_reference():
    g = torch.Generator().manual_seed(1)
    n, h = 4, 3
    s, r = fully_connected(n)
    x = torch.randn(2, n, h, generator=g)
    rel_send = torch.nn.functional.one_hot(s, n).float()  # [E, N] reference only
    rel_rec = torch.nn.functional.one_hot(r, n).float()
    expect = torch.cat([rel_send @ x, rel_rec @ x], dim=-1)
    assert torch.allclose(node2edge(x, s, r), expect)
    msgs = torch.randn(2, s.numel(), h, generator=g)
    summed = rel_rec.T @ msgs
    assert torch.allclose(edge2node(msgs, r, n), summed, atol=1e-6)
    assert torch.allclose(edge2node(msgs, r, n, mean=True), summed / (n - 1), atol=1e-6)


def test_edges_to_labels_rejects_non_square():
    s, r = fully_connected(3)
    with pytest.raises(ValueError, match=r"\[B, N, N\]"):
        edges_to_labels(torch.zeros(1, 3, 4, dtype=torch.long), s, r)
