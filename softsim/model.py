"""The static model of a batch of fingers: one mesh, its materials' constants, on a device.

:class:`FingerModel` holds everything about the fingers that no step changes: the mesh's
rest shape and elements (shape gradients, volumes), the lumped mass of the settings'
density, which vertices are free, the tables the kernels gather through (vertex -> its
elastic force entries, vertex -> cable points), the embedded keypoints and cable, and the
band of the system matrix (its width and each row's envelope). Per-finger materials are
validated here (:meth:`FingerModel.materials`) and loaded into a
:class:`softsim.state.SimState`; the time stepping is :mod:`softsim.integrator`'s.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from softsim.elements import element_band_slots
from softsim.kernels import mat33, real, vec3, vec4
from softsim.material import Material
from softsim.mesh import TetMesh
from softsim.mirror import TET_WEIGHT, MirrorHalf, mirror_half
from softsim.settings import SimConfig

__all__ = ["FingerModel", "MeshArrays"]


@dataclass(frozen=True, eq=False)
class MeshArrays:
    """The mesh's constant arrays on the device (V vertices, E tets, C cable points,
    n free dofs)."""

    tets: wp.array
    """vec4i [E]: corner vertices."""
    rest: wp.array
    """vec3 [V]: rest positions [m]."""
    dm_inv: wp.array
    """mat33 [E]: inverse rest edge matrices (rows: the shape gradients of corners 1-3)."""
    vol: wp.array
    """float64 [E]: rest volumes [m^3]."""
    mass: wp.array
    """float64 [V]: lumped vertex masses [kg]."""
    mass_dofs: wp.array
    """float64 [n]: the mass of each free dof's vertex."""
    free_index: wp.array
    """int32 [V]: each vertex's free index (the free vertices' order), -1 for a fixed one."""
    dofs: wp.array
    """vec3i [V]: the dof of each of a vertex's axes (numbered vertex by vertex, x y z),
    -1 for a fixed axis."""
    corner_force_offsets: wp.array
    """int32 [V + 1]: vertex v's element corners are ``corner_force_ids[o[v]:o[v + 1]]``."""
    corner_force_ids: wp.array
    """int32 [4 E]: flat corner indices ``4 e + k``, grouped by vertex."""
    vertex_force_offsets: wp.array
    """int32 [V + 1]: the identity table (one summed force per vertex)."""
    vertex_force_ids: wp.array
    """int32 [V]: the identity table's entries."""
    cable_offsets: wp.array
    """int32 [V + 1]: vertex v's cable entries are ``o[v]:o[v + 1]`` of the next two."""
    cable_points: wp.array
    """int32: the cable point of each entry."""
    cable_weights: wp.array
    """float64: the vertex's barycentric weight in that point."""
    cable_tets: wp.array
    """int32 [C]: the tet holding each cable point."""
    cable_bary: wp.array
    """vec4 [C]: its barycentric coordinates."""
    key_tets: wp.array
    """int32 [3]: the tet holding each keypoint."""
    key_bary: wp.array
    """vec4 [3]: its barycentric coordinates."""
    row_start: wp.array
    """int32 [n]: the first column of each row's envelope (:attr:`FingerModel.row_start`)."""


class FingerModel:
    """The constant part of simulating fingers of ``mesh`` with ``settings`` on ``device``.

    With ``settings.mirror`` and a mesh symmetric about y = 0 the model is that of its
    y >= 0 half (:mod:`softsim.mirror`: every tet counted twice, the plane's y axes fixed),
    which moves as the whole does: ``mesh`` is then the half, ``whole`` the mesh given and
    ``mirror`` the :class:`softsim.mirror.MirrorHalf` between them (None: the mesh itself
    is simulated, ``mesh is whole``); :meth:`to_whole` and :meth:`from_whole` map vertex
    arrays. Attributes: ``mesh``, ``whole``, ``mirror``, ``settings``, ``device`` (a Warp
    device), ``arrays``
    (:class:`MeshArrays`), ``num_free`` (free vertices), ``num_dofs`` (n, the free dofs),
    ``dofs`` (int64 [V, 3]: each vertex axis's dof, -1 where fixed),
    ``bandwidth`` (bw: ``A[p, q] = 0`` for ``|p - q| > bw``), ``row_start`` (int64 [n],
    the first column row p couples to: the factor keeps this envelope).
    """

    def __init__(self, mesh: TetMesh, settings: SimConfig, device) -> None:
        if not isinstance(mesh, TetMesh):
            raise TypeError(f"mesh must be a TetMesh, got {type(mesh)!r}")
        if not isinstance(settings, SimConfig):
            raise TypeError(f"settings must be SimConfig, got {type(settings)!r}")
        self.whole = mesh
        self.mirror: MirrorHalf | None = mirror_half(mesh) if settings.mirror else None
        if self.mirror is not None:
            mesh = self.mirror.mesh
        self.mesh = mesh
        self.settings = settings
        self.device = wp.get_device(device)
        verts, tets = mesh.vertices, mesh.tets
        nv = mesh.num_vertices
        corners = verts[tets]
        dm = np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1))
        dm_inv = np.linalg.inv(dm)  # [E, 3, 3]
        vol = np.linalg.det(dm) / 6.0
        if self.mirror is not None:  # each tet of the half and its mirror image
            vol = vol * TET_WEIGHT
        mass = np.zeros(nv)
        np.add.at(mass, tets.ravel(), np.repeat(settings.density * vol / 4.0, 4))
        free_axes = np.repeat(~mesh.fixed[:, None], 3, axis=1)  # [V, 3]
        if self.mirror is not None:  # the plane's vertices stay on it
            free_axes[self.mirror.plane, 1] = False
        free = free_axes.any(axis=1)
        free_index = np.full(nv, -1, dtype=np.int32)
        free_index[free] = np.arange(free.sum(), dtype=np.int32)
        dofs = np.full((nv, 3), -1, dtype=np.int64)
        dofs[free_axes] = np.arange(free_axes.sum())  # vertex by vertex, x y z
        self.num_free = int(free.sum())
        self.num_dofs = int(free_axes.sum())
        self.dofs = dofs
        self._free_index = free_index
        counts = np.bincount(tets.ravel(), minlength=nv)
        corner_offsets = np.concatenate([[0], np.cumsum(counts)])
        corner_ids = np.argsort(tets.ravel(), kind="stable")
        # vertex -> (cable point, weight) table
        cv = tets[mesh.cable_tets].ravel()
        cp = np.repeat(np.arange(len(mesh.cable_tets)), 4)
        cw = mesh.cable_bary.ravel()
        keep = cw > 0
        cv, cp, cw = cv[keep], cp[keep], cw[keep]
        order = np.argsort(cv, kind="stable")
        ccounts = np.bincount(cv, minlength=nv)
        self.bandwidth, self.row_start = _band(mesh, free_index, dofs)
        dev = self.device
        i32 = functools.partial(wp.array, dtype=wp.int32, device=dev)
        f64 = functools.partial(wp.array, dtype=real, device=dev)
        self.arrays = MeshArrays(
            tets=wp.array(tets, dtype=wp.vec4i, device=dev),
            rest=wp.array(verts, dtype=vec3, device=dev),
            dm_inv=wp.array(dm_inv, dtype=mat33, device=dev),
            vol=f64(vol.astype(np.float64)),
            mass=f64(mass.astype(np.float64)),
            mass_dofs=f64(np.repeat(mass, 3)[free_axes.ravel()]),
            free_index=i32(free_index),
            dofs=wp.array(dofs.astype(np.int32), dtype=wp.vec3i, device=dev),
            corner_force_offsets=i32(corner_offsets.astype(np.int32)),
            corner_force_ids=i32(corner_ids.astype(np.int32)),
            vertex_force_offsets=i32(np.arange(nv + 1, dtype=np.int32)),
            vertex_force_ids=i32(np.arange(nv, dtype=np.int32)),
            cable_offsets=i32(np.concatenate([[0], np.cumsum(ccounts)]).astype(np.int32)),
            cable_points=i32(cp[order].astype(np.int32)),
            cable_weights=f64(cw[order].astype(np.float64)),
            cable_tets=i32(mesh.cable_tets),
            cable_bary=wp.array(mesh.cable_bary, dtype=vec4, device=dev),
            key_tets=i32(mesh.keypoint_tets),
            key_bary=wp.array(mesh.keypoint_bary, dtype=vec4, device=dev),
            row_start=i32(self.row_start.astype(np.int32)),
        )

    def to_whole(self, x: np.ndarray) -> np.ndarray:
        """Vertex positions or displacements [..., V, 3] of :attr:`whole` from the model's
        [..., Vm, 3] (the same array where there is no mirror)."""
        return x if self.mirror is None else self.mirror.expand(x)

    def from_whole(self, x: np.ndarray) -> np.ndarray:
        """The model's vertex array [..., Vm, 3] from the whole mesh's [..., V, 3]."""
        return x if self.mirror is None else self.mirror.restrict(x)

    @property
    def cable_exit(self) -> vec3:
        """The cable's fixed exit point [m] as a kernel argument."""
        return vec3(*self.mesh.cable_exit)

    @property
    def num_cable_points(self) -> int:
        """C, the cable's embedded points."""
        return len(self.mesh.cable_tets)

    @property
    def band_bytes(self) -> int:
        """One finger's band of the system matrix, in bytes."""
        return 8 * self.num_dofs * (self.bandwidth + 1)

    @functools.cached_property
    def band_slots(self) -> wp.array:
        """int32 [E * 90]: where each tet's stiffness entries go in a finger's band
        (:func:`softsim.elements.element_band_slots`; for the C++ element kernel)."""
        slots = element_band_slots(self.mesh.tets, self._free_index, self.bandwidth, self.dofs)
        return wp.array(slots.ravel(), dtype=wp.int32, device=self.device)

    def materials(self, youngs_modulus, poisson_ratio) -> list[Material]:
        """The validated :class:`Material` of each finger: ``youngs_modulus`` [B] Pa and
        ``poisson_ratio`` [B], with the settings' density and damping."""
        e = np.atleast_1d(np.asarray(youngs_modulus, dtype=np.float64))
        nu = np.atleast_1d(np.asarray(poisson_ratio, dtype=np.float64))
        if e.ndim != 1 or nu.shape != e.shape or len(e) < 1:
            raise ValueError(
                "youngs_modulus and poisson_ratio must be 1-D arrays of the same length B >= 1, "
                f"got shapes {e.shape} and {nu.shape}"
            )
        return [self.settings.material(a, b) for a, b in zip(e, nu, strict=True)]


def _band(mesh: TetMesh, free_index: np.ndarray, dofs: np.ndarray) -> tuple[int, np.ndarray]:
    """(bandwidth, row_start [n]) of the system matrix: element couplings and the cable
    segments' couplings (a point with its neighbours), between the free dofs ``dofs``
    [V, 3] (numbered vertex by vertex; ``free_index`` [V], the free vertices)."""
    tets = mesh.tets
    free = free_index >= 0
    big = np.iinfo(np.int64).max
    lo = np.where(dofs >= 0, dofs, big).min(1)  # [V]: a free vertex's first and last dof
    hi = dofs.max(1)
    te = free[tets]  # [E, 4]
    bw = 0
    for a in range(4):
        for c2 in range(4):
            ok = te[:, a] & te[:, c2]
            if ok.any():
                bw = max(bw, int((hi[tets[ok, a]] - lo[tets[ok, c2]]).max()))
    c = len(mesh.cable_tets)
    cverts = [
        [v for v, wgt in zip(tets[t], bary, strict=True) if wgt > 0 and free[v]]
        for t, bary in zip(mesh.cable_tets, mesh.cable_bary, strict=True)
    ]
    for i in range(c):
        for j in (i - 1, i):
            if j >= 0:
                pairs = [
                    int(max(hi[p] - lo[q], hi[q] - lo[p])) for p in cverts[i] for q in cverts[j]
                ]
                bw = max(bw, *pairs, 0)
    # Envelope: the first dof row p couples to (dofs of a shared tet or of neighbouring
    # cable points); the factor keeps it, so the inner products start there.
    first = np.where(free, lo, big)  # vertex -> the lowest dof it couples with
    tmin = np.where(te, lo[tets], big).min(1)  # [E]
    for a in range(4):
        ok = te[:, a]
        np.minimum.at(first, tets[ok, a], tmin[ok])
    for i in range(c):
        near = [lo[q] for j in (i - 1, i, i + 1) if 0 <= j < c for q in cverts[j]]
        for p in cverts[i]:
            first[p] = min(first[p], *near)
    row_start = np.repeat(first, 3)[dofs.ravel() >= 0]  # dofs run vertex by vertex
    return int(bw), row_start
