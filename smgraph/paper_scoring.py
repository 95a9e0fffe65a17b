"""Scores as the authors' test loop computes them (``joaodalmeida/SMG``, ``models/train.py``
``test()``, lines 532-809), vectorised, beside our own metrics (:mod:`smgraph.metrics`).

Arrays: prediction / truth [S, N, K, D] of K predicted frames (frame 0 = the first
target), in the units being scored (SMG's: one scalar min-max of the training
positions to [-1, 1], :class:`smgraph.data.Normaliser` mode ``"scalar"``).

* :func:`msen_length` is the MSEn of the paper's Table II: the "MSE normalized to
  length" list (lines 734-745: each frame's MSE divided by 0.7185, "the length of a
  finger" in SMG's normalised units), summed over the first k frames. Evidence: the
  paper's MSEn_10 / MSE_10 is 14.1-15.2 for all eight models while 10 / 0.7185 =
  13.9; a ratio that does not depend on how a model's error grows over the steps
  (their MSE_5 / MSE_10 ranges from 0.28 to 0.71) rules out the distance- and
  displacement-normalised variants, which weight each step by 1 / its motion. The
  last-position row: 10 x 1.656e-3 / 0.7185 = 0.0230 against the printed 0.0233.
* :func:`msen_distance` and :func:`msen_displacement` are the loop's other two
  lists, indexed as in the loop: ``data_decoder`` holds the ``offset`` frames before
  the first target (5 for SMG's RNN decoder) and step ``ind`` divides the error of
  target ``ind`` by the path length (or the displacement) of ``data_decoder`` from
  its frame 0 to its frame ``ind``; points whose displacement there is 0 are skipped.
* :func:`edge_scores` is the loop's edge accuracy and F1 (lines 593-611): per hand,
  no relabelling of edge types, "edge present" = type 1 wins (type != 0 for 3 types),
  averaged over hands; F1 = 2 tp / (2 tp + fp + fn), except SMG's ``2 / (fp + fn)``
  (sic) when a hand has no true positive.

SMG averages each metric over batches of 32 hands; these average over hands (equal
but for the last, partial batch).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "SMG_FINGER_LENGTH",
    "edge_scores",
    "mse_per_step",
    "msen_displacement",
    "msen_distance",
    "msen_length",
]

#: ``mse_ = mse / 0.7185  # 0.7185 será o comprimento de um dedo`` (models/train.py:740).
SMG_FINGER_LENGTH = 0.7185


def _check(pred: np.ndarray, truth: np.ndarray) -> None:
    if pred.shape != truth.shape or pred.ndim != 4:
        raise ValueError(
            f"prediction and truth must both be [S, N, K, D], got {pred.shape} and {truth.shape}"
        )


def mse_per_step(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[K]: mean over hands, nodes and coordinates of the squared error of each frame
    (SMG's ``F.mse_loss(output[xx, yy, ind, :3], target[xx, yy, ind, :3])`` averaged)."""
    _check(pred, truth)
    return ((np.asarray(pred, np.float64) - truth) ** 2).mean(axis=(0, 1, 3))


def msen_length(
    pred: np.ndarray, truth: np.ndarray, finger_length: float = SMG_FINGER_LENGTH
) -> np.ndarray:
    """[K]: entry k-1 = sum over the first k frames of MSE / ``finger_length`` (the
    paper's MSEn_k, see the module docstring)."""
    return np.cumsum(mse_per_step(pred, truth) / finger_length)


def _decoder(history: np.ndarray, truth: np.ndarray, offset: int) -> np.ndarray:
    if history.shape[2] < offset:
        raise ValueError(f"need {offset} history frames, got {history.shape[2]}")
    return np.concatenate([history[:, :, history.shape[2] - offset :], truth], axis=2)


def msen_distance(
    pred: np.ndarray, truth: np.ndarray, history: np.ndarray, offset: int = 5
) -> np.ndarray:
    """[K-2]: SMG's "MSE normalized to distance", ind = 1 .. K-2 (lines 706-721).

    history: [S, N, H, D] frames before the first target (the last ``offset`` are
    ``data_decoder``'s first frames). Entry ind-1: mean over the points that moved
    (``|dd[ind] - dd[0]| != 0``) of MSE(target ind) / their path length
    ``sum_{j <= ind, moved at j} |dd[j] - dd[j-1]|``.
    """
    _check(pred, truth)
    dd = _decoder(history, truth, offset).astype(np.float64)
    se = ((np.asarray(pred, np.float64) - truth) ** 2).mean(-1)  # [S, N, K]
    travelled = np.zeros(se.shape[:2])
    out = []
    for ind in range(1, truth.shape[2] - 1):
        moved = ((dd[:, :, ind] - dd[:, :, 0]) ** 2).sum(-1) != 0
        step = np.sqrt(((dd[:, :, ind] - dd[:, :, ind - 1]) ** 2).sum(-1))
        travelled = np.where(moved, travelled + step, travelled)
        out.append(
            float(np.mean(se[:, :, ind][moved] / travelled[moved])) if moved.any() else np.nan
        )
    return np.asarray(out)


def msen_displacement(
    pred: np.ndarray, truth: np.ndarray, history: np.ndarray, offset: int = 5
) -> np.ndarray:
    """[K-2]: SMG's "MSE normalized to displacement", ind = 1 .. K-2 (lines 680-696):
    MSE(target ind) / |dd[ind] - dd[0]| over the points that moved, averaged."""
    _check(pred, truth)
    dd = _decoder(history, truth, offset).astype(np.float64)
    se = ((np.asarray(pred, np.float64) - truth) ** 2).mean(-1)
    out = []
    for ind in range(1, truth.shape[2] - 1):
        disp = np.sqrt(((dd[:, :, ind] - dd[:, :, 0]) ** 2).sum(-1))
        moved = disp != 0
        out.append(float(np.mean(se[:, :, ind][moved] / disp[moved])) if moved.any() else np.nan)
    return np.asarray(out)


def edge_scores(pred_labels: np.ndarray, true_labels: np.ndarray) -> tuple[float, float]:
    """(accuracy, F1) of edge labels [S, E] as SMG's test loop: per hand, unrelabelled,
    averaged over hands. A hand with no true positive scores F1 = 2 / (fp + fn), as
    SMG's code does (1.0 when it also has no error)."""
    p = np.asarray(pred_labels)
    t = np.asarray(true_labels)
    if p.shape != t.shape or p.ndim != 2 or p.shape[1] == 0:
        raise ValueError(f"labels must both be [S, E>0], got {p.shape} and {t.shape}")
    acc = (p == t).mean(axis=1)
    pp, tp_ = p != 0, t != 0
    tp = (pp & tp_).sum(1).astype(np.float64)
    fp = (pp & ~tp_).sum(1).astype(np.float64)
    fn = (~pp & tp_).sum(1).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        f1 = np.where(
            tp > 0,
            2 * tp / (2 * tp + fp + fn),
            np.where(fp + fn > 0, 2 / (fp + fn), 1.0),
        )
    return float(acc.mean()), float(f1.mean())
