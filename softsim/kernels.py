"""Warp kernels of the batched finger solver.

Batch layout: B fingers share one mesh (V vertices, E tets). Per-vertex state
is flat, ``u[b * V + v]`` (displacements from the rest shape); per-element
outputs are flat, ``[b * E + e]``; per-finger parameters are ``[b]``. Every
kernel runs once per iteration for the whole batch. Gathers go through
precomputed vertex-to-element tables (no atomics), so these kernels are
deterministic and independent of the batch; the band assembly (in
:func:`corotated_element_system` and :mod:`softsim.banded`) adds with atomics:
reproducible on CPU, where a launch runs serially.

The solver runs :func:`corotated_element_system`, which computes each tet's
deformation gradient and its SVD once and writes the corner forces and the
lower half of the element stiffness straight into the band. The separate
:func:`corotated_element_forces` and :func:`corotated_element_hessian` (with
:func:`softsim.banded.add_element_hessians`) are the reference it is tested
against: same formulas, two SVDs and a 144-entry buffer per tet.
"""

from __future__ import annotations

import numpy as np
import warp as wp

# Nothing here is differentiated: no adjoint kernels (they more than doubled the
# compile time of this module).
wp.set_module_options({"enable_backward": False})

# The kernels work in float64: the residual's floor is what the implicit solve
# converges to, and float32 singular value decompositions leave ~1e-6 errors
# in the rotations, i.e. stresses of several Pa.
real = wp.float64
vec3 = wp.vec3d
mat33 = wp.mat33d
vec4 = wp.vec4d

__all__ = [
    "ELEMENT_LANES",
    "apply_step",
    "band_add",
    "bdf2_begin",
    "bdf2_end",
    "cable_target",
    "cable_tension_step",
    "compact_fingers",
    "corotated_element_forces",
    "corotated_element_hessian",
    "corotated_element_system",
    "corotated_element_system_cpu",
    "element_band_slots",
    "embedded_points",
    "gather_residual",
    "jacobi_svd3",
    "newton_continue",
    "predict_step",
    "predict_tension",
]


@wp.func
def band_add(
    band: wp.array(dtype=real), base: int, bw: int, p: int, q: int, value: real
):  # fmt: skip
    """Add ``value`` to A[p, q] if it lies in the stored lower band (p >= q, p - q <= bw).

    Layout (see :mod:`softsim.banded`): A[p, q] of the finger whose band starts
    at ``base`` is ``band[base + (bw + 1) * p + (p - q)]``.
    """
    if p >= q and p - q <= bw:
        wp.atomic_add(band, base + (bw + 1) * p + (p - q), value)


@wp.kernel
def corotated_element_forces(
    u: wp.array(dtype=vec3),
    u_prev: wp.array(dtype=vec3),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=mat33),
    rest_volume: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    lam: wp.array(dtype=real),
    stiffness_damping: real,
    num_tets: int,
    num_vertices: int,
    # outputs
    corner_force: wp.array(dtype=vec3),
    inverted: wp.array(dtype=wp.int32),
):
    """Elastic plus Rayleigh-stiffness forces of each tet on its 4 corners.

    ``u`` holds displacements from the rest shape (F = I + dU Dm^-1 keeps
    float32 exact at rest). Corotated linear elasticity,
    P = 2 mu (F - R) + lam tr(R^T F - I) R; the damping stress is
    ``stiffness_damping`` (= beta / h) times the corotated linear stress of
    ``F - F_prev`` at the current rotation R. Writes the four corner forces
    ``corner_force[4 * (b * E + e) + k]`` and flags a non-positive det F in
    ``inverted[b]``.
    """
    tid = wp.tid()
    b = tid // num_tets
    e = tid - b * num_tets
    off = b * num_vertices
    t = tets[e]
    u0 = u[off + t[0]]
    du = wp.matrix_from_cols(u[off + t[1]] - u0, u[off + t[2]] - u0, u[off + t[3]] - u0)
    p0 = u_prev[off + t[0]]
    dup = wp.matrix_from_cols(
        u_prev[off + t[1]] - p0, u_prev[off + t[2]] - p0, u_prev[off + t[3]] - p0
    )
    dmi = dm_inv[e]
    eye = wp.identity(n=3, dtype=real)
    f = eye + du * dmi
    if wp.determinant(f) <= real(0.0):
        inverted[b] = 1
    ul, _sigma, vr = wp.svd3(f)
    r = ul * wp.transpose(vr)
    m = mu[b]
    la = lam[b]
    stress = real(2.0) * m * (f - r) + la * (wp.trace(wp.transpose(r) * f) - real(3.0)) * r
    if stiffness_damping > real(0.0):
        rfd = wp.transpose(r) * ((du - dup) * dmi)
        sym = real(0.5) * (rfd + wp.transpose(rfd))
        stress += stiffness_damping * (r * (real(2.0) * m * sym + la * wp.trace(rfd) * eye))
    vol = rest_volume[e]
    h = -vol * stress * wp.transpose(dmi)
    f1 = vec3(h[0, 0], h[1, 0], h[2, 0])
    f2 = vec3(h[0, 1], h[1, 1], h[2, 1])
    f3 = vec3(h[0, 2], h[1, 2], h[2, 2])
    corner_force[4 * tid + 0] = -(f1 + f2 + f3)
    corner_force[4 * tid + 1] = f1
    corner_force[4 * tid + 2] = f2
    corner_force[4 * tid + 3] = f3


@wp.func
def shape_gradient(dmi: mat33, a: int) -> vec3:
    """Gradient of the linear shape function of corner ``a`` (rows of Dm^-1)."""
    if a == 0:
        return -vec3(dmi[0, 0] + dmi[1, 0] + dmi[2, 0], dmi[0, 1] + dmi[1, 1] + dmi[2, 1],
                     dmi[0, 2] + dmi[1, 2] + dmi[2, 2])  # fmt: skip
    return vec3(dmi[a - 1, 0], dmi[a - 1, 1], dmi[a - 1, 2])


@wp.func
def twist(ul: mat33, vr: mat33, i: int, j: int) -> mat33:
    """Unit rotation-gradient eigenmatrix U (e_i e_j^T - e_j e_i^T) V^T / sqrt(2)."""
    ui = wp.vec3d(ul[0, i], ul[1, i], ul[2, i])
    uj = wp.vec3d(ul[0, j], ul[1, j], ul[2, j])
    vi = wp.vec3d(vr[0, i], vr[1, i], vr[2, i])
    vj = wp.vec3d(vr[0, j], vr[1, j], vr[2, j])
    return (wp.outer(ui, vj) - wp.outer(uj, vi)) / wp.sqrt(real(2.0))


@wp.func
def twist_weight(la: real, m: real, tr_s: real, s_a: real, s_b: real) -> real:
    """Coefficient of one twist mode in the corotated Hessian, clamped so it stays PSD."""
    gamma = (la * (tr_s - real(3.0)) - real(2.0) * m) * real(2.0) / wp.max(s_a + s_b, real(1.0e-6))
    return wp.max(gamma, -real(2.0) * m)


@wp.kernel
def corotated_element_hessian(
    u: wp.array(dtype=vec3),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=mat33),
    rest_volume: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    lam: wp.array(dtype=real),
    stiffness_damping: real,
    num_tets: int,
    num_vertices: int,
    # outputs
    hessian: wp.array(dtype=real),
):
    """12 x 12 stiffness of each tet (elastic + Rayleigh), ``hessian[144 t + 12 p + q]``.

    Elastic part: the exact Hessian of the corotated energy,
    d2psi/dF2 = 2 mu I + lam vec(R) vec(R)^T + sum_t gamma_t vec(Q_t) vec(Q_t)^T
    over the three twist modes Q_t (Kim and Eberle, Dynamic Deformables),
    with gamma_t = (lam (tr S - 3) - 2 mu) 2 / (s_i + s_j) clamped at -2 mu
    (projection onto positive semi-definite). Damping part: ``stiffness_damping``
    times the corotated linear stiffness R K R^T. Row/column p = 3 a + i for
    corner a and axis i.
    """
    tid = wp.tid()
    b = tid // num_tets
    e = tid - b * num_tets
    off = b * num_vertices
    t = tets[e]
    u0 = u[off + t[0]]
    du = wp.matrix_from_cols(u[off + t[1]] - u0, u[off + t[2]] - u0, u[off + t[3]] - u0)
    dmi = dm_inv[e]
    f = wp.identity(n=3, dtype=real) + du * dmi
    ul, s, vr = wp.svd3(f)
    r = ul * wp.transpose(vr)
    m = mu[b]
    la = lam[b]
    cd = stiffness_damping
    tr_s = s[0] + s[1] + s[2]
    q0 = twist(ul, vr, 0, 1)
    q1 = twist(ul, vr, 0, 2)
    q2 = twist(ul, vr, 1, 2)
    w0 = twist_weight(la, m, tr_s, s[0], s[1])
    w1 = twist_weight(la, m, tr_s, s[0], s[2])
    w2 = twist_weight(la, m, tr_s, s[1], s[2])
    vol = rest_volume[e]
    for a in range(4):
        ga = shape_gradient(dmi, a)
        rga = r * ga
        q0a = q0 * ga
        q1a = q1 * ga
        q2a = q2 * ga
        for c in range(4):
            gc = shape_gradient(dmi, c)
            rgc = r * gc
            q0c = q0 * gc
            q1c = q1 * gc
            q2c = q2 * gc
            lap = (real(2.0) + cd) * m * wp.dot(ga, gc)
            for i in range(3):
                for j in range(3):
                    k = (la + cd * la) * rga[i] * rgc[j] + cd * m * rgc[i] * rga[j]
                    k += w0 * q0a[i] * q0c[j] + w1 * q1a[i] * q1c[j] + w2 * q2a[i] * q2c[j]
                    if i == j:
                        k += lap
                    hessian[144 * tid + 12 * (3 * a + i) + 3 * c + j] = vol * k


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
    free_index: wp.array(dtype=wp.int32),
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
    Writes g to ``rhs[b, 0, 3 f + k]`` and dL/dx to ``rhs[b, 1, 3 f + k]``
    (f: the vertex's free index). Fingers with ``active[b] == 0`` are skipped.
    """
    tid = wp.tid()
    b = tid // num_vertices
    vtx = tid - b * num_vertices
    fi = free_index[vtx]
    if fi < 0 or active[b] == 0:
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
        rhs[b, 0, 3 * fi + k] = g[k]
        rhs[b, 1, 3 * fi + k] = dl[k]


@wp.kernel
def apply_step(
    step: wp.array2d(dtype=real),
    free_index: wp.array(dtype=wp.int32),
    num_vertices: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    u: wp.array(dtype=vec3),
):
    """u_v -= step[b, 3 f : 3 f + 3] at every free vertex of the fingers with ``active[b]``."""
    tid = wp.tid()
    b = tid // num_vertices
    vtx = tid - b * num_vertices
    fi = free_index[vtx]
    if fi < 0 or active[b] == 0:
        return
    s = vec3(step[b, 3 * fi], step[b, 3 * fi + 1], step[b, 3 * fi + 2])
    u[tid] = u[tid] - s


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
    off = b * num_vertices
    t = tets[point_tets[i]]
    w = point_bary[i]
    p = vec3(real(0.0))
    for k in range(4):
        p += w[k] * (rest[t[k]] + u[off + t[k]])
    out[b, frame, i] = p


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


@wp.func
def jacobi_rotation(app: real, aqq: real, apq: real):
    """Exact Jacobi rotation zeroing a_pq of a symmetric matrix: (c, s, t = s / c)."""
    th = (aqq - app) / (real(2.0) * apq)
    t = wp.sign(th) / (wp.abs(th) + wp.sqrt(th * th + real(1.0)))
    c = real(1.0) / wp.sqrt(t * t + real(1.0))
    return c, t * c, t


@wp.func
def rotate_columns(v: mat33, p: int, q: int, c: real, s: real) -> mat33:
    """V <- V G with G the Givens rotation of columns p, q (c, s)."""
    out = v
    for r in range(3):
        out[r, p] = c * v[r, p] - s * v[r, q]
        out[r, q] = s * v[r, p] + c * v[r, q]
    return out


@wp.func
def jacobi_svd3(f: mat33):
    """F = U diag(s) V^T with U, V rotations (s[2] < 0 if det F < 0), unsorted.

    Cyclic Jacobi with exact rotations on F^T F (quadratic convergence, stops
    when the off-diagonal is 1e-15 of the trace), then U from F V by
    Gram-Schmidt. Deformation gradients of a finger are near rotations, so one
    or two sweeps do; about 2.5x faster than ``wp.svd3`` (8 fixed sweeps of
    approximate rotations) at the same accuracy. A rank-deficient F falls back
    to ``wp.svd3``.
    """
    a = wp.transpose(f) * f
    a00 = a[0, 0]
    a11 = a[1, 1]
    a22 = a[2, 2]
    a01 = a[0, 1]
    a02 = a[0, 2]
    a12 = a[1, 2]
    v = wp.identity(n=3, dtype=real)
    scale = a00 + a11 + a22
    tol = real(1.0e-30) * scale * scale
    sweep = wp.int32(0)
    while sweep < 12 and a01 * a01 + a02 * a02 + a12 * a12 > tol:
        sweep += 1
        if a01 != real(0.0):
            c, s, t = jacobi_rotation(a00, a11, a01)
            a00 -= t * a01
            a11 += t * a01
            a01 = real(0.0)
            x = a02
            a02 = c * x - s * a12
            a12 = s * x + c * a12
            v = rotate_columns(v, 0, 1, c, s)
        if a02 != real(0.0):
            c, s, t = jacobi_rotation(a00, a22, a02)
            a00 -= t * a02
            a22 += t * a02
            a02 = real(0.0)
            x = a01
            a01 = c * x - s * a12
            a12 = s * x + c * a12
            v = rotate_columns(v, 0, 2, c, s)
        if a12 != real(0.0):
            c, s, t = jacobi_rotation(a11, a22, a12)
            a11 -= t * a12
            a22 += t * a12
            a12 = real(0.0)
            x = a01
            a01 = c * x - s * a02
            a02 = s * x + c * a02
            v = rotate_columns(v, 1, 2, c, s)
    b = f * v
    b0 = vec3(b[0, 0], b[1, 0], b[2, 0])
    b1 = vec3(b[0, 1], b[1, 1], b[2, 1])
    b2 = vec3(b[0, 2], b[1, 2], b[2, 2])
    s0 = wp.length(b0)
    u0 = b0 / wp.max(s0, real(1.0e-300))
    b1 = b1 - wp.dot(u0, b1) * u0
    s1 = wp.length(b1)
    if not (s1 > real(1.0e-9) * s0):
        uf, sf, vf = wp.svd3(f)
        return uf, sf, vf
    u1 = b1 / s1
    u2 = wp.cross(u0, u1)
    return wp.matrix_from_cols(u0, u1, u2), vec3(s0, s1, wp.dot(u2, b2)), v


@wp.kernel
def corotated_element_system(
    u: wp.array(dtype=vec3),
    u_prev: wp.array(dtype=vec3),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=mat33),
    rest_volume: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    lam: wp.array(dtype=real),
    stiffness_damping: real,
    free_index: wp.array(dtype=wp.int32),
    num_tets: int,
    num_vertices: int,
    n: int,
    bw: int,
    active: wp.array(dtype=wp.int32),
    # outputs
    corner_force: wp.array(dtype=vec3),
    inverted: wp.array(dtype=wp.int32),
    # in/out
    band: wp.array(dtype=real),
):
    """Corner forces and stiffness of each tet from one deformation gradient and one SVD.

    The forces are :func:`corotated_element_forces`'s (``corner_force[4 (b E + e) + k]``,
    ``inverted[b]``); the 12 x 12 stiffness is :func:`corotated_element_hessian`'s,
    entry for entry, added into finger b's band (``band[b n (bw + 1) + ...]``)
    at the free dofs, only where the lower band stores it (row >= column), in the
    order :func:`softsim.banded.add_element_hessians` adds it. Fingers with
    ``active[b] == 0`` are skipped.
    """
    tid = wp.tid()
    b = tid // num_tets
    if active[b] == 0:
        return
    e = tid - b * num_tets
    off = b * num_vertices
    t = tets[e]
    u0 = u[off + t[0]]
    du = wp.matrix_from_cols(u[off + t[1]] - u0, u[off + t[2]] - u0, u[off + t[3]] - u0)
    p0 = u_prev[off + t[0]]
    dup = wp.matrix_from_cols(
        u_prev[off + t[1]] - p0, u_prev[off + t[2]] - p0, u_prev[off + t[3]] - p0
    )
    dmi = dm_inv[e]
    eye = wp.identity(n=3, dtype=real)
    f = eye + du * dmi
    if wp.determinant(f) <= real(0.0):
        inverted[b] = 1
    ul, s, vr = jacobi_svd3(f)
    r = ul * wp.transpose(vr)
    m = mu[b]
    la = lam[b]
    vol = rest_volume[e]
    # forces
    stress = real(2.0) * m * (f - r) + la * (wp.trace(wp.transpose(r) * f) - real(3.0)) * r
    if stiffness_damping > real(0.0):
        rfd = wp.transpose(r) * ((du - dup) * dmi)
        sym = real(0.5) * (rfd + wp.transpose(rfd))
        stress += stiffness_damping * (r * (real(2.0) * m * sym + la * wp.trace(rfd) * eye))
    hf = -vol * stress * wp.transpose(dmi)
    f1 = vec3(hf[0, 0], hf[1, 0], hf[2, 0])
    f2 = vec3(hf[0, 1], hf[1, 1], hf[2, 1])
    f3 = vec3(hf[0, 2], hf[1, 2], hf[2, 2])
    corner_force[4 * tid + 0] = -(f1 + f2 + f3)
    corner_force[4 * tid + 1] = f1
    corner_force[4 * tid + 2] = f2
    corner_force[4 * tid + 3] = f3
    # stiffness, lower band only
    cd = stiffness_damping
    tr_s = s[0] + s[1] + s[2]
    q0 = twist(ul, vr, 0, 1)
    q1 = twist(ul, vr, 0, 2)
    q2 = twist(ul, vr, 1, 2)
    w0 = twist_weight(la, m, tr_s, s[0], s[1])
    w1 = twist_weight(la, m, tr_s, s[0], s[2])
    w2 = twist_weight(la, m, tr_s, s[1], s[2])
    base = b * n * (bw + 1)
    lap_coeff = vol * (real(2.0) + cd) * m
    for a in range(4):
        fa = free_index[t[a]]
        if fa >= 0:
            ga = shape_gradient(dmi, a)
            rga = r * ga
            # corner a's factors of the five rank-one terms, scaled by their weights
            ra1 = (vol * (la + cd * la)) * rga
            ra2 = (vol * cd * m) * rga
            qa0 = (vol * w0) * (q0 * ga)
            qa1 = (vol * w1) * (q1 * ga)
            qa2 = (vol * w2) * (q2 * ga)
            for c in range(4):
                fc = free_index[t[c]]
                if fc >= 0 and fc <= fa:
                    gc = shape_gradient(dmi, c)
                    rgc = r * gc
                    blk = wp.outer(ra1, rgc) + wp.outer(rgc, ra2) + wp.outer(qa0, q0 * gc)
                    blk += wp.outer(qa1, q1 * gc) + wp.outer(qa2, q2 * gc)
                    lap = lap_coeff * wp.dot(ga, gc)
                    for i in range(3):
                        blk[i, i] += lap
                    for i in range(3):
                        for j in range(3):
                            if fc < fa or j <= i:
                                band_add(band, base, bw, 3 * fa + i, 3 * fc + j, blk[i, j])


# --------------------------------------------------------------------------- CPU
# corotated_element_system as C++ for the CPU (compiled away on CUDA), vectorised
# across tets: one thread takes ELEMENT_LANES consecutive tets of one finger, held
# as structure-of-arrays lanes ``x[k][l]``, and every step but the gather and the
# band scatter is a loop over the lanes that clang vectorises (Warp builds CPU
# kernels with -march=native). The Jacobi SVD is jacobi_svd3's, lane by lane with
# masks: a lane stops rotating once its off-diagonal is below the tolerance, and
# the sweeps stop when every lane has. The formulas and the band's order of
# additions are those of corotated_element_system.

#: Tets per thread of :func:`corotated_element_system_cpu` (one AVX-512 vector of doubles).
ELEMENT_LANES = 8

_ELEMENT_SYSTEM_CPU = r"""
#if !defined(__CUDA_ARCH__)
#define LANES 8
#define UNROLL _Pragma("unroll")
#define LANE_LOOP _Pragma("clang loop vectorize(enable) vectorize_width(8) interleave_count(1)") \
    for (int l = 0; l < LANES; ++l)
const int chunks = (num_tets + LANES - 1) / LANES;
const int b = tid / chunks;
const int e0 = (tid - b * chunks) * LANES;
const int count = num_tets - e0 < LANES ? num_tets - e0 : LANES;
const double* uu = (const double*)u.data + (size_t)3 * (size_t)b * (size_t)num_vertices;
const double* up = (const double*)u_prev.data + (size_t)3 * (size_t)b * (size_t)num_vertices;
const int* tt = (const int*)tets.data;
const double* dmd = (const double*)dm_inv.data;
const double m = mu.data[b];
const double la = lam.data[b];
const double cd = stiffness_damping;
// gather (lanes past the last tet repeat it; their results are not written)
double du[9][LANES], dd[9][LANES], dmi[9][LANES], vol[LANES];
for (int l = 0; l < LANES; ++l) {
    const int e = e0 + (l < count ? l : count - 1);
    const int* t = tt + 4 * e;
    const double* x0 = uu + 3 * t[0];
    const double* p0 = up + 3 * t[0];
    UNROLL for (int k = 0; k < 3; ++k) {
        const double* xk = uu + 3 * t[k + 1];
        const double* pk = up + 3 * t[k + 1];
        UNROLL for (int i = 0; i < 3; ++i) {
            du[3 * i + k][l] = xk[i] - x0[i];  // dU[i, k]: column k = corner k + 1
            dd[3 * i + k][l] = (xk[i] - x0[i]) - (pk[i] - p0[i]);
        }
    }
    UNROLL for (int k = 0; k < 9; ++k) dmi[k][l] = dmd[9 * e + k];
    vol[l] = rest_volume.data[e];
}
// F = I + dU Dm^-1, det F, A = F^T F
double f[9][LANES], a00[LANES], a11[LANES], a22[LANES], a01[LANES], a02[LANES], a12[LANES];
double v[9][LANES], tol[LANES];
int flip[LANES];
LANE_LOOP {
    double fl[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            fl[3 * i + j] = (i == j ? 1.0 : 0.0) + (du[3 * i][l] * dmi[j][l]
                + du[3 * i + 1][l] * dmi[3 + j][l] + du[3 * i + 2][l] * dmi[6 + j][l]);
    UNROLL for (int k = 0; k < 9; ++k) f[k][l] = fl[k];
    const double det = fl[0] * (fl[4] * fl[8] - fl[5] * fl[7])
        - fl[1] * (fl[3] * fl[8] - fl[5] * fl[6]) + fl[2] * (fl[3] * fl[7] - fl[4] * fl[6]);
    flip[l] = det <= 0.0;
    a00[l] = fl[0] * fl[0] + fl[3] * fl[3] + fl[6] * fl[6];
    a11[l] = fl[1] * fl[1] + fl[4] * fl[4] + fl[7] * fl[7];
    a22[l] = fl[2] * fl[2] + fl[5] * fl[5] + fl[8] * fl[8];
    a01[l] = fl[0] * fl[1] + fl[3] * fl[4] + fl[6] * fl[7];
    a02[l] = fl[0] * fl[2] + fl[3] * fl[5] + fl[6] * fl[8];
    a12[l] = fl[1] * fl[2] + fl[4] * fl[5] + fl[7] * fl[8];
    const double scale = a00[l] + a11[l] + a22[l];
    tol[l] = 1.0e-30 * scale * scale;
    UNROLL for (int k = 0; k < 9; ++k) v[k][l] = (k % 4 == 0) ? 1.0 : 0.0;
}
// cyclic Jacobi on A, masked per lane
for (int sweep = 0; sweep < 12; ++sweep) {
    int active = 0;
    for (int l = 0; l < count; ++l)
        active |= a01[l] * a01[l] + a02[l] * a02[l] + a12[l] * a12[l] > tol[l];
    if (!active) break;
    LANE_LOOP {
        const bool on = a01[l] * a01[l] + a02[l] * a02[l] + a12[l] * a12[l] > tol[l];
        double x00 = a00[l], x11 = a11[l], x22 = a22[l], x01 = a01[l], x02 = a02[l], x12 = a12[l];
        double vl[9];
        UNROLL for (int k = 0; k < 9; ++k) vl[k] = v[k][l];
#define JACOBI_ROT(APP, AQQ, APQ, AX, AY, P, Q)                                          \
        {                                                                                 \
            const bool go = on && APQ != 0.0;                                             \
            const double th = (AQQ - APP) / (2.0 * APQ);                                  \
            const double tr = (th < 0.0 ? -1.0 : 1.0)                                     \
                / (wp::abs(th) + wp::sqrt(th * th + 1.0));                                \
            const double cr = 1.0 / wp::sqrt(tr * tr + 1.0);                              \
            const double t = go ? tr : 0.0;                                               \
            const double c = go ? cr : 1.0;                                               \
            const double s = go ? tr * cr : 0.0;                                          \
            APP = go ? APP - t * APQ : APP;                                               \
            AQQ = go ? AQQ + t * APQ : AQQ;                                               \
            APQ = go ? 0.0 : APQ;                                                         \
            const double ax = AX, ay = AY;                                                \
            AX = go ? c * ax - s * ay : ax;                                               \
            AY = go ? s * ax + c * ay : ay;                                               \
            UNROLL for (int r = 0; r < 3; ++r) {                                                 \
                const double vp = vl[3 * r + P], vq = vl[3 * r + Q];                      \
                vl[3 * r + P] = go ? c * vp - s * vq : vp;                                \
                vl[3 * r + Q] = go ? s * vp + c * vq : vq;                                \
            }                                                                             \
        }
        JACOBI_ROT(x00, x11, x01, x02, x12, 0, 1)
        JACOBI_ROT(x00, x22, x02, x01, x12, 0, 2)
        JACOBI_ROT(x11, x22, x12, x01, x02, 1, 2)
#undef JACOBI_ROT
        a00[l] = x00; a11[l] = x11; a22[l] = x22; a01[l] = x01; a02[l] = x02; a12[l] = x12;
        UNROLL for (int k = 0; k < 9; ++k) v[k][l] = vl[k];
    }
}
// U from F V by Gram-Schmidt; s; the rank-deficient lanes are redone with wp::svd3
double uo[9][LANES], sg[3][LANES];
int degenerate[LANES];
LANE_LOOP {
    double bm[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            bm[3 * i + j] = f[3 * i][l] * v[j][l] + f[3 * i + 1][l] * v[3 + j][l]
                + f[3 * i + 2][l] * v[6 + j][l];
    const double s0 = wp::sqrt(bm[0] * bm[0] + bm[3] * bm[3] + bm[6] * bm[6]);
    const double inv0 = 1.0 / (s0 > 1.0e-300 ? s0 : 1.0e-300);
    const double u00 = bm[0] * inv0, u10 = bm[3] * inv0, u20 = bm[6] * inv0;
    const double d = u00 * bm[1] + u10 * bm[4] + u20 * bm[7];
    const double c0 = bm[1] - d * u00, c1 = bm[4] - d * u10, c2 = bm[7] - d * u20;
    const double s1 = wp::sqrt(c0 * c0 + c1 * c1 + c2 * c2);
    degenerate[l] = !(s1 > 1.0e-9 * s0);
    const double u01 = c0 / s1, u11 = c1 / s1, u21 = c2 / s1;
    const double u02 = u10 * u21 - u20 * u11;
    const double u12 = u20 * u01 - u00 * u21;
    const double u22 = u00 * u11 - u10 * u01;
    uo[0][l] = u00; uo[1][l] = u01; uo[2][l] = u02;
    uo[3][l] = u10; uo[4][l] = u11; uo[5][l] = u12;
    uo[6][l] = u20; uo[7][l] = u21; uo[8][l] = u22;
    sg[0][l] = s0;
    sg[1][l] = s1;
    sg[2][l] = u02 * bm[2] + u12 * bm[5] + u22 * bm[8];
}
for (int l = 0; l < count; ++l) {
    if (!degenerate[l]) continue;
    wp::mat_t<3, 3, double> fm, um, vm;
    wp::vec_t<3, double> sv;
    UNROLL for (int k = 0; k < 9; ++k) fm.data[k / 3][k % 3] = f[k][l];
    wp::svd3(fm, um, sv, vm);
    UNROLL for (int k = 0; k < 9; ++k) {
        uo[k][l] = um.data[k / 3][k % 3];
        v[k][l] = vm.data[k / 3][k % 3];
    }
    UNROLL for (int k = 0; k < 3; ++k) sg[k][l] = sv.c[k];
}
// forces, and per corner the vectors the stiffness blocks are made of
double force[12][LANES], blk[90][LANES];
double rg[12][LANES], rg1[12][LANES], rg2[12][LANES], qg[36][LANES], qgw[36][LANES];
double lap[10][LANES];
LANE_LOOP {
    double ul[9], vl[9], r[9], fl[9], g[4][3];
    UNROLL for (int k = 0; k < 9; ++k) { ul[k] = uo[k][l]; vl[k] = v[k][l]; fl[k] = f[k][l]; }
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            r[3 * i + j] = ul[3 * i] * vl[3 * j] + ul[3 * i + 1] * vl[3 * j + 1]
                + ul[3 * i + 2] * vl[3 * j + 2];
    const double trf = r[0] * fl[0] + r[3] * fl[3] + r[6] * fl[6] + r[1] * fl[1] + r[4] * fl[4]
        + r[7] * fl[7] + r[2] * fl[2] + r[5] * fl[5] + r[8] * fl[8];
    double p[9];
    UNROLL for (int k = 0; k < 9; ++k) p[k] = 2.0 * m * (fl[k] - r[k]) + la * (trf - 3.0) * r[k];
    // damping stress: cd R (2 mu sym(R^T dF) + lam tr(R^T dF) I), dF = (dU - dU_prev) Dm^-1
    double dfm[9], rfd[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            dfm[3 * i + j] = dd[3 * i][l] * dmi[j][l] + dd[3 * i + 1][l] * dmi[3 + j][l]
                + dd[3 * i + 2][l] * dmi[6 + j][l];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            rfd[3 * i + j] = r[i] * dfm[j] + r[3 + i] * dfm[3 + j] + r[6 + i] * dfm[6 + j];
    const double trd = rfd[0] + rfd[4] + rfd[8];
    double inner[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            inner[3 * i + j] = 2.0 * m * (0.5 * (rfd[3 * i + j] + rfd[3 * j + i]))
                + (i == j ? la * trd : 0.0);
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            p[3 * i + j] += cd * (r[3 * i] * inner[j] + r[3 * i + 1] * inner[3 + j]
                + r[3 * i + 2] * inner[6 + j]);
    const double vo = vol[l];
    // H = -vol P Dm^-T: corner k + 1's force is column k
    UNROLL for (int i = 0; i < 3; ++i) {
        double tot = 0.0;
        UNROLL for (int k = 0; k < 3; ++k) {
            const double h = -vo * (p[3 * i] * dmi[3 * k][l] + p[3 * i + 1] * dmi[3 * k + 1][l]
                + p[3 * i + 2] * dmi[3 * k + 2][l]);
            force[3 * (k + 1) + i][l] = h;
            tot += h;
        }
        force[i][l] = -tot;
    }
    // shape gradients: g_0 = -(sum of Dm^-1's rows), g_{k+1} = row k
    UNROLL for (int j = 0; j < 3; ++j) {
        g[1][j] = dmi[j][l];
        g[2][j] = dmi[3 + j][l];
        g[3][j] = dmi[6 + j][l];
        g[0][j] = -(dmi[j][l] + dmi[3 + j][l] + dmi[6 + j][l]);
    }
    // twist modes Q_t = (u_i v_j^T - u_j v_i^T) / sqrt 2 for (i, j) = (0,1), (0,2), (1,2)
    const double sq = 1.0 / wp::sqrt(2.0);
    const int pi[3] = {0, 0, 1}, pj[3] = {1, 2, 2};
    double q[3][9], wq[3];
    const double s0 = sg[0][l], s1 = sg[1][l], s2 = sg[2][l];
    const double trs = s0 + s1 + s2;
    const double ss[3] = {s0 + s1, s0 + s2, s1 + s2};
    UNROLL for (int t = 0; t < 3; ++t) {
        UNROLL for (int i = 0; i < 3; ++i)
            UNROLL for (int j = 0; j < 3; ++j)
                q[t][3 * i + j] = (ul[3 * i + pi[t]] * vl[3 * j + pj[t]]
                    - ul[3 * i + pj[t]] * vl[3 * j + pi[t]]) * sq;
        const double den = ss[t] > 1.0e-6 ? ss[t] : 1.0e-6;
        const double gam = (la * (trs - 3.0) - 2.0 * m) * 2.0 / den;
        wq[t] = gam > -2.0 * m ? gam : -2.0 * m;
    }
    // per corner: R g, Q_t g, and the same scaled by the rank-one terms' weights
    const double k1 = vo * (la + cd * la), k2 = vo * cd * m;
    const double kq[3] = {vo * wq[0], vo * wq[1], vo * wq[2]};
    const double lap_coeff = vo * (2.0 + cd) * m;
    UNROLL for (int a = 0; a < 4; ++a)
        UNROLL for (int i = 0; i < 3; ++i) {
            const double x = r[3 * i] * g[a][0] + r[3 * i + 1] * g[a][1] + r[3 * i + 2] * g[a][2];
            rg[3 * a + i][l] = x;
            rg1[3 * a + i][l] = k1 * x;
            rg2[3 * a + i][l] = k2 * x;
            UNROLL for (int t = 0; t < 3; ++t) {
                const double y = q[t][3 * i] * g[a][0] + q[t][3 * i + 1] * g[a][1]
                    + q[t][3 * i + 2] * g[a][2];
                qg[12 * t + 3 * a + i][l] = y;
                qgw[12 * t + 3 * a + i][l] = kq[t] * y;
            }
        }
    int pair = 0;
    UNROLL for (int a = 0; a < 4; ++a)
        UNROLL for (int c = 0; c <= a; ++c, ++pair)
            lap[pair][l] = lap_coeff * (g[a][0] * g[c][0] + g[a][1] * g[c][1] + g[a][2] * g[c][2]);
}
// the stiffness blocks K[a, c] (a >= c) of the ten corner pairs. Corner 0's shape gradient
// is minus the sum of the others', and every term is linear in each corner's vectors, so
// K[a, 0] = -sum_{c > 0} K[a, c] and K[0, 0] = -sum_{a > 0} K[a, 0]: only the six blocks
// of corners 1-3 are products (a separate loop: fewer live values, less spilling).
LANE_LOOP {
    double kk[4][4][9];  // kk[a][c] for a, c >= 1 (both triangles), then column 0
    UNROLL for (int a = 1; a < 4; ++a)
        UNROLL for (int c = 1; c <= a; ++c)
            UNROLL for (int i = 0; i < 3; ++i)
                UNROLL for (int j = 0; j < 3; ++j) {
                    const int ai = 3 * a + i, aj = 3 * a + j, ci = 3 * c + i, cj = 3 * c + j;
                    const double x = rg1[ai][l] * rg[cj][l] + rg[ci][l] * rg2[aj][l]
                        + qgw[ai][l] * qg[cj][l] + qgw[12 + ai][l] * qg[12 + cj][l]
                        + qgw[24 + ai][l] * qg[24 + cj][l];
                    kk[a][c][3 * i + j] = x;
                    kk[c][a][3 * j + i] = x;  // K[c, a] = K[a, c]^T
                }
    int pair = 0;
    UNROLL for (int a = 1; a < 4; ++a)
        UNROLL for (int c = 1; c <= a; ++c)
            UNROLL for (int i = 0; i < 3; ++i) {
                const int p = a * (a + 1) / 2 + c;
                kk[a][c][4 * i] += lap[p][l];
                if (c != a) kk[c][a][4 * i] += lap[p][l];
            }
    UNROLL for (int a = 1; a < 4; ++a)
        UNROLL for (int k = 0; k < 9; ++k)
            kk[a][0][k] = -(kk[a][1][k] + kk[a][2][k] + kk[a][3][k]);
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            kk[0][0][3 * i + j] =
                -(kk[1][0][3 * j + i] + kk[2][0][3 * j + i] + kk[3][0][3 * j + i]);
    UNROLL for (int a = 0; a < 4; ++a)
        UNROLL for (int c = 0; c <= a; ++c, ++pair)
            UNROLL for (int k = 0; k < 9; ++k) blk[9 * pair + k][l] = kk[a][c][k];
}
// add the forces to the corners' vertices, flag inversions, add the lower band through the
// precomputed slots (element_band_slots: in corotated_element_system's order, each entry
// once per tet)
wp::vec_t<3, double>* out = vertex_force.data + (size_t)b * (size_t)num_vertices;
double* bnd = band.data + (size_t)b * (size_t)n * (size_t)(bw + 1);
// the finger's first thread clears its band and forces (a CPU launch runs its threads in
// order): they are then in cache for the additions that follow, and need no separate pass
if (e0 == 0) {
    memset(bnd, 0, sizeof(double) * (size_t)n * (size_t)(bw + 1));
    memset(out, 0, sizeof(wp::vec_t<3, double>) * (size_t)num_vertices);
}
for (int l = 0; l < count; ++l) {
    const int e = e0 + l;
    const int* t = tt + 4 * e;
    for (int k = 0; k < 4; ++k)
        out[t[k]] +=
            wp::vec_t<3, double>(force[3 * k][l], force[3 * k + 1][l], force[3 * k + 2][l]);
    if (flip[l]) inverted.data[b] = 1;
    const int* dst = slots.data + 90 * e;
    for (int k = 0; k < 90; ++k)
        if (dst[k] >= 0) bnd[dst[k]] += blk[k][l];
}
#undef LANE_LOOP
#undef UNROLL
#undef LANES
#endif
"""


def element_band_slots(tets: np.ndarray, free_index: np.ndarray, bw: int) -> np.ndarray:
    """Where each tet's stiffness entries go in a finger's band: int32 [E, 90], -1 for none.

    Slot ``9 k + 3 i + j`` is entry (i, j) of block K[a, c] of the k-th corner pair
    a >= c (k = a (a + 1) / 2 + c). It lands at A[3 f_a + i, 3 f_c + j] if f_c < f_a,
    at A[3 f_c + j, 3 f_a + i] (K[c, a] = K[a, c]^T) if f_a < f_c, and for a = c at
    A[3 f_a + i, 3 f_a + j] if j <= i: the lower half, as
    :func:`corotated_element_system` adds it. The value is the offset
    ``(bw + 1) p + (p - q)`` of A[p, q] in the finger's band. Fixed corners
    (``free_index < 0``) and entries outside the band get -1.
    """
    tets = np.asarray(tets)
    free_index = np.asarray(free_index)
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must be [E, 4], got shape {tets.shape}")
    if not (isinstance(bw, int) and bw >= 0):
        raise ValueError(f"bw must be an int >= 0, got {bw!r}")
    f = free_index[tets].astype(np.int64)  # [E, 4]
    out = np.full((len(tets), 90), -1, dtype=np.int64)
    k = 0
    for a in range(4):
        for c in range(a + 1):
            fa, fc = f[:, a], f[:, c]
            for i in range(3):
                for j in range(3):
                    if a == c:
                        ok = (fa >= 0) & (j <= i)
                        p, q = 3 * fa + i, 3 * fa + j
                    else:
                        ok = (fa >= 0) & (fc >= 0)
                        low = fc < fa
                        p = np.where(low, 3 * fa + i, 3 * fc + j)
                        q = np.where(low, 3 * fc + j, 3 * fa + i)
                    ok &= p - q <= bw
                    out[:, 9 * k + 3 * i + j] = np.where(ok, (bw + 1) * p + (p - q), -1)
            k += 1
    return out.astype(np.int32)


@wp.func_native(_ELEMENT_SYSTEM_CPU)
def _element_system_cpu(
    u: wp.array(dtype=vec3), u_prev: wp.array(dtype=vec3), tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=mat33), rest_volume: wp.array(dtype=real), mu: wp.array(dtype=real),
    lam: wp.array(dtype=real), stiffness_damping: real, slots: wp.array(dtype=wp.int32),
    num_tets: int, num_vertices: int, n: int, bw: int, vertex_force: wp.array(dtype=vec3),
    inverted: wp.array(dtype=wp.int32), band: wp.array(dtype=real), tid: int,
): ...  # fmt: skip


@wp.kernel
def corotated_element_system_cpu(
    u: wp.array(dtype=vec3),
    u_prev: wp.array(dtype=vec3),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=mat33),
    rest_volume: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    lam: wp.array(dtype=real),
    stiffness_damping: real,
    slots: wp.array(dtype=wp.int32),
    num_tets: int,
    num_vertices: int,
    n: int,
    bw: int,
    active: wp.array(dtype=wp.int32),
    # outputs
    vertex_force: wp.array(dtype=vec3),
    inverted: wp.array(dtype=wp.int32),
    # in/out
    band: wp.array(dtype=real),
):
    """:func:`corotated_element_system` as C++ vectorised across tets (CPU only; contiguous
    arrays). Launch with ``dim = B * ceil(num_tets / ELEMENT_LANES)``: thread
    ``b * chunks + k`` takes tets ``k L .. k L + L - 1`` of finger b (L = ELEMENT_LANES).
    ``slots`` [E * 90] are :func:`element_band_slots` (in place of ``free_index``).
    Unlike the Warp kernel it writes each vertex's summed elastic force,
    ``vertex_force[b V + v]`` [B * V] (tet by tet, corner by corner), instead of the
    corners' forces, and overwrites the band and the forces (thread k = 0 clears finger
    b's first). Fingers with ``active[b] == 0`` are skipped."""
    if active[wp.tid() // ((num_tets + ELEMENT_LANES - 1) // ELEMENT_LANES)] == 0:
        return
    _element_system_cpu(
        u, u_prev, tets, dm_inv, rest_volume, mu, lam, stiffness_damping, slots,
        num_tets, num_vertices, n, bw, vertex_force, inverted, band, wp.tid(),
    )  # fmt: skip
