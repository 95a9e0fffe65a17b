"""Finger and bar meshes: geometry, keypoints, cable route, surface, validation."""

import numpy as np
import pytest

from softsim.mesh import FingerGeometry, bar_mesh, embed_points, finger_mesh


@pytest.fixture(scope="module")
def mesh():
    return finger_mesh(FingerGeometry(), resolution=1)


def test_finger_dimensions_and_frame(mesh):
    v = mesh.vertices
    assert v.dtype == np.float64 and mesh.tets.dtype == np.int32
    lo, hi = v.min(0), v.max(0)
    np.testing.assert_allclose(hi - lo, [0.015, 0.015, 0.103], atol=1e-12)
    assert hi[2] == pytest.approx(0.0) and lo[2] == pytest.approx(-0.103)  # points along -z
    # the base face (z = 0) is fixed, nothing else
    np.testing.assert_array_equal(mesh.fixed, np.isclose(v[:, 2], 0.0))
    np.testing.assert_allclose(v[mesh.fixed].mean(0)[:2], 0.0, atol=1e-12)
    assert np.all(mesh.tet_volumes() > 0)


def test_three_palm_side_notches(mesh):
    g = FingerGeometry()
    depth = np.linspace(0, g.length, 2001)
    top = g.palm_surface(depth)
    # three local minima (the V apexes) at the notch positions, depth 9 mm
    minima = depth[1:-1][(top[1:-1] < top[:-2]) & (top[1:-1] <= top[2:])]
    np.testing.assert_allclose(minima, g.notch_positions, atol=1e-4)
    np.testing.assert_allclose(
        g.palm_surface(np.array(g.notch_positions)), g.thickness / 2 - g.notch_depth
    )
    # the mesh follows it: palm-side extent at each apex; the back (-x) is flat
    for c in g.notch_positions:
        layer = np.isclose(-mesh.vertices[:, 2], c)
        assert mesh.vertices[layer, 0].max() == pytest.approx(g.thickness / 2 - g.notch_depth)
    assert mesh.vertices[:, 0].min() == pytest.approx(-g.thickness / 2)
    # volume: bar minus three V prisms
    notch_area = 0.5 * g.notch_width * g.notch_depth
    expected = (g.length * g.thickness - 3 * notch_area) * g.width
    assert mesh.tet_volumes().sum() == pytest.approx(expected, rel=1e-9)


def test_keypoints_one_per_phalanx(mesh):
    kp = mesh.keypoints()
    assert kp.shape == (3, 3)
    spacing = np.linalg.norm(np.diff(kp, axis=0), axis=1)
    assert np.all((spacing > 0.027) & (spacing < 0.030))
    np.testing.assert_allclose(mesh.keypoint_bary.sum(1), 1.0)
    assert np.all(mesh.keypoint_bary >= 0)
    g = FingerGeometry()
    np.testing.assert_allclose(-kp[:, 2], g.keypoint_positions, atol=1e-12)


def test_cable_route_on_palm_side_inside_mesh(mesh):
    pts = mesh.cable_points()
    assert np.all(pts[:, 0] > 0)  # palm side
    assert np.all(np.diff(pts[:, 2]) < 0)  # from the base to the anchor
    assert -pts[-1, 2] == pytest.approx(FingerGeometry().cable_anchor)
    np.testing.assert_allclose(mesh.cable_exit, [FingerGeometry().cable_offset, 0, 0])
    assert np.all(mesh.cable_bary >= 0)
    np.testing.assert_allclose(mesh.cable_bary.sum(1), 1.0)


def test_surface_is_closed_and_outward(mesh):
    tri = mesh.surface_triangles
    p = mesh.vertices[tri]
    # divergence theorem: the signed volume of the surface equals the mesh volume
    vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    assert vol == pytest.approx(mesh.tet_volumes().sum(), rel=1e-9)
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # watertight


def test_mesh_is_mirror_symmetric_in_y(mesh):
    v = mesh.vertices
    key = {tuple(np.round(t, 9)) for t in v}
    assert key == {tuple(np.round(t * [1, -1, 1], 9)) for t in v}
    tets = {frozenset(tuple(np.round(v[i], 9)) for i in t) for t in mesh.tets}
    mirrored = {frozenset(tuple(np.round(v[i] * [1, -1, 1], 9)) for i in t) for t in mesh.tets}
    assert tets == mirrored


def test_resolution_refines():
    a, b = finger_mesh(resolution=1), finger_mesh(resolution=2)
    assert b.num_tets > 4 * a.num_tets
    assert b.tet_volumes().sum() == pytest.approx(a.tet_volumes().sum(), rel=1e-9)


def test_bar_has_no_notches():
    bar = bar_mesh(0.1, 0.01, 0.01, cells=(2, 2, 10))
    assert bar.tet_volumes().sum() == pytest.approx(0.1 * 0.01 * 0.01, rel=1e-9)
    assert bar.num_tets == 2 * 2 * 10 * 6
    assert -bar.keypoints()[-1, 2] == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"length": -0.1}, "length"),
        ({"notch_depth": 0.02}, "notch_depth"),
        ({"notch_positions": (0.017, 0.02, 0.073)}, "notch_positions"),
        ({"cable_offset": 0.01}, "cable_offset"),
        ({"cable_anchor": 0.05}, "cable_anchor"),
        ({"keypoint_positions": (0.03, 0.06, 0.2)}, "keypoint_positions"),
    ],
)
def test_geometry_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        FingerGeometry(**kwargs)


@pytest.mark.parametrize("res", [0, -1, 1.5, True])
def test_resolution_validation(res):
    with pytest.raises(ValueError, match="resolution"):
        finger_mesh(resolution=res)


def test_embed_outside_raises(mesh):
    with pytest.raises(ValueError, match="cable"):
        embed_points(mesh.vertices, mesh.tets, [[0.0, 0.0, -0.05], [0.05, 0.0, -0.05]], "cable")
    t, b = embed_points(mesh.vertices, mesh.tets, [[0.001, 0.002, -0.05]])
    corners = mesh.vertices[mesh.tets[t[0]]]
    np.testing.assert_allclose(b[0] @ corners, [0.001, 0.002, -0.05], atol=1e-12)
