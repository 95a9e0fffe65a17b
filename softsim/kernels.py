"""Warp kernels of the batched finger solver: residual, cable, Newton and BDF2 steps.

Batch layout: B fingers share one mesh (V vertices, E tets). Per-vertex state
is flat, ``u[b * V + v]`` (displacements from the rest shape); per-element
outputs are flat, ``[b * E + e]``; per-finger parameters are ``[b]``. Every
kernel runs once per iteration (or step, or frame) for the whole batch. Gathers go
through precomputed vertex-to-element tables (no atomics), so these kernels are
deterministic and independent of the batch; the band assembly
(:mod:`softsim.elements`, :mod:`softsim.banded`) adds with atomics: reproducible on
CPU, where a launch runs serially. The element forces and stiffness are in
:mod:`softsim.elements`, the band's assembly, factor and solve in :mod:`softsim.banded`.
"""

from __future__ import annotations

from typing import Any

import warp as wp

# Nothing here is differentiated: no adjoint kernels (they more than doubled the
# compile time of the kernels).
wp.set_module_options({"enable_backward": False})

# The kernels work in float64: the residual's floor is what the implicit solve
# converges to, and float32 singular value decompositions leave ~1e-6 errors
# in the rotations, i.e. stresses of several Pa.
real = wp.float64
vec3 = wp.vec3d
mat33 = wp.mat33d
vec4 = wp.vec4d

__all__ = [
    "apply_step",
    "bdf2_begin",
    "bdf2_end",
    "cable_length_kernel",
    "cable_target",
    "cable_tension_step",
    "compact_fingers",
    "copy_fingers",
    "embedded_point",
    "embedded_points",
    "flag_nonfinite",
    "gather_residual",
    "newton_continue",
    "predict_step",
    "predict_tension",
]


@wp.kernel
def gather_residual(
    u: wp.array(dtype=vec3),
    u_prev: wp.array(dtype=vec3),
    v_prev: wp.array(dtype=vec3),
    external_force: wp.array(dtype=vec3),
    mass: wp.array(dtype=real),
    gravity: vec3,
    forces: wp.array(dtype=vec3),
    force_offsets: wp.array(dtype=wp.int32),
    force_ids: wp.array(dtype=wp.int32),
    cable_grad: wp.array(dtype=vec3),
    cable_offsets: wp.array(dtype=wp.int32),
    cable_points: wp.array(dtype=wp.int32),
    cable_weights: wp.array(dtype=real),
    tension: wp.array(dtype=real),
    dofs: wp.array(dtype=wp.vec3i),
    inertia: real,
    velocity_coeff: real,
    mass_damping: real,
    forces_per_finger: int,
    num_vertices: int,
    num_points: int,
    active: wp.array(dtype=wp.int32),
    # outputs
    rhs: wp.array3d(dtype=real),
):
    """Residual g of the implicit step and the cable gradient at each free vertex.

    g = m (inertia (u - u_prev) - velocity_coeff v_prev) + m mass_damping (u - u_prev)
        - elastic force - m gravity - external + T dL/dx.
    The elastic force at vertex v of finger b is the sum of
    ``forces[b forces_per_finger + force_ids[j]]`` over j in
    ``force_offsets[v] .. force_offsets[v + 1]``: the corners' forces [B * E * 4] of
    :func:`corotated_element_system` with the vertex -> corner table, or one summed
    force per vertex [B * V] of :func:`corotated_element_system_cpu` with the identity.
    Writes g to ``rhs[b, 0, d_k]`` and dL/dx to ``rhs[b, 1, d_k]`` at the free dofs
    ``d = dofs[v]`` (-1: a fixed axis). Fingers with ``active[b] == 0`` are skipped.
    """
    tid = wp.tid()
    b = tid // num_vertices
    vtx = tid - b * num_vertices
    d = dofs[vtx]
    if (d[0] < 0 and d[1] < 0 and d[2] < 0) or active[b] == 0:
        return
    m = mass[vtx]
    dx = u[tid] - u_prev[tid]
    g = m * (inertia * dx - velocity_coeff * v_prev[tid] + mass_damping * dx - gravity)
    g -= external_force[tid]
    base = b * forces_per_finger
    for j in range(force_offsets[vtx], force_offsets[vtx + 1]):
        g -= forces[base + force_ids[j]]
    dl = vec3(real(0.0))
    for j in range(cable_offsets[vtx], cable_offsets[vtx + 1]):
        dl += cable_weights[j] * cable_grad[b * num_points + cable_points[j]]
    g += tension[b] * dl
    for k in range(3):
        if d[k] >= 0:
            rhs[b, 0, d[k]] = g[k]
            rhs[b, 1, d[k]] = dl[k]


@wp.kernel
def apply_step(
    step: wp.array2d(dtype=real),
    dofs: wp.array(dtype=wp.vec3i),
    num_vertices: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    u: wp.array(dtype=vec3),
):
    """u_v[k] -= step[b, dofs[v][k]] at every free dof (``dofs[v][k] >= 0``) of the fingers
    with ``active[b]``."""
    tid = wp.tid()
    b = tid // num_vertices
    vtx = tid - b * num_vertices
    d = dofs[vtx]
    if (d[0] < 0 and d[1] < 0 and d[2] < 0) or active[b] == 0:
        return
    s0 = real(0.0)
    s1 = real(0.0)
    s2 = real(0.0)
    if d[0] >= 0:
        s0 = step[b, d[0]]
    if d[1] >= 0:
        s1 = step[b, d[1]]
    if d[2] >= 0:
        s2 = step[b, d[2]]
    u[tid] = u[tid] - vec3(s0, s1, s2)


@wp.func
def embedded_point(
    u: wp.array(dtype=vec3), rest: wp.array(dtype=vec3), t: wp.vec4i, w: vec4, off: int
) -> vec3:
    """The point with barycentric coordinates ``w`` in tet ``t`` (rest + displacement) of
    the finger whose vertices start at ``off``."""
    p = vec3(real(0.0))
    for k in range(4):
        p += w[k] * (rest[t[k]] + u[off + t[k]])
    return p


@wp.kernel
def embedded_points(
    u: wp.array(dtype=vec3),
    rest: wp.array(dtype=vec3),
    tets: wp.array(dtype=wp.vec4i),
    point_tets: wp.array(dtype=wp.int32),
    point_bary: wp.array(dtype=vec4),
    num_points: int,
    num_vertices: int,
    frame: int,
    # outputs
    out: wp.array3d(dtype=vec3),
):
    """Embedded points (rest + displacement) of each finger: ``out[b, frame, i]``."""
    tid = wp.tid()
    b = tid // num_points
    i = tid - b * num_points
    out[b, frame, i] = embedded_point(u, rest, tets[point_tets[i]], point_bary[i], b * num_vertices)


@wp.kernel
def cable_tension_step(
    rhs: wp.array3d(dtype=real),
    z: wp.array3d(dtype=real),
    length: wp.array(dtype=real),
    target: wp.array(dtype=real),
    n: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    tension: wp.array(dtype=real),
    step: wp.array2d(dtype=real),
    step_max: wp.array(dtype=real),
):
    """Schur complement of the pull-only cable for finger b (one thread per finger).

    With z_u = K^-1 g and z_c = K^-1 dL/dx: the tension change making the
    linearised length hit ``target``, dT = (L - target - dL.z_u) / (dL.z_c),
    clamped so T >= 0; the Newton step is z_u + dT z_c, and ``step_max[b]`` its largest
    entry in magnitude (m). Fingers with ``active[b] == 0`` are left as they are.
    """
    b = wp.tid()
    if active[b] == 0:
        return
    a = real(0.0)
    d = real(0.0)
    for i in range(n):
        a += rhs[b, 1, i] * z[b, 0, i]
        d += rhs[b, 1, i] * z[b, 1, i]
    t_old = tension[b]
    t_new = wp.max(t_old + (length[b] - target[b] - a) / wp.max(d, real(1.0e-30)), real(0.0))
    tension[b] = t_new
    dt = t_new - t_old
    largest = real(0.0)
    for i in range(n):
        si = z[b, 0, i] + dt * z[b, 1, i]
        step[b, i] = si
        largest = wp.max(largest, wp.abs(si))
    step_max[b] = largest


@wp.kernel
def newton_continue(
    step_max: wp.array(dtype=real),
    tolerance: real,
    was_active: wp.array(dtype=wp.int32),
    # outputs
    active: wp.array(dtype=wp.int32),
    # in/out
    iterated: wp.array(dtype=wp.int32),
):
    """``active[b] = 1`` if finger b iterated (``was_active[b]``) and its last Newton
    update's largest entry is at least ``tolerance`` (m), else 0; ``iterated[b]`` counts
    the 1s (one thread per finger; ``active`` may be ``was_active``)."""
    b = wp.tid()
    keep = 0
    if was_active[b] != 0 and step_max[b] >= tolerance:
        keep = 1
    active[b] = keep
    iterated[b] += keep


@wp.kernel
def compact_fingers(
    active: wp.array(dtype=wp.int32),
    batch: int,
    # outputs
    fingers: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    """The fingers b with ``active[b]``, in order, into ``fingers[:count[0]]`` (one
    thread; for the CPU factor, which takes eight listed fingers per thread)."""
    k = wp.int32(0)  # dynamic: mutated in the loop
    for b in range(batch):
        if active[b] != 0:
            fingers[k] = b
            k += 1
    count[0] = k


@wp.kernel
def bdf2_begin(
    h: real,
    # in/out
    u: wp.array(dtype=vec3),
    u_old: wp.array(dtype=vec3),
    v: wp.array(dtype=vec3),
    v_old: wp.array(dtype=vec3),
    # outputs
    u_ref: wp.array(dtype=vec3),
    v_ref: wp.array(dtype=vec3),
):
    """Start a BDF2 step: u_ref = (4 u - u_old) / 3, v_ref = (4 v - v_old) / 3, shift the
    history (u_old, v_old <- u, v) and predict u <- u + h v."""
    i = wp.tid()
    third = real(1.0) / real(3.0)
    un = u[i]
    vn = v[i]
    u_ref[i] = real(4.0) * third * un - third * u_old[i]
    v_ref[i] = real(4.0) * third * vn - third * v_old[i]
    u_old[i] = un
    v_old[i] = vn
    u[i] = un + h * vn


@wp.kernel
def bdf2_end(
    u: wp.array(dtype=vec3),
    u_ref: wp.array(dtype=vec3),
    inv_k: real,
    # outputs
    v: wp.array(dtype=vec3),
):
    """End a BDF2 step: v = (u - u_ref) / k with k = 2h/3."""
    i = wp.tid()
    v[i] = inv_k * (u[i] - u_ref[i])


@wp.kernel
def predict_tension(
    tension_hist: wp.array(dtype=real),
    # in/out
    tension: wp.array(dtype=real),
):
    """Linear extrapolation of finger b's tension, ``max(2 T_n - T_{n-1}, 0)``, for the
    geometric stiffness of a step's first iteration; ``tension_hist`` <- ``T_n``."""
    b = wp.tid()
    tn = tension[b]
    tension[b] = wp.max(real(2.0) * tn - tension_hist[b], real(0.0))
    tension_hist[b] = tn


@wp.kernel
def predict_step(
    mode: int,
    h: real,
    k: real,
    u_n: wp.array(dtype=vec3),
    v_n: wp.array(dtype=vec3),
    u_ref: wp.array(dtype=vec3),
    v_ref: wp.array(dtype=vec3),
    # in/out
    u_hist: wp.array(dtype=vec3),
    # outputs
    u: wp.array(dtype=vec3),
):
    """Overwrite the first iterate u of a BDF2 step (after :func:`bdf2_begin`).

    ``u_n``, ``v_n`` are the last state, ``u_ref = (4 u_n - u_{n-1}) / 3`` and
    ``v_ref = (4 v_n - v_{n-1}) / 3`` give the one before; ``u_hist`` holds
    ``u_{n-2}`` on entry and ``u_{n-1}`` on exit. Modes (index into ``softsim.solver.PREDICTORS``):
    1 linear ``2 u_n - u_{n-1}``, 2 quadratic ``3 u_n - 3 u_{n-1} + u_{n-2}``,
    3 taylor ``u_n + h (3 v_n - v_{n-1}) / 2``, 4 bdf2 ``x_r + k (2 v_n - v_{n-1})``.
    """
    i = wp.tid()
    un = u_n[i]
    vn = v_n[i]
    u1 = real(4.0) * un - real(3.0) * u_ref[i]
    v1 = real(4.0) * vn - real(3.0) * v_ref[i]
    u2 = u_hist[i]
    u_hist[i] = u1
    if mode == 1:
        u[i] = real(2.0) * un - u1
    elif mode == 2:
        u[i] = real(3.0) * (un - u1) + u2
    elif mode == 3:
        u[i] = un + h * (real(1.5) * vn - real(0.5) * v1)
    elif mode == 4:
        u[i] = u_ref[i] + k * (real(2.0) * vn - v1)


@wp.kernel
def cable_target(
    rest_length: wp.array(dtype=real),
    command_from: wp.array(dtype=real),
    command_to: wp.array(dtype=real),
    fraction: real,
    # outputs
    target: wp.array(dtype=real),
):
    """Cable length to reach: rest length minus the command interpolated in time."""
    b = wp.tid()
    c0 = command_from[b]
    target[b] = rest_length[b] - (c0 + fraction * (command_to[b] - c0))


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
        p = embedded_point(u, rest, tets[cable_tets[i]], cable_bary[i], off)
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


@wp.kernel
def flag_nonfinite(
    u: wp.array(dtype=vec3),
    num_vertices: int,
    # outputs
    nonfinite: wp.array(dtype=wp.int32),
):
    """``nonfinite[b] = 1`` if a displacement of finger b is NaN or infinite (one thread
    per vertex, ``dim = B * V``; the flags are only ever set)."""
    tid = wp.tid()
    x = u[tid]
    if not (wp.isfinite(x[0]) and wp.isfinite(x[1]) and wp.isfinite(x[2])):
        nonfinite[tid // num_vertices] = 1


@wp.kernel
def copy_fingers(
    src: wp.array(dtype=Any),
    source: wp.array(dtype=wp.int32),
    per_finger: int,
    # outputs
    dst: wp.array(dtype=Any),
):
    """``dst[j P + k] = src[source[j] P + k]``: finger j of ``dst`` becomes finger
    ``source[j]`` of ``src`` (``P = per_finger`` entries each, vec3 or float64;
    ``dim = J * P``)."""
    tid = wp.tid()
    j = tid // per_finger
    dst[tid] = src[source[j] * per_finger + tid - j * per_finger]


for _dtype in (vec3, real):
    wp.overload(copy_fingers, {"src": wp.array(dtype=_dtype), "dst": wp.array(dtype=_dtype)})
