"""Reference kernels and layout decoders that only the tests use.

:func:`corotated_element_forces` and :func:`corotated_element_hessian` (with
:func:`add_element_hessians`) are what :func:`softsim.elements.corotated_element_system`
fuses: the same formulas, with ``wp.svd3`` instead of the Jacobi SVD, two SVDs and a
144-entry buffer per tet, the stiffness scattered into the band afterwards.
:func:`unpack_interleaved` reads the C++ band factor's interleaved L
(:func:`softsim.banded.band_cholesky_cpu`) back into the finger-major band layout.
docs/simulator.md (Fast twins) lists which test binds which pair.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from softsim.banded import band_add
from softsim.elements import shape_gradient, twist, twist_weight
from softsim.kernels import mat33, real, vec3

wp.set_module_options({"enable_backward": False})

__all__ = [
    "add_element_hessians",
    "corotated_element_forces",
    "corotated_element_hessian",
    "lane_width",
    "unpack_interleaved",
]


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
def add_element_hessians(
    hessian: wp.array(dtype=real),
    tets: wp.array(dtype=wp.vec4i),
    free_index: wp.array(dtype=wp.int32),
    num_tets: int,
    n: int,
    bw: int,
    # in/out
    band: wp.array(dtype=real),
):
    """Scatter the 12 x 12 element Hessians (``hessian[144 t + 12 p + q]``) into the band."""
    tid = wp.tid()
    b = tid // num_tets
    e = tid - b * num_tets
    t = tets[e]
    base = b * n * (bw + 1)
    for a in range(4):
        fa = free_index[t[a]]
        if fa >= 0:
            for c in range(4):
                fc = free_index[t[c]]
                if fc >= 0:
                    for i in range(3):
                        for j in range(3):
                            band_add(
                                band, base, bw, 3 * fa + i, 3 * fc + j,
                                hessian[144 * tid + 12 * (3 * a + i) + 3 * c + j],
                            )  # fmt: skip


def lane_width(lanes: int) -> int:
    """The vector width (2, 4 or 8) in which the C++ factor and solve run a group of
    ``lanes`` (1-8) fingers."""
    return 2 if lanes <= 2 else 4 if lanes <= 4 else 8


def unpack_interleaved(l_interleaved, batch: int, n: int, bw: int):
    """[ceil(B / 8) * 8 * n * (bw + 1)] (the layout of :func:`band_cholesky_cpu` for the
    first ``batch`` listed fingers) -> float64 [B, n, bw + 1], finger-major like the band."""
    flat = l_interleaved.numpy() if hasattr(l_interleaved, "numpy") else l_interleaved
    bs = n * (bw + 1)
    out = []
    for g in range(-(-batch // 8)):
        lanes = min(8, batch - 8 * g)
        width = lane_width(lanes)
        part = flat[8 * g * bs : 8 * g * bs + width * bs].reshape(n, bw + 1, width)
        out.append(part.transpose(2, 0, 1)[:lanes])
    return np.concatenate(out)
