"""Evaluation metrics: trajectory errors (MSE_k, MSEn_k) and edge recovery (accuracy, F1).

Trajectory tensors are [B, N, S, D] in normalised units.

* ``mse_per_step[s]`` = mean over b, n, d of (pred - target)^2 at step s.
* ``mse_k`` = mean of ``mse_per_step[:k]`` (mean over the first k steps, nodes, coordinates).
* ``msen_k`` = sum_{b,n,s<k,d} (pred - target)^2 / sum_{b,n,s<k,d} (target - last)^2,
  where ``last`` [B, N, D] is the last observed frame: the error relative to the
  motion over the same steps. The last-position baseline scores exactly 1.

Edge metrics work on labels [B, E]; with ``relabel`` the predicted labels are
first mapped by the permutation of the K edge types that maximises accuracy
(an unsupervised encoder may learn the types in any order).
"""

from __future__ import annotations

import itertools

import torch
from torch import Tensor

__all__ = [
    "best_relabelling",
    "edge_accuracy",
    "edge_f1",
    "mse_k",
    "mse_per_step",
    "msen_k",
]

MAX_RELABEL_TYPES = 8


def _check_traj(pred: Tensor, target: Tensor) -> None:
    if pred.shape != target.shape or pred.ndim != 4:
        raise ValueError(
            f"pred and target must both be [B, N, S, D], got {tuple(pred.shape)} "
            f"and {tuple(target.shape)}"
        )


def _check_k(k: int, steps: int) -> None:
    if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= steps:
        raise ValueError(f"k must be an int in [1, S={steps}], got {k!r}")


def mse_per_step(pred: Tensor, target: Tensor) -> Tensor:
    """Mean squared error per predicted step: [B, N, S, D] x2 -> [S]."""
    _check_traj(pred, target)
    return ((pred - target) ** 2).mean(dim=(0, 1, 3))


def mse_k(pred: Tensor, target: Tensor, k: int) -> float:
    """MSE_k: mean squared error over the first k steps, all nodes and coordinates."""
    _check_traj(pred, target)
    _check_k(k, pred.shape[2])
    return float(((pred[:, :, :k] - target[:, :, :k]) ** 2).mean())


def msen_k(pred: Tensor, target: Tensor, last_observed: Tensor, k: int) -> float:
    """MSEn_k: squared error over the first k steps / squared motion from ``last_observed``.

    last_observed: [B, N, D], the frame before the first predicted one. 1 means the
    error is as large as the motion (what repeating the last frame scores).
    """
    _check_traj(pred, target)
    _check_k(k, pred.shape[2])
    b, n, _, d = target.shape
    if last_observed.shape != (b, n, d):
        raise ValueError(
            f"last_observed must be [B={b}, N={n}, D={d}], got {tuple(last_observed.shape)}"
        )
    err = ((pred[:, :, :k] - target[:, :, :k]) ** 2).sum()
    motion = ((target[:, :, :k] - last_observed.unsqueeze(2)) ** 2).sum()
    if float(motion) <= 0.0:
        raise ValueError("msen_k is undefined: the target does not move over the first k steps")
    return float(err / motion)


def _check_labels(pred_labels: Tensor, true_labels: Tensor, edge_types: int) -> None:
    if pred_labels.shape != true_labels.shape or pred_labels.ndim != 2:
        raise ValueError(
            f"pred_labels and true_labels must both be [B, E], got {tuple(pred_labels.shape)} "
            f"and {tuple(true_labels.shape)}"
        )
    if not isinstance(edge_types, int) or edge_types < 1:
        raise ValueError(f"edge_types must be an int >= 1, got {edge_types!r}")
    for name, lab in (("pred_labels", pred_labels), ("true_labels", true_labels)):
        if lab.numel() and (int(lab.min()) < 0 or int(lab.max()) >= edge_types):
            raise ValueError(f"{name} must lie in [0, edge_types={edge_types})")


def best_relabelling(pred_labels: Tensor, true_labels: Tensor, edge_types: int) -> Tensor:
    """Permutation perm [K] maximising accuracy of perm[pred_labels] against true_labels.

    Exhaustive over the K! permutations (K <= 8), scored on the K x K confusion matrix.
    """
    _check_labels(pred_labels, true_labels, edge_types)
    if edge_types > MAX_RELABEL_TYPES:
        raise ValueError(
            f"relabelling searches K! permutations; edge_types must be <= {MAX_RELABEL_TYPES}"
        )
    k = edge_types
    idx = pred_labels.reshape(-1).long() * k + true_labels.reshape(-1).long()
    conf = torch.bincount(idx, minlength=k * k).view(k, k)  # conf[p, t]
    rows = torch.arange(k)
    best, best_score = tuple(range(k)), -1
    for perm in itertools.permutations(range(k)):
        score = int(conf[rows, torch.tensor(perm)].sum())
        if score > best_score:
            best, best_score = perm, score
    return torch.tensor(best, dtype=torch.long)


def _mapped(pred_labels: Tensor, true_labels: Tensor, edge_types: int, relabel: bool) -> Tensor:
    pred_labels = torch.as_tensor(pred_labels).long().cpu()
    true_labels = torch.as_tensor(true_labels).long().cpu()
    _check_labels(pred_labels, true_labels, edge_types)
    if relabel:
        return best_relabelling(pred_labels, true_labels, edge_types)[pred_labels]
    return pred_labels


def edge_accuracy(
    pred_labels: Tensor, true_labels: Tensor, edge_types: int, relabel: bool
) -> float:
    """Fraction of directed pairs whose type is right (after the best relabelling if asked)."""
    mapped = _mapped(pred_labels, true_labels, edge_types, relabel)
    true = torch.as_tensor(true_labels).long().cpu()
    if true.numel() == 0:
        raise ValueError("edge_accuracy needs at least one edge")
    return float((mapped == true).double().mean())


def edge_f1(pred_labels: Tensor, true_labels: Tensor, edge_types: int, relabel: bool) -> float:
    """F1 of "edge present" (label != 0) after the accuracy-maximising relabelling if asked.

    Returns 1.0 when neither prediction nor truth has any edge present.
    """
    mapped = _mapped(pred_labels, true_labels, edge_types, relabel)
    true = torch.as_tensor(true_labels).long().cpu()
    p, t = mapped != 0, true != 0
    tp = int((p & t).sum())
    fp = int((p & ~t).sum())
    fn = int((~p & t).sum())
    if tp + fp + fn == 0:
        return 1.0
    return 2 * tp / (2 * tp + fp + fn)
