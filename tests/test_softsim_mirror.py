"""The mirror half (softsim.mirror, SimConfig.mirror): which meshes have one, the maps
between it and the whole, and that simulating it gives the whole finger's motion."""

import dataclasses

import numpy as np
import pytest

from softsim.cable import MAX_PULL
from softsim.mesh import bar_mesh, embed_points, finger_mesh
from softsim.mirror import mirror_half
from softsim.solver import FingerSimulator, SimConfig

E = np.array([3e5, 6e5, 1.2e6, 1.2e6])
NU = np.array([0.3, 0.45, 0.3, 0.49])


@pytest.fixture(scope="module")
def mesh():
    return finger_mesh(resolution=1)


@pytest.fixture(scope="module")
def pair(mesh):
    """The same simulator on the mirror half (the default) and on the whole finger."""
    return (
        FingerSimulator(mesh, SimConfig(), device="cpu"),
        FingerSimulator(mesh, SimConfig(mirror=False), device="cpu"),
    )


def test_the_finger_has_a_half(mesh):
    half = mirror_half(mesh)
    assert half is not None
    h = half.mesh
    assert (h.num_vertices, h.num_tets, int(half.plane.sum())) == (144, 276, 72)
    assert np.all(h.vertices[:, 1] >= 0) and np.all(h.vertices[half.plane, 1] == 0)
    # the same cable and keypoints, embedded in the half
    np.testing.assert_array_equal(h.keypoints(), mesh.keypoints())
    np.testing.assert_array_equal(h.cable_points(), mesh.cable_points())
    np.testing.assert_array_equal(half.expand(h.vertices), mesh.vertices)
    x = np.random.default_rng(0).standard_normal((2, h.num_vertices, 3))
    np.testing.assert_array_equal(half.restrict(half.expand(x)), x)
    assert mirror_half(finger_mesh(resolution=2)) is not None


def test_meshes_without_the_symmetry_have_none(mesh):
    assert mirror_half(bar_mesh(cells=(3, 3, 30))) is None  # no grid plane at y = 0
    assert mirror_half(bar_mesh(cells=(2, 2, 20))) is not None
    moved = mesh.vertices.copy()
    moved[100, 1] += 1e-4  # one vertex off its mirror image
    assert mirror_half(dataclasses.replace(mesh, vertices=moved)) is None
    # a keypoint off the plane: the half could not give it
    kt, kb = embed_points(mesh.vertices, mesh.tets, [[0.0, 0.002, -0.06]])
    off = dataclasses.replace(
        mesh,
        keypoint_tets=np.concatenate([mesh.keypoint_tets[:2], kt]),
        keypoint_bary=np.concatenate([mesh.keypoint_bary[:2], kb]),
    )
    assert mirror_half(off) is None
    sim = FingerSimulator(off, SimConfig(), device="cpu")
    assert sim.model.mirror is None and sim.model.mesh is off  # simulated whole


def test_the_half_model_holds_the_plane(pair):
    half, whole = pair
    assert half.model.mirror is not None and whole.model.mirror is None
    m = half.model
    assert np.all(m.dofs[m.mirror.plane, 1] == -1)
    assert m.num_dofs == 3 * m.num_free - int(m.mirror.plane[~m.mesh.fixed].sum())
    assert m.num_dofs < 0.6 * whole.model.num_dofs and m.bandwidth < whole.model.bandwidth


def test_the_half_moves_as_the_whole(pair, mesh):
    """Full pulls at 0.5 and 1 Hz and a held pull at the four material corners: the same
    keypoints and tensions to rounding, the same Newton iterations, and symmetric
    vertices."""
    half, whole = pair
    t = np.arange(12) / 8.0
    cable = MAX_PULL * np.stack(
        [
            0.5 * (1 - np.cos(2 * np.pi * 0.5 * t)),
            0.5 * (1 - np.cos(2 * np.pi * 1.0 * t)),
            np.minimum(t / 0.4, 1.0) * 0.8,
            0.5 * (1 - np.cos(2 * np.pi * 0.7 * t)),
        ]
    )
    a = half.run(E, NU, cable, record_vertices=True)
    b = whole.run(E, NU, cable, record_vertices=True)
    assert np.abs(b.keypoints[:, -1, 2] - b.keypoints[:, 0, 2]).max() > 0.02  # really bent
    np.testing.assert_allclose(a.keypoints, b.keypoints, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.tension, b.tension, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(a.newton_iterations, b.newton_iterations)
    np.testing.assert_allclose(a.vertices, b.vertices, rtol=0, atol=1e-9)
    image = np.array([np.flatnonzero(np.all(mesh.vertices == p * [1, -1, 1], axis=1))[0]
                      for p in mesh.vertices])  # fmt: skip
    np.testing.assert_array_equal(a.vertices[..., image, :] * [1, -1, 1], a.vertices)
    np.testing.assert_allclose(half.settled(6e5, 0.45), whole.settled(6e5, 0.45), atol=1e-12)


def test_an_external_force_is_solved_whole(pair, mesh):
    """A static solve with a load the half cannot take (sideways, along y) runs the whole
    mesh and equals the whole simulator's."""
    half, whole = pair
    load = np.zeros((1, mesh.num_vertices, 3))
    load[0, mesh.vertices[:, 2] < -0.1, 1] = 1e-3  # a sideways push at the tip
    a = half.static_equilibrium([6e5], [0.45], load)
    b = whole.static_equilibrium([6e5], [0.45], load)
    assert np.abs(a[0, :, 1] - mesh.vertices[:, 1]).max() > 1e-4  # pushed sideways
    np.testing.assert_array_equal(a, b)
