"""A hand: the rigid placement of independently simulated fingers around a palm axis.

Fingers of the simulated hand never touch, so a hand trial is made by simulating
each finger on its own (in the finger frame of :mod:`softsim.solver`) and moving
the result rigidly onto its slot. The slots lie on a regular polygon (a
dodecagon by default) around the palm axis, the hand frame's z axis.

Frames
------
Finger frame: origin at the centre of the fixed base face, the finger points
along -z, the palm side (cable, notches) faces +x.

Hand frame: the palm axis is the z axis, the base faces of all fingers lie in
the plane z = 0, fingers point down (-z). Slot ``s`` has the angle
``theta_s = angle_offset + 2 pi s / n_slots`` about z; its finger base centre
sits at ``radius * (cos theta_s, sin theta_s, 0)`` and its palm side (finger +x)
faces the axis, so pulling a cable closes the finger toward the centre.

Nodes and edges
---------------
A hand of F fingers has N = 3 F nodes, one keypoint per phalanx:
``node = 3 * f + phalanx`` with ``f`` the finger's position in the given slot
order and ``phalanx`` 0 proximal, 1 middle, 2 distal.

``edges[i, j]`` is the label of the directed edge from node ``i`` (sender) to
node ``j`` (receiver): 0 none, 1 proximal-to-distal (the sender is nearer the
base), 2 distal-to-proximal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

SlotsLike = np.ndarray | Sequence[int]

__all__ = [
    "N_PHALANGES",
    "PHALANX_NAMES",
    "HandGeometry",
    "from_hand_frame",
    "hand_edges",
    "hand_nodes",
    "node_finger",
    "node_phalanx",
    "place_fingers",
    "slot_transforms",
]

N_PHALANGES = 3
"""Keypoints (nodes) per finger: proximal, middle, distal."""

PHALANX_NAMES = ("proximal", "middle", "distal")


@dataclass(frozen=True)
class HandGeometry:
    """Where the finger slots are.

    Attributes:
        n_slots: number of slots on the regular polygon around the palm axis (>= 1).
        radius: distance of each finger's base centre from the palm axis, metres (> 0).
        angle_offset: angle of slot 0 about the palm axis, radians (finite).
    """

    n_slots: int = 12
    radius: float = 0.031
    angle_offset: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.n_slots, bool) or not isinstance(self.n_slots, int | np.integer):
            raise TypeError(f"n_slots must be an int, got {type(self.n_slots).__name__}")
        if self.n_slots < 1:
            raise ValueError(f"n_slots must be >= 1, got {self.n_slots}")
        if not (math.isfinite(self.radius) and self.radius > 0.0):
            raise ValueError(f"radius must be a finite length > 0 in metres, got {self.radius}")
        if self.radius > 1.0:
            raise ValueError(
                f"radius must be at most 1 m (it is in metres, not millimetres), got {self.radius}"
            )
        if not math.isfinite(self.angle_offset):
            raise ValueError(f"angle_offset must be finite, got {self.angle_offset}")

    def slot_angles(self) -> np.ndarray:
        """Angle of every slot about the palm axis, radians, float64 [n_slots]."""
        return self.angle_offset + 2.0 * np.pi * np.arange(self.n_slots) / self.n_slots


def _check_slots(slots: SlotsLike, geometry: HandGeometry) -> np.ndarray:
    arr = np.asarray(slots)
    if arr.ndim != 1:
        raise ValueError(f"slots must be a 1-D sequence of slot indices, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"slots must hold integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    bad = (arr < 0) | (arr >= geometry.n_slots)
    if bad.any():
        raise ValueError(
            f"slots must be in [0, {geometry.n_slots - 1}] (n_slots={geometry.n_slots}), "
            f"got {arr[bad].tolist()}"
        )
    if np.unique(arr).size != arr.size:
        raise ValueError(f"slots must be distinct (one finger per slot), got {arr.tolist()}")
    return arr


def slot_transforms(
    slots: SlotsLike, geometry: HandGeometry | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transforms from each slot's finger frame to the hand frame.

    ``p_hand = rotations[f] @ p_finger + translations[f]``.

    Args:
        slots: slot index of each finger, int [F], distinct, in [0, n_slots).
        geometry: the slot layout (default :class:`HandGeometry`).

    Returns:
        rotations float64 [F, 3, 3] (proper, det +1) and translations float64 [F, 3].
        Column 0 of a rotation (the finger's +x, palm side) points from the base to
        the palm axis, column 2 (the finger's +z) is the hand's +z.
    """
    geometry = HandGeometry() if geometry is None else geometry
    idx = _check_slots(slots, geometry)
    theta = geometry.slot_angles()[idx]
    c, s = np.cos(theta), np.sin(theta)
    zero, one = np.zeros_like(c), np.ones_like(c)
    ex = np.stack([-c, -s, zero], axis=-1)  # palm side -> toward the axis
    ey = np.stack([s, -c, zero], axis=-1)  # ez x ex, keeps the frame right-handed
    ez = np.stack([zero, zero, one], axis=-1)
    rotations = np.stack([ex, ey, ez], axis=-1)  # columns
    translations = geometry.radius * np.stack([c, s, zero], axis=-1)
    return rotations, translations


def _check_points(points: np.ndarray, n_fingers: int) -> np.ndarray:
    arr = np.asarray(points)
    if arr.ndim < 2 or arr.shape[-1] != 3:
        raise ValueError(f"points must have shape [F, ..., 3], got {arr.shape}")
    if arr.shape[0] != n_fingers:
        raise ValueError(
            f"points has {arr.shape[0]} fingers on axis 0 but slots has {n_fingers} entries"
        )
    if not np.issubdtype(arr.dtype, np.floating):
        raise TypeError(f"points must be floating point, got dtype {arr.dtype}")
    return arr


def place_fingers(
    points: np.ndarray,
    slots: SlotsLike,
    geometry: HandGeometry | None = None,
) -> np.ndarray:
    """Move points from each finger's frame onto its slot in the hand frame.

    Args:
        points: float [F, ..., 3] in finger frames (e.g. keypoints [F, T, 3, 3] or
            vertices [F, T, V, 3]), metres; finger ``f`` goes to ``slots[f]``.
        slots: int [F], distinct slot indices in [0, n_slots).
        geometry: the slot layout (default :class:`HandGeometry`).

    Returns:
        The points in the hand frame, same shape and dtype as ``points``
        (computed in float64).
    """
    geometry = HandGeometry() if geometry is None else geometry
    rot, trans = slot_transforms(slots, geometry)
    arr = _check_points(points, rot.shape[0])
    flat = arr.reshape(arr.shape[0], -1, 3).astype(np.float64)
    out = np.einsum("fij,fkj->fki", rot, flat) + trans[:, None, :]
    return out.reshape(arr.shape).astype(arr.dtype, copy=False)


def from_hand_frame(
    points: np.ndarray,
    slots: SlotsLike,
    geometry: HandGeometry | None = None,
) -> np.ndarray:
    """Inverse of :func:`place_fingers`: hand-frame points [F, ..., 3] back to finger frames."""
    geometry = HandGeometry() if geometry is None else geometry
    rot, trans = slot_transforms(slots, geometry)
    arr = _check_points(points, rot.shape[0])
    flat = arr.reshape(arr.shape[0], -1, 3).astype(np.float64) - trans[:, None, :]
    out = np.einsum("fji,fkj->fki", rot, flat)  # R^T (p - t)
    return out.reshape(arr.shape).astype(arr.dtype, copy=False)


def hand_nodes(
    keypoints: np.ndarray,
    slots: SlotsLike,
    geometry: HandGeometry | None = None,
) -> np.ndarray:
    """Place finger keypoints and lay them out as the hand's node trajectories.

    Args:
        keypoints: float [F, T, 3, 3] finger-frame keypoints (finger, frame, phalanx, xyz),
            e.g. ``SimResult.keypoints`` of the hand's fingers.
        slots: int [F], distinct slot indices.
        geometry: the slot layout (default :class:`HandGeometry`).

    Returns:
        float [T, 3 F, 3] hand-frame positions, node ``3 * f + phalanx``.
    """
    arr = np.asarray(keypoints)
    if arr.ndim != 4 or arr.shape[2] != N_PHALANGES or arr.shape[3] != 3:
        raise ValueError(f"keypoints must have shape [F, T, 3, 3], got {arr.shape}")
    placed = place_fingers(arr, slots, geometry)
    n_fingers, n_frames = arr.shape[:2]
    return placed.transpose(1, 0, 2, 3).reshape(n_frames, n_fingers * N_PHALANGES, 3)


def _check_n_fingers(n_fingers: int) -> int:
    if isinstance(n_fingers, bool) or not isinstance(n_fingers, int | np.integer):
        raise TypeError(f"n_fingers must be an int, got {type(n_fingers).__name__}")
    if n_fingers < 1:
        raise ValueError(f"n_fingers must be >= 1, got {n_fingers}")
    return int(n_fingers)


def hand_edges(n_fingers: int, edge_types: int = 3) -> np.ndarray:
    """Ground-truth graph of a hand of ``n_fingers`` fingers.

    Within each finger: proximal-middle and middle-distal, both directions; no
    edges between fingers and no self edges. ``edges[i, j]`` labels the edge from
    node ``i`` to node ``j``.

    Args:
        n_fingers: F >= 1.
        edge_types: 3 gives labels 0 none, 1 proximal-to-distal (sender nearer the
            base), 2 distal-to-proximal; 2 gives 0 none, 1 edge.

    Returns:
        uint8 [3 F, 3 F].
    """
    n_fingers = _check_n_fingers(n_fingers)
    if edge_types not in (2, 3):
        raise ValueError(f"edge_types must be 2 or 3, got {edge_types}")
    n = N_PHALANGES * n_fingers
    edges = np.zeros((n, n), dtype=np.uint8)
    back = 2 if edge_types == 3 else 1
    for f in range(n_fingers):
        for p in range(N_PHALANGES - 1):
            near, far = N_PHALANGES * f + p, N_PHALANGES * f + p + 1
            edges[near, far] = 1
            edges[far, near] = back
    return edges


def node_finger(n_fingers: int) -> np.ndarray:
    """Finger index (0..F-1, position in the slot order) of every node, int64 [3 F]."""
    n_fingers = _check_n_fingers(n_fingers)
    return np.repeat(np.arange(n_fingers, dtype=np.int64), N_PHALANGES)


def node_phalanx(n_fingers: int) -> np.ndarray:
    """Phalanx (0 proximal, 1 middle, 2 distal) of every node, int64 [3 F]."""
    n_fingers = _check_n_fingers(n_fingers)
    return np.tile(np.arange(N_PHALANGES, dtype=np.int64), n_fingers)
