"""Element forces and stiffness of the corotated tet-FEM finger, fused into one kernel.

:func:`corotated_element_system` computes each tet's deformation gradient and its SVD
(:func:`jacobi_svd3`) once and writes the corner forces and the lower half of the
element stiffness (the exact, PSD-projected Hessian of the corotated energy plus the
Rayleigh stiffness) straight into the band of :mod:`softsim.banded`.
:func:`corotated_element_system_cpu` is the same as C++ vectorised across tets
(``softsim/native/element_system_cpu.h``, CPU only). Batch layout as in
:mod:`softsim.kernels`: ``u[b * V + v]``, per-element outputs ``[b * E + e]``,
per-finger parameters ``[b]``. docs/simulator.md (Fast twins) says which of these
must agree and which test binds them.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from softsim import native
from softsim.banded import band_add
from softsim.kernels import mat33, real, vec3

# Nothing here is differentiated: no adjoint kernels (they more than doubled the
# compile time of the kernels).
wp.set_module_options({"enable_backward": False})

__all__ = [
    "ELEMENT_LANES",
    "corotated_element_system",
    "corotated_element_system_cpu",
    "corotated_element_system_cpu_unfused",
    "element_band_slots",
    "jacobi_svd3",
    "shape_gradient",
    "twist",
    "twist_weight",
]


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
    dofs: wp.array(dtype=wp.vec3i),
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

    ``u``, ``u_prev`` hold displacements from the rest shape (F = I + dU Dm^-1 keeps
    F exact at rest). Forces: corotated linear elasticity,
    P = 2 mu (F - R) + lam tr(R^T F - I) R, plus the damping stress
    ``stiffness_damping`` (= beta / h) times the corotated linear stress of F - F_prev at
    the current rotation R; written as the four corner forces
    ``corner_force[4 (b E + e) + k]``, with a non-positive det F flagged in
    ``inverted[b]``. Stiffness (12 x 12, row/column 3 a + i for corner a and axis i): the
    exact Hessian of the corotated energy,
    d2psi/dF2 = 2 mu I + lam vec(R) vec(R)^T + sum_t gamma_t vec(Q_t) vec(Q_t)^T over the
    three twist modes Q_t (Kim and Eberle, Dynamic Deformables), with
    gamma_t = (lam (tr S - 3) - 2 mu) 2 / (s_i + s_j) clamped at -2 mu (projection onto
    positive semi-definite), plus ``stiffness_damping`` times the corotated linear
    stiffness R K R^T; added into finger b's band (``band[b n (bw + 1) + ...]``) at the
    free dofs (``dofs[v]``: the dof of each of vertex v's axes, -1 where fixed; the free
    vertices' order ``free_index`` says which of a corner pair is the lower row), only
    where the lower band stores it (row >= column), corner pair by corner pair. Fingers
    with ``active[b] == 0`` are skipped.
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
            da = dofs[t[a]]
            for c in range(4):
                fc = free_index[t[c]]
                if fc >= 0 and fc <= fa:
                    dc = dofs[t[c]]
                    gc = shape_gradient(dmi, c)
                    rgc = r * gc
                    blk = wp.outer(ra1, rgc) + wp.outer(rgc, ra2) + wp.outer(qa0, q0 * gc)
                    blk += wp.outer(qa1, q1 * gc) + wp.outer(qa2, q2 * gc)
                    lap = lap_coeff * wp.dot(ga, gc)
                    for i in range(3):
                        blk[i, i] += lap
                    for i in range(3):
                        for j in range(3):
                            if (fc < fa or j <= i) and da[i] >= 0 and dc[j] >= 0:
                                band_add(band, base, bw, da[i], dc[j], blk[i, j])


#: Tets per thread of :func:`corotated_element_system_cpu` (one AVX-512 vector of doubles).
ELEMENT_LANES = 8

_ELEMENT_SYSTEM_CPU = native.source("fused_multiply_add.h", "element_system_cpu.h", device="cpu")
_ELEMENT_SYSTEM_CPU_UNFUSED = native.source("element_system_cpu.h", device="cpu")


def element_band_slots(
    tets: np.ndarray, free_index: np.ndarray, bw: int, dofs: np.ndarray | None = None
) -> np.ndarray:
    """Where each tet's stiffness entries go in a finger's band: int32 [E, 90], -1 for none.

    Slot ``9 k + 3 i + j`` is entry (i, j) of block K[a, c] of the k-th corner pair
    a >= c (k = a (a + 1) / 2 + c). With d_v the dofs of vertex v (``dofs`` [V, 3], -1
    for a fixed axis; default ``3 free_index[v] + axis``) it lands at A[d_a[i], d_c[j]] if
    f_c < f_a (``free_index``: the free vertices' order), at A[d_c[j], d_a[i]]
    (K[c, a] = K[a, c]^T) if f_a < f_c, and for a = c at A[d_a[i], d_a[j]] if j <= i: the
    lower half, as :func:`corotated_element_system` adds it. The value is the offset
    ``(bw + 1) p + (p - q)`` of A[p, q] in the finger's band. Fixed corners
    (``free_index < 0``), fixed axes and entries outside the band get -1.
    """
    tets = np.asarray(tets)
    free_index = np.asarray(free_index)
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must be [E, 4], got shape {tets.shape}")
    if not (isinstance(bw, int) and bw >= 0):
        raise ValueError(f"bw must be an int >= 0, got {bw!r}")
    if dofs is None:
        dofs = np.where(free_index[:, None] >= 0, 3 * free_index[:, None] + np.arange(3), -1)
    dofs = np.asarray(dofs, dtype=np.int64)
    if dofs.shape != (len(free_index), 3):
        raise ValueError(f"dofs must be [V={len(free_index)}, 3], got shape {dofs.shape}")
    f = free_index[tets].astype(np.int64)  # [E, 4]
    d = dofs[tets]  # [E, 4, 3]
    out = np.full((len(tets), 90), -1, dtype=np.int64)
    k = 0
    for a in range(4):
        for c in range(a + 1):
            fa, fc = f[:, a], f[:, c]
            for i in range(3):
                for j in range(3):
                    da, dc = d[:, a, i], d[:, c, j]
                    if a == c:
                        ok = (fa >= 0) & (j <= i)
                        p, q = da, d[:, a, j]
                    else:
                        ok = (fa >= 0) & (fc >= 0)
                        low = fc < fa
                        p = np.where(low, da, dc)
                        q = np.where(low, dc, da)
                    ok &= (p >= 0) & (q >= 0) & (p - q <= bw)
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


@wp.func_native(_ELEMENT_SYSTEM_CPU_UNFUSED)
def _element_system_cpu_unfused(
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
    b's first). Fingers with ``active[b] == 0`` are skipped. Its products and sums may fuse
    into multiply-adds (``SimConfig.fused_multiply_add``; the unfused twin is
    :func:`corotated_element_system_cpu_unfused`)."""
    if active[wp.tid() // ((num_tets + ELEMENT_LANES - 1) // ELEMENT_LANES)] == 0:
        return
    _element_system_cpu(
        u, u_prev, tets, dm_inv, rest_volume, mu, lam, stiffness_damping, slots,
        num_tets, num_vertices, n, bw, vertex_force, inverted, band, wp.tid(),
    )  # fmt: skip


@wp.kernel
def corotated_element_system_cpu_unfused(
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
    """:func:`corotated_element_system_cpu` with every multiplication and addition rounded
    on its own (``SimConfig.fused_multiply_add=False``)."""
    if active[wp.tid() // ((num_tets + ELEMENT_LANES - 1) // ELEMENT_LANES)] == 0:
        return
    _element_system_cpu_unfused(
        u, u_prev, tets, dm_inv, rest_volume, mu, lam, stiffness_damping, slots,
        num_tets, num_vertices, n, bw, vertex_force, inverted, band, wp.tid(),
    )  # fmt: skip
