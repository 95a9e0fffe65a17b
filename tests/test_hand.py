"""Finger placement on the hand and the ground-truth graph."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softsim.hand import (
    HandGeometry,
    from_hand_frame,
    hand_edges,
    hand_nodes,
    node_finger,
    node_phalanx,
    place_fingers,
    slot_transforms,
)


def test_geometry_defaults_and_validation():
    g = HandGeometry()
    assert g.n_slots == 12 and g.radius == pytest.approx(0.031)
    np.testing.assert_allclose(np.diff(g.slot_angles()), np.deg2rad(30.0))
    with pytest.raises(ValueError, match="n_slots"):
        HandGeometry(n_slots=0)
    with pytest.raises(TypeError, match="n_slots"):
        HandGeometry(n_slots=12.0)
    with pytest.raises(ValueError, match="radius"):
        HandGeometry(radius=-0.01)
    with pytest.raises(ValueError, match="radius"):
        HandGeometry(radius=31.0)  # millimetres by mistake
    with pytest.raises(ValueError, match="radius"):
        HandGeometry(radius=float("nan"))
    with pytest.raises(ValueError, match="angle_offset"):
        HandGeometry(angle_offset=float("inf"))


def test_base_on_slot_angle_and_radius():
    g = HandGeometry()
    slots = np.arange(12)
    base = place_fingers(np.zeros((12, 1, 3)), slots, g)[:, 0]
    np.testing.assert_allclose(np.hypot(base[:, 0], base[:, 1]), 0.031, atol=1e-12)
    np.testing.assert_allclose(base[:, 2], 0.0, atol=1e-12)
    angles = np.arctan2(base[:, 1], base[:, 0])
    expected = np.deg2rad(30.0 * slots)
    np.testing.assert_allclose(np.cos(angles - expected), 1.0, atol=1e-12)
    # Slot 3 is a quarter turn: its base is on +y.
    np.testing.assert_allclose(base[3], [0.0, 0.031, 0.0], atol=1e-12)


def test_palm_side_faces_axis_and_fingers_point_down():
    g = HandGeometry()
    slots = [0, 3, 6, 9, 11]
    pts = np.array([[[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.0, 0.0, -0.05]]] * len(slots))
    out = place_fingers(pts, slots, g)
    r = np.hypot(out[..., 0], out[..., 1])
    # +x in the finger frame moves toward the palm axis by exactly that amount.
    np.testing.assert_allclose(r[:, 1], 0.031 - 0.005, atol=1e-12)
    # The finger's -z is the hand's -z; the radius does not change along it.
    np.testing.assert_allclose(out[:, 2, 2], -0.05, atol=1e-12)
    np.testing.assert_allclose(r[:, 2], 0.031, atol=1e-12)
    # Slot 0: finger +x is hand -x, finger +y is hand -y (proper rotation).
    rot, trans = slot_transforms([0], g)
    np.testing.assert_allclose(rot[0], [[-1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(trans[0], [0.031, 0, 0])


def test_rotations_are_proper():
    rot, _ = slot_transforms(range(12))
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_fingers=st.integers(1, 12),
    radius=st.floats(0.005, 0.2),
    offset=st.floats(-math.pi, math.pi),
)
def test_rigid_and_round_trip(seed, n_fingers, radius, offset):
    rng = np.random.default_rng(seed)
    g = HandGeometry(radius=radius, angle_offset=offset)
    slots = rng.permutation(12)[:n_fingers]
    pts = rng.normal(scale=0.05, size=(n_fingers, 4, 5, 3))
    out = place_fingers(pts, slots, g)
    assert out.shape == pts.shape
    # Distances within a finger are preserved.
    flat_in = pts.reshape(n_fingers, -1, 3)
    flat_out = out.reshape(n_fingers, -1, 3)
    d_in = np.linalg.norm(flat_in[:, :, None] - flat_in[:, None], axis=-1)
    d_out = np.linalg.norm(flat_out[:, :, None] - flat_out[:, None], axis=-1)
    np.testing.assert_allclose(d_out, d_in, atol=1e-12)
    np.testing.assert_allclose(from_hand_frame(out, slots, g), pts, atol=1e-12)


def test_dtype_kept_and_points_validated():
    pts = np.zeros((2, 7, 3, 3), dtype=np.float32)
    assert place_fingers(pts, [1, 5]).dtype == np.float32
    with pytest.raises(ValueError, match="fingers"):
        place_fingers(pts, [1, 5, 7])
    with pytest.raises(ValueError, match=r"\[F, \.\.\., 3\]"):
        place_fingers(np.zeros((2, 4)), [0, 1])
    with pytest.raises(TypeError, match="floating"):
        place_fingers(np.zeros((2, 1, 3), dtype=np.int64), [0, 1])


def test_slots_validated():
    pts = np.zeros((2, 1, 3))
    with pytest.raises(ValueError, match=r"slots must be in \[0, 11\]"):
        place_fingers(pts, [0, 12])
    with pytest.raises(ValueError, match=r"slots must be in"):
        place_fingers(pts, [-1, 2])
    with pytest.raises(ValueError, match="distinct"):
        place_fingers(pts, [4, 4])
    with pytest.raises(TypeError, match="integers"):
        place_fingers(pts, [0.0, 1.0])
    with pytest.raises(ValueError, match="1-D"):
        place_fingers(pts, [[0, 1]])
    with pytest.raises(ValueError, match=r"\[0, 5\]"):
        place_fingers(pts, [0, 6], HandGeometry(n_slots=6))


def test_hand_nodes_layout():
    rng = np.random.default_rng(0)
    kp = rng.normal(scale=0.03, size=(4, 6, 3, 3))
    slots = [0, 3, 6, 9]
    nodes = hand_nodes(kp, slots)
    assert nodes.shape == (6, 12, 3)
    placed = place_fingers(kp, slots)
    for f in range(4):
        for p in range(3):
            np.testing.assert_array_equal(nodes[:, 3 * f + p], placed[f, :, p])
    with pytest.raises(ValueError, match=r"\[F, T, 3, 3\]"):
        hand_nodes(kp[:, :, :2], slots)


def test_edges_four_fingers():
    e = hand_edges(4)
    assert e.shape == (12, 12) and e.dtype == np.uint8
    off_diagonal = ~np.eye(12, dtype=bool)
    assert off_diagonal.sum() == 132
    assert np.count_nonzero(e) == 16
    assert np.all(np.diag(e) == 0)
    finger = node_finger(4)
    phalanx = node_phalanx(4)
    for i, j in zip(*np.nonzero(e), strict=True):
        assert finger[i] == finger[j], "no edges between fingers"
        assert abs(int(phalanx[i]) - int(phalanx[j])) == 1
        assert e[i, j] == (1 if phalanx[i] < phalanx[j] else 2)
    # Explicit labels for finger 1 (nodes 3, 4, 5).
    assert e[3, 4] == 1 and e[4, 5] == 1
    assert e[4, 3] == 2 and e[5, 4] == 2
    assert e[3, 5] == 0 and e[5, 3] == 0
    # Proximal-to-distal and distal-to-proximal are transposes of each other.
    np.testing.assert_array_equal(e == 1, (e == 2).T)


def test_edges_three_fingers_and_two_types():
    e = hand_edges(3)
    assert e.shape == (9, 9) and np.count_nonzero(e) == 12
    e2 = hand_edges(3, edge_types=2)
    np.testing.assert_array_equal(e2, (e > 0).astype(np.uint8))
    np.testing.assert_array_equal(e2, e2.T)
    with pytest.raises(ValueError, match="edge_types"):
        hand_edges(3, edge_types=4)
    with pytest.raises(ValueError, match="n_fingers"):
        hand_edges(0)
    with pytest.raises(TypeError, match="n_fingers"):
        hand_edges(2.0)


def test_node_helpers():
    np.testing.assert_array_equal(node_finger(3), [0, 0, 0, 1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(node_phalanx(3), [0, 1, 2, 0, 1, 2, 0, 1, 2])
    n = np.arange(12)
    np.testing.assert_array_equal(3 * node_finger(4) + node_phalanx(4), n)
    with pytest.raises(ValueError, match="n_fingers"):
        node_phalanx(-1)
