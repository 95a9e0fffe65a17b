"""Procedural tetrahedral meshes of the soft finger and of a straight test bar.

Frame (the "finger frame"): the origin is the centre of the fixed base face,
the finger points along -z (down; gravity is -z), the palm side (notches and
cable) faces +x, so pulling the cable bends the tip toward +x.

The finger imitates the SOFA SoftRobots cable finger: a bar of about
103 x 15 x 15 mm with three V-notches on the palm side, which make three
phalanges (proximal, middle, distal) hinged on thin bridges. The mesh is a
mapped hexahedral grid split into six tetrahedra per cell (Kuhn/Freudenthal
split, conforming across cells); in a notch the grid columns are compressed
so that the palm-side surface follows the V.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "FingerGeometry",
    "TetMesh",
    "bar_mesh",
    "embed_points",
    "finger_mesh",
    "surface_of",
]


@dataclass(frozen=True)
class FingerGeometry:
    """Dimensions of the finger [m]; positions along the finger are distances from the base."""

    length: float = 0.103
    """Base-to-tip length (along -z)."""
    width: float = 0.015
    """Extent along y."""
    thickness: float = 0.015
    """Extent along x (the bending direction)."""
    notch_positions: tuple[float, float, float] = (0.017, 0.045, 0.073)
    """Distance from the base of each V-notch's apex."""
    notch_depth: float = 0.009
    """Depth of each notch from the palm-side surface (x = +thickness/2)."""
    notch_width: float = 0.008
    """Opening of each notch at the palm-side surface (along z)."""
    keypoint_positions: tuple[float, float, float] = (0.031, 0.059, 0.088)
    """Distance from the base of the proximal, middle and distal keypoints (on the axis)."""
    cable_offset: float = 0.0045
    """x position of the cable (palm side, > 0)."""
    cable_anchor: float = 0.099
    """Distance from the base of the cable's anchor near the tip."""

    def __post_init__(self) -> None:
        for name in ("length", "width", "thickness", "notch_depth", "notch_width"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"FingerGeometry.{name} must be finite and > 0 m, got {value!r}")
        if len(self.notch_positions) != 3 or len(self.keypoint_positions) != 3:
            raise ValueError(
                "FingerGeometry needs exactly 3 notch_positions and 3 keypoint_positions"
            )
        half = self.notch_width / 2
        notches = sorted(self.notch_positions)
        for a, b in itertools.pairwise([0.0, *notches, self.length]):
            if b - a < (half if a == 0.0 or b == self.length else 2 * half):
                raise ValueError(
                    "FingerGeometry.notch_positions must lie in (notch_width/2, length - "
                    f"notch_width/2) and not overlap, got {self.notch_positions!r}"
                )
        if not 0 < self.notch_depth < self.thickness:
            raise ValueError(
                f"FingerGeometry.notch_depth must be in (0, thickness={self.thickness}), "
                f"got {self.notch_depth!r}"
            )
        for k in self.keypoint_positions:
            if not 0 < k <= self.length:
                raise ValueError(
                    f"FingerGeometry.keypoint_positions must be in (0, length], "
                    f"got {self.keypoint_positions!r}"
                )
        if not 0 < self.cable_offset < self.thickness / 2:
            raise ValueError(
                f"FingerGeometry.cable_offset must be in (0, thickness/2={self.thickness / 2}), "
                f"got {self.cable_offset!r}"
            )
        if not notches[-1] + half < self.cable_anchor <= self.length:
            raise ValueError(
                "FingerGeometry.cable_anchor must lie in the distal phalanx, in "
                f"({notches[-1] + half}, {self.length}], got {self.cable_anchor!r}"
            )

    def palm_surface(self, depth: np.ndarray) -> np.ndarray:
        """x of the palm-side surface at distances ``depth`` [m] from the base (V-notches)."""
        depth = np.asarray(depth, dtype=np.float64)
        top = np.full_like(depth, self.thickness / 2)
        half = self.notch_width / 2
        for c in self.notch_positions:
            cut = self.notch_depth * np.clip(1.0 - np.abs(depth - c) / half, 0.0, None)
            top = np.minimum(top, self.thickness / 2 - cut)
        return top


@dataclass(frozen=True, eq=False)
class TetMesh:
    """A tetrahedral mesh with its fixed vertices, keypoints and cable route.

    ``vertices`` float64 [V, 3] m; ``tets`` int32 [E, 4] (positive volume);
    ``surface_triangles`` int32 [K, 3] (outward, counter-clockwise);
    ``fixed`` bool [V]; ``keypoint_tets`` int32 [3] and ``keypoint_bary``
    float64 [3, 4] (proximal, middle, distal); ``cable_tets`` int32 [C] and
    ``cable_bary`` float64 [C, 4], the cable's points from the base to the
    anchor; ``cable_exit`` float64 [3], the fixed point at the base where the
    cable leaves the finger and is pulled.
    """

    vertices: np.ndarray
    tets: np.ndarray
    surface_triangles: np.ndarray
    fixed: np.ndarray
    keypoint_tets: np.ndarray
    keypoint_bary: np.ndarray
    cable_tets: np.ndarray
    cable_bary: np.ndarray
    cable_exit: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        v, t = self.vertices, self.tets
        if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float64:
            raise ValueError(f"TetMesh.vertices must be float64 [V, 3], got {v.dtype} {v.shape}")
        if t.ndim != 2 or t.shape[1] != 4 or t.dtype != np.int32:
            raise ValueError(f"TetMesh.tets must be int32 [E, 4], got {t.dtype} {t.shape}")
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            raise ValueError("TetMesh.tets index a vertex out of range")
        if self.fixed.shape != (len(v),) or self.fixed.dtype != np.bool_:
            raise ValueError("TetMesh.fixed must be bool [V]")
        if not self.fixed.any():
            raise ValueError("TetMesh.fixed must fix at least one vertex")
        if self.keypoint_tets.shape != (3,) or self.keypoint_bary.shape != (3, 4):
            raise ValueError("TetMesh keypoints must be keypoint_tets [3], keypoint_bary [3, 4]")
        c = len(self.cable_tets)
        if c < 1 or self.cable_bary.shape != (c, 4):
            raise ValueError("TetMesh cable must be cable_tets [C >= 1], cable_bary [C, 4]")
        if np.any(self.tet_volumes() <= 0):
            raise ValueError("TetMesh.tets must all have positive volume")
        for arr in (self.vertices, self.tets, self.surface_triangles, self.fixed):
            arr.setflags(write=False)

    @property
    def num_vertices(self) -> int:
        return len(self.vertices)

    @property
    def num_tets(self) -> int:
        return len(self.tets)

    def tet_volumes(self) -> np.ndarray:
        """Rest volume of each tetrahedron [m^3], float64 [E]."""
        p = self.vertices[self.tets]
        return np.linalg.det(p[:, 1:] - p[:, :1]) / 6.0

    def interpolate(self, positions: np.ndarray, tets: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Points embedded by ``tets`` [P], ``bary`` [P, 4]: [..., V, 3] -> [..., P, 3]."""
        corners = positions[..., self.tets[tets], :]  # [..., P, 4, 3]
        return np.einsum("...pkc,pk->...pc", corners, bary)

    def keypoints(self, positions: np.ndarray | None = None) -> np.ndarray:
        """Keypoints [..., 3, 3] of ``positions`` [..., V, 3] (default: the rest shape)."""
        pos = self.vertices if positions is None else positions
        return self.interpolate(pos, self.keypoint_tets, self.keypoint_bary)

    def cable_points(self, positions: np.ndarray | None = None) -> np.ndarray:
        """Cable points [..., C, 3] of ``positions`` [..., V, 3] (default: the rest shape)."""
        pos = self.vertices if positions is None else positions
        return self.interpolate(pos, self.cable_tets, self.cable_bary)


def embed_points(
    vertices: np.ndarray, tets: np.ndarray, points: np.ndarray, name: str = "points"
) -> tuple[np.ndarray, np.ndarray]:
    """Locate ``points`` [P, 3] in the mesh: containing tet int32 [P] and barycentrics [P, 4].

    Raises ``ValueError`` naming ``name`` if a point lies outside every tet.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    corners = vertices[tets]  # [E, 4, 3]
    dm = np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1))  # [E, 3, 3] columns = edges
    dm_inv = np.linalg.inv(dm)
    out_t = np.empty(len(points), dtype=np.int32)
    out_b = np.empty((len(points), 4))
    for i, p in enumerate(points):
        lam = np.einsum("eij,ej->ei", dm_inv, p - corners[:, 0])  # [E, 3]
        bary = np.concatenate([1.0 - lam.sum(1, keepdims=True), lam], axis=1)
        best = int(np.argmax(bary.min(1)))
        if bary[best].min() < -1e-6:
            raise ValueError(
                f"{name}[{i}] = {p.tolist()} m lies outside the mesh (every point must be "
                "inside a tetrahedron)"
            )
        b = np.where(bary[best] > 1e-9, bary[best], 0.0)  # exact zeros on faces/edges
        out_t[i] = best
        out_b[i] = b / b.sum()
    return out_t, out_b


def surface_of(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Boundary triangles int32 [K, 3] of a tet mesh, oriented with outward normals."""
    faces = np.concatenate(
        [tets[:, [1, 2, 3]], tets[:, [0, 3, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 1]]]
    )
    opposite = np.concatenate([tets[:, 0], tets[:, 1], tets[:, 2], tets[:, 3]])
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = counts[inverse.ravel()] == 1
    faces, opposite = faces[boundary], opposite[boundary]
    p = vertices[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    outward = np.einsum("ij,ij->i", normal, p.mean(1) - vertices[opposite]) > 0
    faces[~outward] = faces[~outward][:, [0, 2, 1]]
    return faces.astype(np.int32)


def _subdivide(breaks: list[float], step: float) -> np.ndarray:
    nodes = [breaks[0]]
    for a, b in itertools.pairwise(breaks):
        n = max(1, math.ceil((b - a) / step - 1e-9))
        nodes.extend(np.linspace(a, b, n + 1)[1:].tolist())
    return np.asarray(nodes)


# The six tetrahedra of the Kuhn split of a unit cube, as corner bit patterns.
def _kuhn_tets() -> np.ndarray:
    tets = []
    for perm in itertools.permutations(range(3)):
        corner = [0, 0, 0]
        tet = [tuple(corner)]
        for axis in perm:
            corner[axis] = 1
            tet.append(tuple(corner))
        tets.append(tet)
    return np.asarray(tets)  # [6, 4, 3] bits (x, y, z)


def _grid_mesh(
    geometry_top, length: float, width: float, thickness: float, nx: int, ny: int, z_nodes
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mapped grid: vertices [V, 3], tets [E, 4], fixed [V] (z = 0 face)."""
    nz = len(z_nodes) - 1
    depth = np.asarray(z_nodes)
    top = geometry_top(depth)  # [nz + 1]
    ix, iy, iz = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij")
    x = -thickness / 2 + (top[iz] + thickness / 2) * ix / nx
    y = -width / 2 + width * iy / ny
    z = -depth[iz]
    vid = lambda i, j, k: (k * (ny + 1) + j) * (nx + 1) + i  # noqa: E731
    vertices = np.zeros(((nx + 1) * (ny + 1) * (nz + 1), 3))
    vertices[vid(ix, iy, iz).ravel()] = np.stack([x, y, z], -1).reshape(-1, 3)
    cx, cy, cz = (
        a.ravel() for a in np.meshgrid(*(np.arange(n) for n in (nx, ny, nz)), indexing="ij")
    )
    bits = np.broadcast_to(_kuhn_tets(), (len(cx), 6, 4, 3)).copy()
    # Mirror the split in the cells of the +y half, so the mesh (and the finger's
    # bending) is symmetric about y = 0; the faces still conform at y = 0.
    mirror = cy >= (ny + 1) // 2 if ny > 1 else np.zeros(len(cy), dtype=bool)
    bits[mirror, :, :, 1] = 1 - bits[mirror, :, :, 1]
    tets = np.stack(
        [
            vid(
                cx[:, None] + bits[:, :, k, 0],
                cy[:, None] + bits[:, :, k, 1],
                cz[:, None] + bits[:, :, k, 2],
            )
            for k in range(4)
        ],
        axis=-1,
    ).reshape(-1, 4)
    p = vertices[tets]
    neg = np.linalg.det(p[:, 1:] - p[:, :1]) < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    fixed = np.isclose(vertices[:, 2], 0.0, atol=1e-12)
    return vertices, tets.astype(np.int32), fixed


def finger_mesh(geometry: FingerGeometry | None = None, resolution: int = 1) -> TetMesh:
    """The notched finger; ``resolution`` >= 1 scales the cells per direction.

    ``resolution`` r gives 2r cells across the thickness (x) and the width
    (y) and cells of about 5/r mm along the finger, with grid lines at every
    notch's apex and edges and at the cable anchor. r = 1: 576 tetrahedra.
    """
    g = FingerGeometry() if geometry is None else geometry
    if not isinstance(resolution, int) or isinstance(resolution, bool) or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1, got {resolution!r}")
    half = g.notch_width / 2
    breaks = [0.0]
    for c in sorted(g.notch_positions):
        breaks += [c - half, c, c + half]
    breaks += [g.cable_anchor, g.length]
    z_nodes = _subdivide(sorted(set(breaks)), 0.005 / resolution)
    vertices, tets, fixed = _grid_mesh(
        g.palm_surface, g.length, g.width, g.thickness, 2 * resolution, 2 * resolution, z_nodes
    )
    # Cable points on every grid layer inside the material (not in the notches),
    # up to the anchor: a point on a layer depends on that layer's vertices only,
    # which keeps the cable's stiffness inside the matrix band.
    stations = z_nodes[(z_nodes > 0) & (z_nodes <= g.cable_anchor + 1e-12)]
    stations = stations[g.palm_surface(stations) > g.cable_offset]
    return _finish(vertices, tets, fixed, g.keypoint_positions, stations, g.cable_offset)


def bar_mesh(
    length: float = 0.103,
    width: float = 0.015,
    thickness: float = 0.015,
    cells: tuple[int, int, int] = (2, 2, 21),
    cable_offset: float | None = None,
) -> TetMesh:
    """A straight bar without notches (same generator and frame as the finger).

    ``cells`` = (nx, ny, nz) cells along x, y, z. Keypoints on the axis at
    1/3, 2/3 and the tip; the cable runs at ``cable_offset`` (default
    thickness * 0.3) from the base to 0.95 length.
    """
    for name, value in (("length", length), ("width", width), ("thickness", thickness)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0 m, got {value!r}")
    if len(cells) != 3 or any((not isinstance(n, int)) or n < 1 for n in cells):
        raise ValueError(f"cells must be three integers >= 1, got {cells!r}")
    offset = 0.3 * thickness if cable_offset is None else cable_offset
    if not 0 <= offset < thickness / 2:
        raise ValueError(f"cable_offset must be in [0, thickness/2), got {offset!r}")
    nx, ny, nz = cells
    z_nodes = np.linspace(0.0, length, nz + 1)
    top = lambda d: np.full_like(np.asarray(d, dtype=np.float64), thickness / 2)  # noqa: E731
    vertices, tets, fixed = _grid_mesh(top, length, width, thickness, nx, ny, z_nodes)
    stations = z_nodes[(z_nodes > 0) & (z_nodes <= 0.95 * length)]
    keys = (length / 3, 2 * length / 3, length)
    return _finish(vertices, tets, fixed, keys, stations, offset)


def _finish(vertices, tets, fixed, keypoint_depths, cable_depths, cable_offset) -> TetMesh:
    keys = np.array([[0.0, 0.0, -d] for d in keypoint_depths])
    kt, kb = embed_points(vertices, tets, keys, name="keypoint_positions")
    cable = np.array([[cable_offset, 0.0, -d] for d in cable_depths])
    ct, cb = embed_points(vertices, tets, cable, name="cable points")
    return TetMesh(
        vertices=vertices,
        tets=tets,
        surface_triangles=surface_of(vertices, tets),
        fixed=fixed,
        keypoint_tets=kt,
        keypoint_bary=kb,
        cable_tets=ct,
        cable_bary=cb,
        cable_exit=np.array([cable_offset, 0.0, 0.0]),
    )
