"""The state of a batch of B fingers: a dataclass of Warp arrays with named fields.

Layout as in :mod:`softsim.kernels`: per-vertex arrays are flat, ``[b * V + v]``
(displacements from the rest shape, m); per-finger ones ``[b]``; n = 3 x free
vertices is a finger's dofs. :data:`CARRIED` names the fields that carry a finger
from one frame to the next (with them a trajectory can be saved and continued, or
branched); the others are the current step's inputs, a Newton iteration's scratch and
the instability flags.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from softsim.kernels import real, vec3

__all__ = ["CARRIED", "SimState"]

#: The fields of :class:`SimState` a trajectory carries from frame to frame, with the
#: per-finger materials.
CARRIED = (
    "mu",
    "lam",
    "u",
    "u_old",
    "v",
    "v_old",
    "u_hist",
    "tension",
    "tension_hist",
    "cmd_from",
    "rest_length",
)


#: Per-vertex vec3 fields [B V], per-finger float64 fields [B], per-finger int32 counters
#: and flags [B] (the rest are sized by :meth:`SimState.allocate` itself).
_PER_VERTEX = ("u", "u_old", "v", "v_old", "u_hist", "u_ref", "f_ext")
_PER_FINGER = (
    "mu", "lam", "tension", "tension_hist", "cmd_from", "rest_length", "cmd_to", "target",
    "length", "step_max",
)  # fmt: skip
_FLAGS = ("iterated", "inverted", "not_spd", "nonfinite")


@dataclass(eq=False)
class SimState:
    """Everything the integrator reads and writes for B fingers (see the module docstring
    for the layout). Allocate with :meth:`allocate`; all fields start at zero but the
    iteration flags and lists (all fingers active)."""

    batch: int
    """B, the fingers."""
    # -- per-finger materials (constant over a trajectory)
    mu: wp.array
    """float64 [B]: Lame mu [Pa]."""
    lam: wp.array
    """float64 [B]: Lame lambda [Pa]."""
    # -- the trajectory
    u: wp.array
    """vec3 [B V]: displacement u_n between steps; the Newton iterate within one."""
    u_old: wp.array
    """vec3 [B V]: u_{n-1} (BDF2's history)."""
    v: wp.array
    """vec3 [B V]: velocity v_n between steps; v_ref = (4 v_n - v_{n-1}) / 3 within one."""
    v_old: wp.array
    """vec3 [B V]: v_{n-1}."""
    u_hist: wp.array
    """vec3 [B V]: u_{n-2} (the "quadratic" predictor's history)."""
    tension: wp.array
    """float64 [B]: cable tension [N], >= 0."""
    tension_hist: wp.array
    """float64 [B]: the last step's tension (``SimConfig.predict_tension``)."""
    cmd_from: wp.array
    """float64 [B]: the cable command [m] at the start of the frame."""
    rest_length: wp.array
    """float64 [B]: the cable's length [m] in the settled rest state."""
    # -- the frame's and the step's inputs
    cmd_to: wp.array
    """float64 [B]: the cable command [m] at the end of the frame."""
    target: wp.array
    """float64 [B]: the cable length [m] this step enforces (at most)."""
    u_ref: wp.array
    """vec3 [B V]: BDF2's reference (4 u_n - u_{n-1}) / 3 within a step (0: static)."""
    f_ext: wp.array
    """vec3 [B V]: external force [N] (0 but in a static solve that is given one)."""
    # -- a Newton iteration
    forces: wp.array
    """vec3: the elastic force entries (a finger's corners' or vertices' forces)."""
    band: wp.array
    """float64 [B n (bw + 1)]: the system matrix's lower band (or its factor)."""
    lcol: wp.array
    """float64: CUDA factor: L column-major (zero outside the envelope), else empty."""
    inv_diag: wp.array
    """float64: CUDA factor: 1 / L[j, j] [B n], else empty."""
    l8: wp.array
    """float64: CPU factor: L of eight fingers interleaved, else empty."""
    length: wp.array
    """float64 [B]: the cable's length [m] at the iterate."""
    point_grad: wp.array
    """vec3 [B C]: dL/dp of each cable point."""
    points: wp.array
    """vec3 [B C]: the cable points [m]."""
    rhs: wp.array
    """float64 [B, 2, n]: residual and cable gradient at the free dofs."""
    z: wp.array
    """float64 [B, 2, n]: the system matrix's solve of ``rhs``."""
    step: wp.array
    """float64 [B, n]: the Newton update (subtracted from u)."""
    step_max: wp.array
    """float64 [B]: its largest entry in magnitude [m]."""
    # -- which fingers iterate: all, or those whose last update was large
    all_active: wp.array
    """int32 [B]: ones."""
    all_fingers: wp.array
    """int32 [B]: 0 .. B - 1."""
    all_count: wp.array
    """int32 [1]: B."""
    active: wp.array
    """int32 [B]: 1 where the finger still iterates in this step."""
    fingers: wp.array
    """int32 [B]: the active fingers, in order, first ``count[0]`` entries."""
    count: wp.array
    """int32 [1]: how many fingers are active."""
    iterated: wp.array
    """int32 [B]: Newton iterations run past each step's first (early stop)."""
    # -- instability flags (only ever set)
    inverted: wp.array
    """int32 [B]: an element's det F <= 0."""
    not_spd: wp.array
    """int32 [B]: a non-positive pivot in the factor."""
    nonfinite: wp.array
    """int32 [B]: a NaN or infinite displacement."""

    @classmethod
    def allocate(
        cls,
        batch: int,
        *,
        num_vertices: int,
        num_dofs: int,
        bandwidth: int,
        num_cable_points: int,
        forces_per_finger: int,
        cuda_factor: bool,
        cpu_factor: bool,
        device,
    ) -> SimState:
        """A zeroed state of ``batch`` fingers; ``cuda_factor`` / ``cpu_factor`` allocate
        the native factors' arrays (see :mod:`softsim.banded`)."""
        nv, n = num_vertices, num_dofs
        band = n * (bandwidth + 1)  # one finger's band

        def zeros(size, dtype=real):
            return wp.zeros(size, dtype=dtype, device=device)

        def listed(values):
            return wp.array(np.asarray(values, dtype=np.int32), dtype=wp.int32, device=device)

        arrays = {name: zeros(batch * nv, vec3) for name in _PER_VERTEX}
        arrays |= {name: zeros(batch) for name in _PER_FINGER}
        arrays |= {name: zeros(batch, wp.int32) for name in _FLAGS}
        arrays |= {name: zeros((batch, 2, n)) for name in ("rhs", "z")}
        return cls(
            batch=batch,
            **arrays,
            forces=zeros(batch * forces_per_finger, vec3),
            band=zeros(batch * band),
            lcol=zeros(batch * band if cuda_factor else 0),
            inv_diag=zeros(batch * n if cuda_factor else 0),
            l8=zeros(-(-batch // 8) * 8 * band if cpu_factor else 0),
            point_grad=zeros(batch * num_cable_points, vec3),
            points=zeros(batch * num_cable_points, vec3),
            step=zeros((batch, n)),
            all_active=listed(np.ones(batch)),
            all_fingers=listed(np.arange(batch)),
            all_count=listed([batch]),
            active=listed(np.ones(batch)),
            fingers=listed(np.arange(batch)),
            count=listed([batch]),
        )
