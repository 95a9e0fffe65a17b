"""Pictures: library functions on a synthetic tet bar, the CLI on a tiny simulated trial."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from PIL import Image

from softsim.hand import place_fingers
from softsim.tools.render import (
    RenderStyle,
    embedded_points,
    hand_trial_signals,
    main,
    plot_keypoint_trajectories,
    render_frame,
    render_trial,
    scene_limits,
    shade_triangles,
)

# Kuhn split of the unit cube into 6 tetrahedra (corner index = 4 x + 2 y + z).
_KUHN = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]


def bar_tets(n=(1, 1, 4), size=(0.015, 0.015, 0.1)):
    """A tet bar hanging from z = 0 down to z = -size[2]: vertices [V, 3], tets [E, 4], surface."""
    nx, ny, nz = n
    grid = np.stack(np.meshgrid(*(np.arange(k + 1) for k in n), indexing="ij"), axis=-1).reshape(
        -1, 3
    )
    index = {tuple(g): i for i, g in enumerate(grid)}
    vertices = grid / np.array(n) * np.array(size)
    vertices[:, 0] -= size[0] / 2
    vertices[:, 1] -= size[1] / 2
    vertices[:, 2] *= -1.0
    tets = []
    for i, j, k in itertools.product(range(nx), range(ny), range(nz)):
        corner = [index[(i + a, j + b, k + c)] for a in (0, 1) for b in (0, 1) for c in (0, 1)]
        tets += [[corner[q] for q in t] for t in _KUHN]
    tets = np.array(tets, dtype=np.int32)
    faces: dict[tuple[int, ...], tuple[int, int, int]] = {}
    for t in tets:
        for face in itertools.combinations(t, 3):
            key = tuple(sorted(face))
            if key in faces:
                del faces[key]
            else:
                faces[key] = face
    surface = np.array(list(faces.values()), dtype=np.int32)
    return vertices, tets, surface


def bent_trial(vertices, n_frames=3, max_shift=0.01):
    """Vertices [T, V, 3]: the bar sheared toward +x, more and more, quadratically in depth."""
    depth = -vertices[:, 2] / np.abs(vertices[:, 2]).max()
    shift = np.linspace(0.0, max_shift, n_frames)[:, None] * depth[None] ** 2
    out = np.repeat(vertices[None], n_frames, axis=0)
    out[..., 0] += shift
    return out


def test_embedded_points_reproduce_vertices_and_centroids():
    vertices, tets, _ = bar_tets()
    # Weight 1 on corner k recovers that vertex; equal weights give the centroid.
    ids = np.array([0, 3, 5])
    bary = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0.25, 0.25, 0.25, 0.25]])
    pts = embedded_points(vertices, tets, ids, bary)
    np.testing.assert_allclose(pts[0], vertices[tets[0, 0]])
    np.testing.assert_allclose(pts[1], vertices[tets[3, 2]])
    np.testing.assert_allclose(pts[2], vertices[tets[5]].mean(axis=0))
    # Leading dims are kept.
    batch = np.broadcast_to(vertices, (2, 3, *vertices.shape))
    assert embedded_points(batch, tets, ids, bary).shape == (2, 3, 3, 3)
    with pytest.raises(ValueError, match="point_bary"):
        embedded_points(vertices, tets, ids, bary[:2])


def test_shading_follows_the_light():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]]], float)
    rgba = shade_triangles(tri, "white", light=(0.0, 0.0, 1.0), ambient=0.2)
    # Facing the light: full brightness; edge-on: ambient only. Winding does not matter.
    np.testing.assert_allclose(rgba[0], [1, 1, 1, 1])
    np.testing.assert_allclose(rgba[1, :3], 0.2)
    np.testing.assert_allclose(shade_triangles(tri[:, ::-1], "white", (0, 0, 1), 0.2), rgba)


def test_scene_limits_cubic_and_enclosing():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -4.0]])
    lim = scene_limits(pts, None, margin=0.0)
    np.testing.assert_allclose(lim[:, 1] - lim[:, 0], 4.0)
    np.testing.assert_allclose(lim.mean(axis=1), [0.5, 1.0, -2.0])
    with pytest.raises(ValueError, match="at least one"):
        scene_limits(None)


def test_render_frame_and_trial(tmp_path):
    vertices, tets, surface = bar_tets()
    trial = bent_trial(vertices, n_frames=3)  # [T, V, 3]
    fingers = np.stack([trial, trial])  # [F=2, T, V, 3]
    kp_ids, kp_bary = np.array([1, 10, 20]), np.full((3, 4), 0.25)
    cable_ids, cable_bary = np.array([2, 8, 14, 22]), np.full((4, 4), 0.25)
    kp = embedded_points(fingers, tets, kp_ids, kp_bary)  # [F, T, 3, 3]
    cable = embedded_points(fingers, tets, cable_ids, cable_bary)
    hand = place_fingers(fingers, [0, 6])
    style = RenderStyle(size=(2.0, 2.0), dpi=40)

    fig = render_frame(
        hand[:, -1], surface, place_fingers(kp, [0, 6])[:, -1], cable[:, -1], style=style
    )
    png = tmp_path / "frame.png"
    fig.savefig(png)
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size == (80, 80)
        # Something was drawn: the picture is not one flat colour.
        assert len(im.convert("RGB").getcolors(maxcolors=100000)) > 10

    gif = tmp_path / "trial.gif"
    n = render_trial(gif, hand, surface, kp, cable, fps=8.0, title="bar", style=style)
    assert n == 3
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 3 and im.size == (80, 80)
        first = np.asarray(im.convert("RGB"))
        im.seek(2)
        last = np.asarray(im.convert("RGB"))
    assert np.any(first != last), "the animation should move"
    assert render_trial(tmp_path / "every.gif", hand, surface, every=2, style=style) == 2


def test_render_validates_shapes():
    vertices, _, surface = bar_tets()
    with pytest.raises(ValueError, match=r"vertices must have shape \[F, V, 3\]"):
        render_frame(vertices, surface)
    with pytest.raises(ValueError, match="triangles"):
        render_frame(vertices[None], surface + 1000)
    with pytest.raises(ValueError, match="keypoints"):
        render_frame(vertices[None], surface, keypoints=np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="every"):
        render_trial("x.gif", vertices[None, None], surface, every=0)
    with pytest.raises(ValueError, match="dpi"):
        RenderStyle(dpi=5)


def test_keypoint_trajectory_plot(tmp_path):
    t = np.arange(12) / 8.0
    nodes = np.zeros((12, 6, 3))
    nodes[..., 0] = np.sin(t)[:, None]
    fig = plot_keypoint_trajectories(nodes, 8.0, actions=np.zeros((12, 2)))
    assert len(fig.axes) == 4
    # Finger 1's distal x line holds the data, in mm.
    line = next(ln for ln in fig.axes[0].lines if ln.get_label() == "finger 1 distal")
    np.testing.assert_allclose(line.get_ydata(), np.sin(t) * 1000.0)
    fig.savefig(tmp_path / "kp.png")
    with pytest.raises(ValueError, match="actions"):
        plot_keypoint_trajectories(nodes, 8.0, actions=np.zeros((12, 3)))
    with pytest.raises(ValueError, match="multiple of 3"):
        plot_keypoint_trajectories(nodes[:, :4], 8.0)


def test_hand_trial_signals():
    sig = hand_trial_signals(3, 17, 8.0, period=2.0, max_pull=0.02)
    assert sig.shape == (3, 17)
    np.testing.assert_allclose(sig[:, 0], 0.0)
    assert sig[0, 8] == pytest.approx(0.02)  # finger 0 fully pulled at period / 2 = 1 s
    assert sig[0, 16] == pytest.approx(0.0, abs=1e-12)
    assert not np.allclose(sig[0], sig[1])
    with pytest.raises(ValueError, match="period"):
        hand_trial_signals(3, 17, 8.0, period=0.0, max_pull=0.02)


def test_cli_rejects_bad_arguments_before_simulating(tmp_path, capsys):
    for argv, message in (
        (["--slots", "0,12"], "slots must be in [0, 11]"),
        (["--slots", "3,3"], "distinct"),
        (["--slots", "a"], "invalid literal"),
        (["--frames", "1"], "--frames must be >= 2"),
        (["--every", "0"], "--every must be >= 1"),
        (["--dpi", "5"], "dpi must be >= 20"),
    ):
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "never"), *argv])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_cli_writes_png_and_gif(tmp_path):
    out = tmp_path / "img"
    assert main(["--out", str(out), "--frames", "3", "--resolution", "1", "--dpi", "30",
                 "--slots", "0,6"]) == 0  # fmt: skip
    for name in ("finger_frame.png", "hand_frame.png", "hand_keypoints.png"):
        with Image.open(out / name) as im:
            assert im.format == "PNG" and min(im.size) > 50
    for name in ("finger_trial.gif", "hand_trial.gif"):
        with Image.open(out / name) as im:
            assert im.format == "GIF" and im.n_frames == 3
