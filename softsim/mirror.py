"""Mirror symmetry about y = 0: the half of a symmetric mesh that moves as the whole does.

The finger mesh is mirror-symmetric about the plane y = 0 (its Kuhn split is mirrored in
the +y half, :func:`softsim.mesh.finger_mesh`), and so is everything that moves it:
gravity (-z), the clamped base, the cable (its exit, points and anchor lie on the plane)
and the material. A symmetric body under symmetric loads, started from a symmetric state,
moves symmetrically: each Newton iterate of the whole is symmetric, and it is the Newton
iterate of the same equations restricted to symmetric motions. Those are the equations
of the y >= 0 half with

- every tet of the half standing for itself and its mirror image: its volume (so its
  energy, damping and lumped mass) counted twice; a vertex on the plane gets the mass of
  both sides' tets, as in the whole;
- the y axis of every vertex on the plane held at 0 (a fixed dof);
- the cable as it is: its points depend on plane vertices only, and its tension is the
  whole finger's.

So the half gives the whole's trajectory to rounding (the sums run in another order:
about 1e-13 m; a step's early stop may, rarely, fall the other side of its tolerance)
with a third fewer dofs, half the tets and a narrower band. :func:`mirror_half` finds
the half of a mesh, or None where the mesh (or its cable or keypoints) is not symmetric;
:class:`MirrorHalf` maps between the half's vertices and the whole's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softsim.mesh import TetMesh, surface_of

__all__ = ["MirrorHalf", "mirror_half"]

#: The weight of a tet of the half: itself and its mirror image.
TET_WEIGHT = 2.0


@dataclass(frozen=True, eq=False)
class MirrorHalf:
    """The y >= 0 half of a mesh symmetric about y = 0 (V vertices; Vh in the half)."""

    mesh: TetMesh
    """The half: the vertices with y >= 0 (in the whole's order), the tets among them, the
    cable and keypoints embedded in them."""
    plane: np.ndarray
    """bool [Vh]: the half's vertices on y = 0 (their y axis is held at 0)."""
    source: np.ndarray
    """int64 [V]: the half's vertex each vertex of the whole is, or mirrors."""
    mirrored: np.ndarray
    """bool [V]: vertex v of the whole is the mirror image of ``source[v]`` (y < 0)."""

    def expand(self, half: np.ndarray) -> np.ndarray:
        """[..., V, 3] of the whole from positions or displacements [..., Vh, 3] of the
        half: each vertex's source, y negated where mirrored (exact)."""
        out = np.asarray(half)[..., self.source, :].copy()
        out[..., self.mirrored, 1] *= -1.0
        return out

    def restrict(self, whole: np.ndarray) -> np.ndarray:
        """[..., Vh, 3] of the half: the whole's [..., V, 3] at the half's vertices."""
        keep = np.flatnonzero(~self.mirrored & (self.source >= 0))
        order = np.empty(self.mesh.num_vertices, dtype=np.int64)
        order[self.source[keep]] = keep
        return np.asarray(whole)[..., order, :].copy()


def _on_plane(mesh: TetMesh, tets: np.ndarray, bary: np.ndarray, plane: np.ndarray) -> bool:
    """Every embedded point (``tets`` [P], ``bary`` [P, 4]) weighs plane vertices only."""
    weighed = bary > 0
    return bool(np.all(plane[mesh.tets[tets]][weighed]))


def mirror_half(mesh: TetMesh, tol: float = 1e-12) -> MirrorHalf | None:
    """The half of ``mesh`` on y >= 0 if the mesh is symmetric about y = 0 (vertices within
    ``tol`` m, tets, fixed vertices) with its cable exit, cable points and keypoints on the
    plane, else None."""
    v = mesh.vertices
    nv = len(v)
    plane_all = np.abs(v[:, 1]) <= tol
    upper = (v[:, 1] > tol) | plane_all
    # each vertex's mirror image, matched on coordinates rounded to the tolerance
    scale = 1.0 / max(tol, 1e-300)
    key = lambda p: tuple(np.round(p * scale).astype(np.int64))  # noqa: E731
    where = {}
    for i, p in enumerate(v):
        where.setdefault(key(p), i)
    image = np.empty(nv, dtype=np.int64)
    for i, p in enumerate(v):
        j = where.get(key(p * np.array([1.0, -1.0, 1.0])))
        if j is None or np.abs(v[j] - p * np.array([1.0, -1.0, 1.0])).max() > tol:
            return None
        image[i] = j
    if not np.array_equal(image[image], np.arange(nv)):
        return None
    if not np.array_equal(mesh.fixed, mesh.fixed[image]):
        return None
    tets = mesh.tets.astype(np.int64)
    side_up = upper[tets].all(axis=1)
    side_down = (~upper[tets] | plane_all[tets]).all(axis=1)
    if not np.all(side_up | side_down):  # a tet crosses the plane
        return None
    sets = {frozenset(t.tolist()): e for e, t in enumerate(tets)}
    mirror_tet = np.empty(len(tets), dtype=np.int64)
    for e, t in enumerate(tets):
        m = sets.get(frozenset(image[t].tolist()))
        if m is None:
            return None
        mirror_tet[e] = m
    if abs(mesh.cable_exit[1]) > tol:
        return None
    if not (
        _on_plane(mesh, mesh.cable_tets, mesh.cable_bary, plane_all)
        and _on_plane(mesh, mesh.keypoint_tets, mesh.keypoint_bary, plane_all)
    ):
        return None
    # the half, in the whole's vertex order
    keep = np.flatnonzero(upper)
    index = np.full(nv, -1, dtype=np.int64)
    index[keep] = np.arange(len(keep))
    half_tets = np.flatnonzero(side_up)  # a tet has volume: not all its corners on the plane
    tet_index = np.full(len(tets), -1, dtype=np.int64)
    tet_index[half_tets] = np.arange(len(half_tets))

    def embed(point_tets: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The points' tets in the half (a lower tet's mirror, its weights moved to the
        same vertices: the points weigh plane vertices only) and their weights."""
        out_t = np.empty(len(point_tets), dtype=np.int32)
        out_b = np.zeros((len(point_tets), 4))
        for i, (t, w) in enumerate(zip(point_tets, bary, strict=True)):
            e = t if tet_index[t] >= 0 else mirror_tet[t]
            out_t[i] = tet_index[e]
            for k in range(4):
                if w[k] > 0:
                    out_b[i, list(tets[e]).index(int(tets[t][k]))] = w[k]
        return out_t, out_b

    ct, cb = embed(mesh.cable_tets, mesh.cable_bary)
    kt, kb = embed(mesh.keypoint_tets, mesh.keypoint_bary)
    hv = v[keep]
    ht = index[tets[half_tets]].astype(np.int32)
    half = TetMesh(
        vertices=hv,
        tets=ht,
        surface_triangles=surface_of(hv, ht),
        fixed=mesh.fixed[keep].copy(),
        keypoint_tets=kt,
        keypoint_bary=kb,
        cable_tets=ct,
        cable_bary=cb,
        cable_exit=np.array(mesh.cable_exit, dtype=np.float64),
    )
    source = np.where(upper, index, index[image])
    return MirrorHalf(mesh=half, plane=plane_all[keep].copy(), source=source, mirrored=~upper)
