"""Batched banded Cholesky: assemble, factor and solve one SPD band matrix per finger.

The finger mesh is numbered layer by layer along its length, so its stiffness
matrix (and the cable's geometric stiffness, whose points sit on grid layers)
is banded: ``A[p, q] = 0`` for ``|p - q| > bw``. The lower band of finger b is
stored as ``band[b * bs + (bw + 1) * p + (p - q)]`` (``bs = n (bw + 1)``), so
factorisation costs ``n bw^2 / 2`` multiply-adds instead of ``n^3 / 6``.
One thread factors or solves one finger; assembly runs one thread per
element and adds into the band with atomics (elements share entries). On CPU a
launch runs serially, so the sums are reproducible; on CUDA their order, and
with it the last bits of the band, can change from run to run. Everything is
float64.
"""

from __future__ import annotations

import warp as wp

from softsim.kernels import real, vec3, vec4

# Keep the nested small loops rolled: unrolled, the cable kernel alone grows to
# megabytes of C++ and takes minutes to compile.
wp.set_module_options({"max_unroll": 1})

__all__ = [
    "add_cable_stiffness",
    "add_diagonal",
    "add_element_hessians",
    "band_cholesky",
    "band_solve",
]


@wp.func
def band_add(
    band: wp.array(dtype=real), base: int, bw: int, p: int, q: int, value: real
):  # fmt: skip
    """Add ``value`` to A[p, q] if it lies in the stored lower band (p >= q)."""
    if p >= q and p - q <= bw:
        wp.atomic_add(band, base + (bw + 1) * p + (p - q), value)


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


@wp.kernel
def add_diagonal(
    diagonal: wp.array(dtype=real),
    scale: real,
    n: int,
    bw: int,
    # in/out
    band: wp.array(dtype=real),
):
    """A[p, p] += scale * diagonal[p] for thread b * n + p (the lumped mass term)."""
    tid = wp.tid()
    b = tid // n
    p = tid - b * n
    band[b * n * (bw + 1) + (bw + 1) * p] += scale * diagonal[p]


@wp.kernel
def add_cable_stiffness(
    points: wp.array(dtype=vec3),
    cable_exit: vec3,
    tension: wp.array(dtype=real),
    tets: wp.array(dtype=wp.vec4i),
    cable_tets: wp.array(dtype=wp.int32),
    cable_bary: wp.array(dtype=vec4),
    free_index: wp.array(dtype=wp.int32),
    num_points: int,
    n: int,
    bw: int,
    # in/out
    band: wp.array(dtype=real),
):
    """Add the cable's geometric stiffness T d2L/dx2 of finger b (one thread per finger).

    Segment s ends at point i and starts at point i - 1 (the fixed exit for
    i = 0); its Hessian in the point positions is ``T (I - d d^T) / l`` on the
    (i, i) and (i-1, i-1) blocks and minus that on (i, i-1) and (i-1, i).
    """
    b = wp.tid()
    tb = tension[b]
    if tb <= real(0.0):
        return
    base = b * n * (bw + 1)
    prev = vec3(cable_exit)
    for i in range(num_points):
        p = points[b * num_points + i]
        seg = p - prev
        ell = wp.length(seg)
        prev = p
        if ell > real(1.0e-12):
            d = seg / ell
            hs = (tb / ell) * (wp.identity(n=3, dtype=real) - wp.outer(d, d))
            for side_a in range(2):
                pa = i - side_a
                if pa >= 0:
                    for side_c in range(2):
                        pc = i - side_c
                        if pc >= 0:
                            sign = real(1.0)
                            if side_a != side_c:
                                sign = real(-1.0)
                            ta = tets[cable_tets[pa]]
                            tc = tets[cable_tets[pc]]
                            wa = cable_bary[pa]
                            wc = cable_bary[pc]
                            for ka in range(4):
                                fa = free_index[ta[ka]]
                                if fa >= 0 and wa[ka] > real(0.0):
                                    for kc in range(4):
                                        fc = free_index[tc[kc]]
                                        if fc >= 0 and wc[kc] > real(0.0):
                                            wt = sign * wa[ka] * wc[kc]
                                            for r in range(3):
                                                for s in range(3):
                                                    band_add(
                                                        band, base, bw, 3 * fa + r, 3 * fc + s,
                                                        wt * hs[r, s],
                                                    )  # fmt: skip


@wp.func
def band_dot(band: wp.array(dtype=real), a: int, b: int, count: int) -> real:
    """sum_k band[a + k] * band[b + k] for k < count, with four partial sums (the
    latency of one dependent chain, not the multiply-adds, bounds a scalar loop)."""
    s0 = real(0.0)
    s1 = real(0.0)
    s2 = real(0.0)
    s3 = real(0.0)
    k = wp.int32(0)
    while k + 4 <= count:
        s0 += band[a + k] * band[b + k]
        s1 += band[a + k + 1] * band[b + k + 1]
        s2 += band[a + k + 2] * band[b + k + 2]
        s3 += band[a + k + 3] * band[b + k + 3]
        k += 4
    while k < count:
        s0 += band[a + k] * band[b + k]
        k += 1
    return (s0 + s1) + (s2 + s3)


@wp.kernel
def band_cholesky(
    n: int,
    bw: int,
    # in/out
    band: wp.array(dtype=real),
    failed: wp.array(dtype=wp.int32),
):
    """In-place Cholesky A = L L^T of finger b's band; flags a non-positive pivot."""
    b = wp.tid()
    base = b * n * (bw + 1)
    w = bw + 1
    for j in range(n):
        lo = wp.max(0, j - bw)
        # L[j, i] = (A[j, i] - sum_{k=lo}^{i-1} L[j, k] L[i, k]) / L[i, i], i = lo .. j-1;
        # L[j, k] sits at w j + (j - k): k = i - 1, i - 2, ... are consecutive entries.
        for i in range(lo, j):
            acc = band[base + w * j + (j - i)] - band_dot(
                band, base + w * j + (j - i) + 1, base + w * i + 1, i - lo
            )
            band[base + w * j + (j - i)] = acc / band[base + w * i]
        diag = band[base + w * j] - band_dot(band, base + w * j + 1, base + w * j + 1, j - lo)
        if diag <= real(0.0):
            failed[b] = 1
            diag = real(1.0e-300)
        band[base + w * j] = wp.sqrt(diag)


@wp.kernel
def band_solve(
    band: wp.array(dtype=real),
    n: int,
    bw: int,
    num_rhs: int,
    # in/out
    rhs: wp.array3d(dtype=real),
):
    """Solve L L^T z = rhs[b, r] in place for every right-hand side r (thread b * R + r)."""
    tid = wp.tid()
    b = tid // num_rhs
    r = tid - b * num_rhs
    base = b * n * (bw + 1)
    w = bw + 1
    for i in range(n):
        acc = rhs[b, r, i]
        for k in range(wp.max(0, i - bw), i):
            acc -= band[base + w * i + (i - k)] * rhs[b, r, k]
        rhs[b, r, i] = acc / band[base + w * i]
    for ii in range(n):
        i = n - 1 - ii
        acc = rhs[b, r, i]
        for k in range(i + 1, wp.min(n, i + bw + 1)):
            acc -= band[base + w * k + (k - i)] * rhs[b, r, k]
        rhs[b, r, i] = acc / band[base + w * i]
