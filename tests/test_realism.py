"""Realism statistics against hand-computed answers on synthetic trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from softsim.hand import HandGeometry, hand_edges, hand_nodes, node_finger, node_phalanx
from softsim.tools.realism import (
    ORIGINAL,
    Reference,
    axis_distance,
    finger_keypoints,
    frame_motion,
    full_pull_signal,
    keypoint_spacing,
    main,
    markdown_table,
    realism_statistics,
    sort_nodes,
    sweep_range,
)


def straight_finger(spacing=(28.0, 29.0), n_frames=5):
    """One finger [T, 3, 3] hanging straight down from (0, 0, -10) in the finger frame."""
    z = np.array([-10.0, -10.0 - spacing[0], -10.0 - spacing[0] - spacing[1]])
    kp = np.zeros((n_frames, 3, 3))
    kp[:, :, 2] = z
    return kp


def test_spacing_hand_computed():
    kp = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, -12.0]])
    np.testing.assert_allclose(keypoint_spacing(kp), [5.0, 12.0])
    batch = np.broadcast_to(kp, (2, 7, 3, 3))
    assert keypoint_spacing(batch).shape == (2, 7, 2)
    with pytest.raises(ValueError, match=r"\[\.\.\., 3, 3\]"):
        keypoint_spacing(np.zeros((4, 3)))


def test_sweep_is_trajectory_diameter():
    # A point going around a unit-radius circle (and one standing still): diameters 2 and 0.
    t = np.linspace(0.0, 2 * np.pi, 41)
    moving = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=-1)
    still = np.tile([[5.0, 5.0, 5.0]], (41, 1))
    traj = np.stack([moving, still], axis=1)[None]  # [1, T, 2, 3]
    np.testing.assert_allclose(sweep_range(traj), [[2.0, 0.0]], atol=1e-12)
    # Largest distance between any two positions, not first-to-last displacement.
    line = np.array([[0.0, 0, 0], [3.0, 0, 0], [-1.0, 0, 0], [0.5, 0, 0]])[None, :, None]
    np.testing.assert_allclose(sweep_range(line), [[4.0]])
    # Time on another axis.
    np.testing.assert_allclose(sweep_range(line[0].transpose(1, 0, 2), time_axis=1), [4.0])
    with pytest.raises(ValueError, match="time_axis"):
        sweep_range(line, time_axis=-1)


def test_axis_distance_and_frame_motion():
    np.testing.assert_allclose(axis_distance(np.array([[3.0, 4.0, -7.0], [0, 0, 1]])), [5, 0])
    traj = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0], [1.0, 2.0, 2.0]])[None, :, None]
    np.testing.assert_allclose(frame_motion(traj), [[[1.0], [2.0], [2.0]]])
    with pytest.raises(ValueError, match="at least 2 frames"):
        frame_motion(traj[:, :1])
    with pytest.raises(ValueError, match="NaN"):
        frame_motion(np.full((1, 3, 1, 3), np.nan))
    with pytest.raises(TypeError, match="floating"):
        axis_distance(np.zeros((2, 3), dtype=np.int32))


def test_finger_keypoints_layout():
    nodes = np.arange(2 * 3 * 6 * 3, dtype=float).reshape(2, 3, 6, 3)
    kp = finger_keypoints(nodes)
    assert kp.shape == (2, 3, 2, 3, 3)
    np.testing.assert_array_equal(kp[:, :, 1, 2], nodes[:, :, 5])
    with pytest.raises(ValueError, match="multiple of 3"):
        finger_keypoints(np.zeros((1, 2, 4, 3)))


def test_statistics_of_a_synthetic_hand():
    """Two fingers on a 31 mm hand; the distal keypoint of one moves 1 mm per frame in x."""
    n_frames = 5
    finger = straight_finger(n_frames=n_frames)
    moving = finger.copy()
    moving[:, 2, 0] += np.arange(n_frames) * 1.0  # distal keypoint, 0..4 mm toward the palm
    kp = np.stack([finger, moving])  # [F=2, T, 3, 3] finger frame, mm
    geom = HandGeometry(radius=31.0 / 1000.0)
    nodes_m = hand_nodes(kp / 1000.0, [0, 6], geom)  # place in metres
    stats = realism_statistics(nodes_m[None] * 1000.0)
    assert stats.n_samples == 1 and stats.n_frames == n_frames and stats.n_fingers == 2
    # The moving finger's distal spacing grows from 29 to hypot(29, 4).
    d2 = np.hypot(29.0, np.arange(n_frames))
    assert stats.spacing_proximal_middle == pytest.approx(28.0)
    assert stats.spacing_middle_distal == pytest.approx(
        (29.0 * n_frames + d2.sum()) / (2 * n_frames)
    )
    assert stats.spacing_min == pytest.approx(28.0)
    assert stats.spacing_max == pytest.approx(d2[-1])
    assert stats.sweep_proximal == pytest.approx(0.0, abs=1e-9)
    assert stats.sweep_middle == pytest.approx(0.0, abs=1e-9)
    assert stats.sweep_distal == pytest.approx(2.0)  # mean of 0 and 4
    assert stats.sweep_distal_min == pytest.approx(0.0, abs=1e-9)
    assert stats.sweep_distal_max == pytest.approx(4.0)
    assert stats.proximal_axis_distance == pytest.approx(31.0)
    assert stats.proximal_axis_distance_rest == pytest.approx(31.0)
    # 6 nodes x 4 steps: 4 ones and 20 zeros.
    assert stats.motion_median == pytest.approx(0.0, abs=1e-9)
    assert stats.motion_p95 == pytest.approx(np.percentile([1.0] * 4 + [0.0] * 20, 95))
    assert stats.motion_max == pytest.approx(1.0)


def test_statistics_validation():
    with pytest.raises(ValueError, match=r"\[S, T, N, 3\]"):
        realism_statistics(np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        realism_statistics(np.zeros((1, 1, 3, 3)))


def test_markdown_table_lists_every_reference():
    kp = straight_finger()
    kp[:, 2, 0] = np.linspace(0.0, 42.0, kp.shape[0])
    nodes = hand_nodes(kp[None] / 1000.0, [2])[None] * 1000.0
    table = markdown_table(realism_statistics(nodes))
    lines = table.splitlines()
    assert lines[0].startswith("| statistic (mm) | ours | original")
    assert len(lines) == 2 + len(ORIGINAL) + 2
    assert "| sweep over a trial, distal | 42.00 (42.00-42.00) | 40-45 |" in table
    assert "~31" in table


def test_reference_range():
    r = Reference(27.0, 30.0)
    assert str(r) == "27-30" and str(Reference(5.0, 5.0)) == "~5"
    assert r.contains(28.0) and not r.contains(31.0) and r.contains(31.0, tolerance=0.05)


def test_full_pull_signal():
    sig = full_pull_signal(9, 8.0, np.array([0.5, 1.0]), 0.02)
    assert sig.shape == (2, 9)
    np.testing.assert_allclose(sig[:, 0], 0.0)
    # 0.5 Hz peaks after 1 s (frame 8), 1 Hz after 0.5 s (frame 4) and is back at 0 at 1 s.
    assert sig[0, 8] == pytest.approx(0.02) and sig[1, 4] == pytest.approx(0.02)
    assert sig[1, 8] == pytest.approx(0.0, abs=1e-15)
    assert sig.min() >= 0.0 and sig.max() <= 0.02 + 1e-15
    with pytest.raises(ValueError, match="max_pull"):
        full_pull_signal(9, 8.0, np.array([1.0]), -1.0)
    with pytest.raises(ValueError, match="frequencies"):
        full_pull_signal(9, 8.0, np.array([0.0]), 0.02)
    with pytest.raises(ValueError, match="n_frames"):
        full_pull_signal(1, 8.0, np.array([1.0]), 0.02)


def _synthetic_hand(n_frames=6):
    """Two fingers in slots 0, 6 (mm); finger 1's distal keypoint moves 2 mm per frame."""
    finger = straight_finger(n_frames=n_frames)
    moving = finger.copy()
    moving[:, 2, 0] += 2.0 * np.arange(n_frames)
    return hand_nodes(np.stack([finger, moving]) / 1000.0, [0, 6]) * 1000.0  # [T, 6, 3]


def test_sort_nodes_undoes_a_shuffle():
    nodes = np.stack([_synthetic_hand(), _synthetic_hand() + 1.0])  # [S=2, T, N=6, 3]
    rng = np.random.default_rng(4)
    perms = np.stack([rng.permutation(6) for _ in range(2)])
    shuffled = np.stack([nodes[s][:, perms[s]] for s in range(2)])
    finger = np.stack([node_finger(2)[p] for p in perms])
    phalanx = np.stack([node_phalanx(2)[p] for p in perms])
    np.testing.assert_array_equal(sort_nodes(shuffled, finger, phalanx), nodes)
    with pytest.raises(ValueError, match="node_finger"):
        sort_nodes(shuffled, finger[:, :3], phalanx)


def test_cli_measures_a_store(tmp_path, capsys):
    import json

    from softsim.store import write_store

    nodes = np.stack([_synthetic_hand()] * 2).astype(np.float32)  # [S=2, T=6, N=6, 3] mm
    s, t = nodes.shape[:2]
    perm = np.array([5, 0, 3, 1, 4, 2])
    arrays = {
        "positions": nodes[:, :, perm],
        "actions": np.zeros((s, t, 2), np.float32),
        "edges": np.stack([hand_edges(2)[np.ix_(perm, perm)]] * s),
        "node_finger": np.stack([node_finger(2)[perm]] * s).astype(np.int16),
        "node_phalanx": np.stack([node_phalanx(2)[perm]] * s).astype(np.int8),
        "node_permutation": np.stack([perm] * s).astype(np.int16),
    }
    path = tmp_path / "test_shuffle.zarr"
    write_store(path, arrays, {"split": "test_shuffle", "fps": 8.0})
    out = tmp_path / "r.json"
    assert main(["--store", str(path), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| sweep over a trial, distal | 5.00 (0.00-10.00) | 40-45 |" in printed
    payload = json.loads(out.read_text())
    assert payload["unit"] == "mm" and payload["run"]["samples"] == 2
    assert payload["statistics"]["sweep_distal_max"] == pytest.approx(10.0, rel=1e-6)
    assert payload["statistics"]["proximal_axis_distance"] == pytest.approx(31.0, rel=1e-6)
    assert payload["statistics"]["motion_max"] == pytest.approx(2.0, rel=1e-5)


def test_cli_simulates_full_pulls(tmp_path, capsys):
    """A tiny run with the real simulator: one 0.5 Hz trial of 9 frames reaches full pull."""
    import json

    out = tmp_path / "sim.json"
    argv = ["--youngs", "6e5", "--poisson", "0.45", "--frequencies", "0.5", "--frames", "9"]
    assert main([*argv, "--json", str(out)]) == 0
    assert "| keypoint spacing, proximal-middle |" in capsys.readouterr().out
    payload = json.loads(out.read_text())
    stats, run = payload["statistics"], payload["run"]
    assert run["trials"] == 1 and stats["n_frames"] == 9
    # Fingers bend under a pull: the distal keypoint sweeps more than the proximal one.
    assert stats["sweep_distal"] > stats["sweep_middle"] > stats["sweep_proximal"] >= 0.0
    assert 20.0 < stats["spacing_proximal_middle"] < 35.0
    with pytest.raises(SystemExit):
        main(["--frequencies", "0.01", "--frames", "5"])  # never reaches full pull
