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
mesh is ``-T dL/dx``. The solver's kernel of the same length and its gradient is
:func:`softsim.kernels.cable_length_kernel`.
"""

from __future__ import annotations

import numpy as np

from softsim.mesh import TetMesh

__all__ = [
    "MAX_PULL",
    "cable_length",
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
