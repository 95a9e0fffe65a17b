"""What a plan is scored on: the controlled nodes' distance to their targets, per finger.

The controlled nodes are the fingertips by default (node ``3 f + 2``) or any set of
nodes, e.g. the whole hand's pose (every node). Targets are given for each of the H
planned frames, ``[E, H, M, 3]`` mm for the M controlled nodes (a reach target
repeats one pose; a tracked trajectory gives the reference ahead).

Cost of finger f under a plan, over the H planned frames:

    c_f = mean_h sum_{m of finger f} |p_h,m - target_h,m|^2            (mm^2)
          + effort * mean_h u_h,f^2 + smoothness * mean_h (u_h,f - u_h-1,f)^2
          + curvature * mean_h (u_h,f - 2 u_h-1,f + u_h-2,f)^2

with ``u_-1``, ``u_-2`` the last two applied commands. The curvature term keeps plans
as smooth as the motions a model was trained on (ramps cost nothing, a zig-zag a
lot): without it a planner finds commands that flip every frame, whose effect a
learned model extrapolates wrongly, and the hand chatters about its target.

The total cost is the sum over fingers; the per-finger split lets the sampling
planner select each finger's commands on its own terms (the fingers never touch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from softsim.hand import N_PHALANGES
from softsim.mesh import FingerGeometry

__all__ = ["Objective", "check_targets", "fingertips"]


def fingertips(n_fingers: int) -> np.ndarray:
    """Node indices of the fingertips (distal keypoints) of a hand, int64 [F]."""
    return np.arange(n_fingers, dtype=np.int64) * N_PHALANGES + (N_PHALANGES - 1)


@dataclass(frozen=True)
class Objective:
    """The cost of the module docstring.

    nodes: int [M] controlled node indices (distinct). n_fingers: F of the hand.
    effort: weight of the squared command (mm^2 per mm^2). smoothness: weight of the
    squared command change. curvature: weight of the squared second difference.
    """

    nodes: np.ndarray
    n_fingers: int
    effort: float = 0.0
    smoothness: float = 0.01
    curvature: float = 10.0

    def __post_init__(self) -> None:
        nodes = np.asarray(self.nodes)
        if nodes.ndim != 1 or nodes.size == 0 or not np.issubdtype(nodes.dtype, np.integer):
            raise ValueError(f"nodes must be a non-empty 1-D array of node indices, got {nodes}")
        n = N_PHALANGES * self.n_fingers
        if nodes.min() < 0 or nodes.max() >= n:
            raise ValueError(
                f"nodes must be in [0, {n}) for a hand of {self.n_fingers} fingers, got {nodes}"
            )
        if np.unique(nodes).size != nodes.size:
            raise ValueError(f"nodes must be distinct, got {nodes}")
        for name in ("effort", "smoothness", "curvature"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"Objective.{name} must be a finite number >= 0, got {v!r}")
        object.__setattr__(self, "nodes", nodes.astype(np.int64))

    @property
    def node_finger(self) -> np.ndarray:
        """Finger of each controlled node, int64 [M]."""
        return self.nodes // N_PHALANGES

    def per_finger(
        self,
        predicted: Tensor,
        targets: Tensor,
        plans: Tensor,
        previous: Tensor,
        previous2: Tensor | None = None,
    ) -> Tensor:
        """Cost [E, K, F] of plans [E, K, H, F] predicted to give keypoints [E, K, H, N, 3],
        against targets [E, H, M, 3], after the commands ``previous`` [E, F] (and
        ``previous2`` before them; default: ``previous``)."""
        e, k, _, f = plans.shape
        sel = predicted[..., torch.as_tensor(self.nodes), :]  # [E, K, H, M, 3]
        sq = ((sel - targets[:, None].to(sel.dtype)) ** 2).sum(-1).mean(2)  # [E, K, M]
        track = sq.new_zeros(e, k, f).index_add_(2, torch.as_tensor(self.node_finger), sq)
        cost = track
        if self.effort:
            cost = cost + self.effort * (plans**2).mean(2)
        if self.smoothness or self.curvature:
            prev = previous[:, None, None].expand(e, k, 1, f).to(plans.dtype)
            p2 = previous if previous2 is None else previous2
            prev2 = p2[:, None, None].expand(e, k, 1, f).to(plans.dtype)
            seq = torch.cat([prev2, prev, plans], dim=2)
            if self.smoothness:
                du = torch.diff(seq[:, :, 1:], dim=2)
                cost = cost + self.smoothness * (du**2).mean(2)
            if self.curvature:
                ddu = torch.diff(seq, n=2, dim=2)
                cost = cost + self.curvature * (ddu**2).mean(2)
        return cost

    def distances(self, keypoints: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Distance (mm) of each controlled node to its target: keypoints [..., N, 3],
        targets [..., M, 3] -> [..., M]."""
        return np.linalg.norm(keypoints[..., self.nodes, :] - targets, axis=-1)


def check_targets(
    targets: np.ndarray, positions: np.ndarray, objective: Objective, horizon: int
) -> np.ndarray:
    """Validate targets [E, H, M, 3] mm against the latest frame [E, N, 3] of the hand.

    A target must be finite and within its finger's reach: no farther from the finger's
    proximal keypoint than the finger's straight length between them, plus 5 mm (the
    proximal keypoint moves about 5 mm over a full pull; a target beyond this, e.g. one
    given in metres or for another hand, is a ValueError naming the finger).
    Returns the targets as float64.
    """
    t = np.asarray(targets, dtype=np.float64)
    e = positions.shape[0]
    m = objective.nodes.size
    if t.shape != (e, horizon, m, 3):
        raise ValueError(
            f"targets must be [E={e}, H={horizon}, M={m}, 3] mm (M = controlled nodes "
            f"{objective.nodes.tolist()}), got shape {t.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise ValueError("targets must be finite (mm)")
    prox = positions[:, objective.node_finger * N_PHALANGES]  # [E, M, 3]
    reach = _REACH_MM[objective.nodes % N_PHALANGES] + 5.0  # [M]
    dist = np.linalg.norm(t - prox[:, None], axis=-1)  # [E, H, M]
    bad = dist > reach
    if bad.any():
        ei, hi, mi = np.argwhere(bad)[0]
        raise ValueError(
            f"target of node {objective.nodes[mi]} (finger {objective.node_finger[mi]}) in "
            f"episode {ei}, frame {hi} ahead is {dist[ei, hi, mi]:.1f} mm from its finger's "
            f"proximal keypoint, out of reach (at most {reach[mi]:.0f} mm); targets are in "
            "mm in the hand frame"
        )
    return t


#: Distance of each keypoint from the proximal one along the straight finger (mm), from
#: the dataset's finger (:class:`softsim.mesh.FingerGeometry`: 31, 59 and 88 mm from the base).
_KEYPOINTS_M = np.asarray(FingerGeometry().keypoint_positions)
_REACH_MM = (_KEYPOINTS_M - _KEYPOINTS_M[0]) * 1e3
