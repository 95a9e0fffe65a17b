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
    "apply_step",
    "band_add",
    "bdf2_begin",
    "bdf2_end",
    "cable_target",
    "cable_tension_step",
    "corotated_element_forces",
    "corotated_element_hessian",
    "corotated_element_system",
    "embedded_points",
    "gather_residual",
    "jacobi_svd3",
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
    corner_force: wp.array(dtype=vec3),
    adj_offsets: wp.array(dtype=wp.int32),
    adj_corners: wp.array(dtype=wp.int32),
    cable_grad: wp.array(dtype=vec3),
    cable_offsets: wp.array(dtype=wp.int32),
    cable_points: wp.array(dtype=wp.int32),
    cable_weights: wp.array(dtype=real),
    tension: wp.array(dtype=real),
    free_index: wp.array(dtype=wp.int32),
    inertia: real,
    velocity_coeff: real,
    mass_damping: real,
    num_tets: int,
    num_vertices: int,
    num_points: int,
    # outputs
    rhs: wp.array3d(dtype=real),
):
    """Residual g of the implicit step and the cable gradient at each free vertex.

    g = m (inertia (u - u_prev) - velocity_coeff v_prev) + m mass_damping (u - u_prev)
        - sum of corner forces - m gravity - external + T dL/dx.
    Writes g to ``rhs[b, 0, 3 f + k]`` and dL/dx to ``rhs[b, 1, 3 f + k]``
    (f: the vertex's free index).
    """
    tid = wp.tid()
    b = tid // num_vertices
    vtx = tid - b * num_vertices
    fi = free_index[vtx]
    if fi < 0:
        return
    m = mass[vtx]
    dx = u[tid] - u_prev[tid]
    g = m * (inertia * dx - velocity_coeff * v_prev[tid] + mass_damping * dx - gravity)
    g -= external_force[tid]
    base = b * num_tets * 4
    for j in range(adj_offsets[vtx], adj_offsets[vtx + 1]):
        c = adj_corners[j]
        g -= corner_force[base + c]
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
    # in/out
    u: wp.array(dtype=vec3),
):
    """u_v -= step[b, 3 f : 3 f + 3] at every free vertex."""
    tid = wp.tid()
    b = tid // num_vertices
    vtx = tid - b * num_vertices
    fi = free_index[vtx]
    if fi < 0:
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
    # in/out
    tension: wp.array(dtype=real),
    step: wp.array2d(dtype=real),
):
    """Schur complement of the pull-only cable for finger b (one thread per finger).

    With z_u = K^-1 g and z_c = K^-1 dL/dx: the tension change making the
    linearised length hit ``target``, dT = (L - target - dL.z_u) / (dL.z_c),
    clamped so T >= 0; the Newton step is z_u + dT z_c.
    """
    b = wp.tid()
    a = real(0.0)
    d = real(0.0)
    for i in range(n):
        a += rhs[b, 1, i] * z[b, 0, i]
        d += rhs[b, 1, i] * z[b, 1, i]
    t_old = tension[b]
    t_new = wp.max(t_old + (length[b] - target[b] - a) / wp.max(d, real(1.0e-30)), real(0.0))
    tension[b] = t_new
    dt = t_new - t_old
    for i in range(n):
        step[b, i] = z[b, 0, i] + dt * z[b, 1, i]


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
    order :func:`softsim.banded.add_element_hessians` adds it.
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
