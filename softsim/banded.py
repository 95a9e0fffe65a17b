"""Batched banded Cholesky: assemble, factor and solve one SPD band matrix per finger.

The finger mesh is numbered layer by layer along its length, so its stiffness
matrix (and the cable's geometric stiffness, whose points sit on grid layers)
is banded: ``A[p, q] = 0`` for ``|p - q| > bw``. The lower band of finger b is
stored as ``band[b * bs + (bw + 1) * p + (p - q)]`` (``bs = n (bw + 1)``), so
factorisation costs ``n bw^2 / 2`` multiply-adds instead of ``n^3 / 6``.
Assembly runs one thread per element and adds into the band with atomics
(elements share entries). On CPU a launch runs serially, so the sums are
reproducible; on CUDA their order, and with it the last bits of the band, can
change from run to run. Everything is float64.

Three implementations of the factor and solve, the same factorisation (row
by row over each row's envelope):

* :func:`band_cholesky` / :func:`band_solve`: Warp's kernel language, one
  thread per finger, any device; the reference.
* :func:`band_cholesky_cpu` / :func:`band_solve_cpu`: C++ for the CPU, eight
  fingers per thread, each scalar of the reference an 8-wide vector (AVX-512;
  Warp builds CPU kernels with ``-march=native``); L goes to a separate array
  with the eight fingers' entries side by side
  (``softsim/native/band_cholesky_cpu.h``, ``band_solve_cpu.h``).
* :func:`band_cholesky_cuda` / :func:`band_solve_cuda`: CUDA, one warp of 32
  threads per finger, L also copied column-major so that a warp's loads are
  contiguous (``softsim/native/band_cholesky_cuda.cu``, ``band_solve_cuda.cu``).

They agree to rounding (tested to 1e-10 relative); ``docs/simulator.md`` (Fast
twins) says which test binds each pair, and (Speed) what each gains.
"""

from __future__ import annotations

import warp as wp

from softsim import native
from softsim.kernels import real, vec3, vec4

# Keep the nested small loops rolled: unrolled, the cable kernel alone grows to
# megabytes of C++ and takes minutes to compile. Nothing is differentiated.
wp.set_module_options({"max_unroll": 1, "enable_backward": False})

__all__ = [
    "add_cable_stiffness",
    "add_diagonal",
    "band_add",
    "band_cholesky",
    "band_cholesky_cpu",
    "band_cholesky_cuda",
    "band_solve",
    "band_solve_cpu",
    "band_solve_cuda",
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
def add_diagonal(
    diagonal: wp.array(dtype=real),
    scale: real,
    n: int,
    bw: int,
    per_thread: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    band: wp.array(dtype=real),
):
    """A[p, p] += scale * diagonal[p] (the lumped mass term), ``per_thread`` consecutive
    entries of one finger per thread: launch ``dim = B * ceil(n / per_thread)``. On CUDA
    one entry per thread; on the CPU, where every thread of a launch costs a call, a
    whole finger per thread. Fingers with ``active[b] == 0`` are skipped."""
    tid = wp.tid()
    chunks = (n + per_thread - 1) // per_thread
    b = tid // chunks
    if active[b] == 0:
        return
    p0 = (tid - b * chunks) * per_thread
    base = b * n * (bw + 1)
    for p in range(p0, wp.min(p0 + per_thread, n)):
        band[base + (bw + 1) * p] += scale * diagonal[p]


@wp.kernel
def add_cable_stiffness(
    points: wp.array(dtype=vec3),
    cable_exit: vec3,
    tension: wp.array(dtype=real),
    tets: wp.array(dtype=wp.vec4i),
    cable_tets: wp.array(dtype=wp.int32),
    cable_bary: wp.array(dtype=vec4),
    dofs: wp.array(dtype=wp.vec3i),
    num_points: int,
    n: int,
    bw: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    band: wp.array(dtype=real),
):
    """Add the cable's geometric stiffness T d2L/dx2 of finger b (one thread per finger).

    Segment s ends at point i and starts at point i - 1 (the fixed exit for
    i = 0); its Hessian in the point positions is ``T (I - d d^T) / l`` on the
    (i, i) and (i-1, i-1) blocks and minus that on (i, i-1) and (i-1, i), added at the
    free dofs ``dofs[v]`` (-1: a fixed axis) of the points' vertices. Fingers with
    ``active[b] == 0`` are skipped.
    """
    b = wp.tid()
    tb = tension[b]
    if tb <= real(0.0) or active[b] == 0:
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
                                da = dofs[ta[ka]]
                                if wa[ka] > real(0.0):
                                    for kc in range(4):
                                        dc = dofs[tc[kc]]
                                        if wc[kc] > real(0.0):
                                            wt = sign * wa[ka] * wc[kc]
                                            for r in range(3):
                                                for s in range(3):
                                                    if da[r] >= 0 and dc[s] >= 0:
                                                        band_add(
                                                            band, base, bw, da[r], dc[s],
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
    row_start: wp.array(dtype=wp.int32),
    active: wp.array(dtype=wp.int32),
    # in/out
    band: wp.array(dtype=real),
    failed: wp.array(dtype=wp.int32),
):
    """In-place Cholesky A = L L^T of finger b's band; flags a non-positive pivot.

    ``row_start[p]`` (>= p - bw) is the first column of row p's envelope:
    A[p, q] = 0 for q < row_start[p], and so is L[p, q] (Cholesky keeps the
    envelope), so the inner products start there. Fingers with ``active[b] == 0`` are
    skipped.
    """
    b = wp.tid()
    if active[b] == 0:
        return
    base = b * n * (bw + 1)
    w = bw + 1
    for j in range(n):
        lo_j = row_start[j]
        # L[j, i] = (A[j, i] - sum_{k=lo}^{i-1} L[j, k] L[i, k]) / L[i, i], i = lo_j .. j-1,
        # lo = max(lo_j, lo_i); L[j, k] sits at w j + (j - k): k = i - 1, i - 2, ... are
        # consecutive entries.
        for i in range(lo_j, j):
            lo = wp.max(lo_j, row_start[i])
            acc = band[base + w * j + (j - i)] - band_dot(
                band, base + w * j + (j - i) + 1, base + w * i + 1, i - lo
            )
            band[base + w * j + (j - i)] = acc / band[base + w * i]
        diag = band[base + w * j] - band_dot(band, base + w * j + 1, base + w * j + 1, j - lo_j)
        if diag <= real(0.0):
            failed[b] = 1
            diag = real(1.0e-300)
        band[base + w * j] = wp.sqrt(diag)


@wp.kernel
def band_solve(
    band: wp.array(dtype=real),
    n: int,
    bw: int,
    row_start: wp.array(dtype=wp.int32),
    num_rhs: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    rhs: wp.array3d(dtype=real),
):
    """Solve L L^T z = rhs[b, r] in place for every right-hand side r (thread b * R + r)
    of the fingers with ``active[b]``."""
    tid = wp.tid()
    b = tid // num_rhs
    if active[b] == 0:
        return
    r = tid - b * num_rhs
    base = b * n * (bw + 1)
    w = bw + 1
    for i in range(n):
        acc = rhs[b, r, i]
        for k in range(row_start[i], i):
            acc -= band[base + w * i + (i - k)] * rhs[b, r, k]
        rhs[b, r, i] = acc / band[base + w * i]
    for ii in range(n):
        i = n - 1 - ii
        acc = rhs[b, r, i]
        for k in range(i + 1, wp.min(n, i + bw + 1)):
            if row_start[k] <= i:
                acc -= band[base + w * k + (k - i)] * rhs[b, r, k]
        rhs[b, r, i] = acc / band[base + w * i]


# --------------------------------------------------------------------------- CPU
# The same factor and solve as C++ for the CPU (compiled away on CUDA), eight fingers
# per thread (softsim/native/band_cholesky_cpu.h says how; band_cpu_group.h is the start
# both share, so the factor and the solve of a group always agree on its layout).
_CHOLESKY_CPU = native.source("band_cpu_group.h", "band_cholesky_cpu.h", device="cpu")
_SOLVE_CPU = native.source("band_cpu_group.h", "band_solve_cpu.h", device="cpu")


@wp.func_native(_CHOLESKY_CPU)
def _cholesky_cpu(
    n: int, bw: int, row_start: wp.array(dtype=wp.int32), fingers: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32), band: wp.array(dtype=real),
    l_interleaved: wp.array(dtype=real), failed: wp.array(dtype=wp.int32), g: int,
): ...  # fmt: skip


@wp.kernel
def band_cholesky_cpu(
    n: int,
    bw: int,
    row_start: wp.array(dtype=wp.int32),
    fingers: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    band: wp.array(dtype=real),
    # outputs
    l_interleaved: wp.array(dtype=real),
    failed: wp.array(dtype=wp.int32),
):
    """:func:`band_cholesky` of eight fingers per thread as vectorised C++ (CPU only;
    contiguous arrays; ``dim = ceil(B / 8)``), for the fingers ``fingers[:count[0]]``
    (int32 [B] and [1]). ``band`` is read, not overwritten; L goes to
    ``l_interleaved`` [ceil(B / 8) * 8 * n * (bw + 1)], the eight fingers of a group
    side by side (see the comment above)."""
    _cholesky_cpu(n, bw, row_start, fingers, count, band, l_interleaved, failed, wp.tid())


@wp.func_native(_SOLVE_CPU)
def _solve_cpu(
    l_interleaved: wp.array(dtype=real), n: int, bw: int, row_start: wp.array(dtype=wp.int32),
    fingers: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
    rhs: wp.array3d(dtype=real), g: int,
): ...  # fmt: skip


@wp.kernel
def band_solve_cpu(
    l_interleaved: wp.array(dtype=real),
    n: int,
    bw: int,
    row_start: wp.array(dtype=wp.int32),
    fingers: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    # in/out
    rhs: wp.array3d(dtype=real),
):
    """:func:`band_solve` for two right-hand sides ``rhs[b, 0:2]`` from the factor of
    :func:`band_cholesky_cpu` with the same ``fingers`` and ``count``, eight fingers per
    thread as vectorised C++ (CPU only; contiguous arrays; ``dim = ceil(B / 8)``)."""
    _solve_cpu(l_interleaved, n, bw, row_start, fingers, count, rhs, wp.tid())


# -------------------------------------------------------------------------- CUDA
# The same factor and solve as CUDA, one warp (32 threads) per finger
# (softsim/native/band_cholesky_cuda.cu says how): lane l holds the entries l and
# l + 32 of the row or window at hand in registers, so the band may be at most 63
# wide (bw + 1 <= 64; wider bands take the Warp kernels).
_CHOLESKY_CUDA = native.source("band_cholesky_cuda.cu", device="cuda")
_SOLVE_CUDA = native.source("band_solve_cuda.cu", device="cuda")


@wp.func_native(_CHOLESKY_CUDA)
def _cholesky_cuda(
    n: int, bw: int, row_start: wp.array(dtype=wp.int32), band: wp.array(dtype=real),
    lcol: wp.array(dtype=real), inv_diag: wp.array(dtype=real),
    failed: wp.array(dtype=wp.int32), b: int, lane: int,
): ...  # fmt: skip


@wp.kernel
def band_cholesky_cuda(
    n: int,
    bw: int,
    row_start: wp.array(dtype=wp.int32),
    active: wp.array(dtype=wp.int32),
    # in/out
    band: wp.array(dtype=real),
    lcol: wp.array(dtype=real),
    inv_diag: wp.array(dtype=real),
    failed: wp.array(dtype=wp.int32),
):
    """:func:`band_cholesky` with one warp per finger (thread 32 b + lane; CUDA only,
    ``bw + 1 <= 64``). Also writes L column-major to ``lcol`` (same size as ``band``,
    zero outside the envelope: allocate it zeroed) and 1 / L[j, j] to ``inv_diag[b n + j]``.
    Fingers with ``active[b] == 0`` are skipped (their whole warp returns)."""
    tid = wp.tid()
    b = tid // 32
    if active[b] == 0:
        return
    _cholesky_cuda(n, bw, row_start, band, lcol, inv_diag, failed, b, tid - 32 * b)


@wp.func_native(_SOLVE_CUDA)
def _solve_cuda(
    n: int, bw: int, band: wp.array(dtype=real), lcol: wp.array(dtype=real),
    inv_diag: wp.array(dtype=real), rhs: wp.array3d(dtype=real), b: int, lane: int,
): ...  # fmt: skip


@wp.kernel
def band_solve_cuda(
    band: wp.array(dtype=real),
    lcol: wp.array(dtype=real),
    inv_diag: wp.array(dtype=real),
    n: int,
    bw: int,
    active: wp.array(dtype=wp.int32),
    # in/out
    rhs: wp.array3d(dtype=real),
):
    """:func:`band_solve` for two right-hand sides ``rhs[b, 0:2]`` with one warp per
    finger (thread 32 b + lane; CUDA only, ``bw + 1 <= 64``), from the factor of
    :func:`band_cholesky_cuda`. The envelope needs no table: L is zero outside it.
    Fingers with ``active[b] == 0`` are skipped."""
    tid = wp.tid()
    b = tid // 32
    if active[b] == 0:
        return
    _solve_cuda(n, bw, band, lcol, inv_diag, rhs, b, tid - 32 * b)
