"""The pulling cable: a polyline through points embedded in the mesh.

The cable leaves the finger at a fixed exit point on the base face
(``TetMesh.cable_exit``) and runs through the embedded points
``p_0 .. p_{C-1}`` (``TetMesh.cable_tets``, ``cable_bary``; the last one is
the anchor near the tip). Its length is

    L(x) = |p_0 - exit| + sum_i |p_{i+1} - p_i|.

Displacement mode, as SOFA's ``CableConstraint`` with ``minForce = 0``: the
command ``delta`` [m] is how much the cable is shortened from its length in
the settled rest state ``L_0``; the solver enforces ``L(x) <= L_0 - delta``
with a tension ``T >= 0`` (a cable can only pull). The cable's force on the
mesh is ``-T dL/dx``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from softsim.kernels import real, vec3, vec4
from softsim.mesh import TetMesh

__all__ = [
    "MAX_PULL",
    "cable_length",
    "cable_length_kernel",
    "check_command",
]

#: Cable shortening [m] of a full pull: with the default finger (resolution 1)
#: it sweeps the distal keypoint about 42 mm, the middle one about 19 mm and
#: the proximal one about 5 mm, as in the authors' SOFA data
#: (``docs/simulator.md`` gives the measurement).
MAX_PULL = 0.013


def cable_length(mesh: TetMesh, positions: np.ndarray) -> np.ndarray:
    """Cable length [m] of ``positions`` [..., V, 3] -> [...]."""
    pts = mesh.cable_points(positions)  # [..., C, 3]
    exit_ = np.broadcast_to(mesh.cable_exit, (*pts.shape[:-2], 1, 3))
    poly = np.concatenate([exit_, pts], axis=-2)
    return np.linalg.norm(np.diff(poly, axis=-2), axis=-1).sum(-1)


def check_command(cable: np.ndarray, num_fingers: int) -> np.ndarray:
    """Validate a cable command [B, T] in metres; return it as float64."""
    arr = np.asarray(cable, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != num_fingers or arr.shape[1] < 1:
        raise ValueError(
            f"cable must have shape [B={num_fingers}, T >= 1] (shortening in m), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("cable must be finite (shortening in m)")
    if arr.min() < 0.0:
        raise ValueError(
            f"cable shortening must be >= 0 m (a cable can only pull), got min {arr.min()!r}"
        )
    return arr


@wp.kernel
def cable_length_kernel(
    u: wp.array(dtype=vec3),
    rest: wp.array(dtype=vec3),
    tets: wp.array(dtype=wp.vec4i),
    cable_tets: wp.array(dtype=wp.int32),
    cable_bary: wp.array(dtype=vec4),
    cable_exit: vec3,
    num_points: int,
    num_vertices: int,
    # outputs
    length: wp.array(dtype=real),
    point_grad: wp.array(dtype=vec3),
    points: wp.array(dtype=vec3),
):
    """Per finger b: cable length ``length[b]``, points and dL/dp_i at ``[b * C + i]``.

    ``u`` holds the displacements from the rest positions ``rest``.
    """
    b = wp.tid()
    off = b * num_vertices
    prev = vec3(cable_exit)
    total = real(0.0)
    prev_dir = vec3(real(0.0))
    for i in range(num_points):
        t = tets[cable_tets[i]]
        w = cable_bary[i]
        p = vec3(real(0.0))
        for k in range(4):
            p += w[k] * (rest[t[k]] + u[off + t[k]])
        seg = p - prev
        n = wp.length(seg)
        d = vec3(real(0.0))
        if n > real(1.0e-12):
            d = seg / n
        total += n
        points[b * num_points + i] = p
        # dL/dp_i = dir(i-1 -> i) - dir(i -> i+1); the second term is added next round.
        point_grad[b * num_points + i] = d
        if i > 0:
            point_grad[b * num_points + i - 1] = prev_dir - d
        prev_dir = d
        prev = p
    length[b] = total
