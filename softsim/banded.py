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
  with the eight fingers' entries side by side.
* :func:`band_cholesky_cuda` / :func:`band_solve_cuda`: CUDA, one warp of 32
  threads per finger, L also copied column-major so that a warp's loads are
  contiguous.

They agree to rounding (tested to 1e-10 relative); see ``docs/simulator.md``
(Speed) for what each gains.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from softsim.kernels import band_add, real, vec3, vec4

# Keep the nested small loops rolled: unrolled, the cable kernel alone grows to
# megabytes of C++ and takes minutes to compile. Nothing is differentiated.
wp.set_module_options({"max_unroll": 1, "enable_backward": False})

__all__ = [
    "add_cable_stiffness",
    "add_diagonal",
    "add_element_hessians",
    "band_cholesky",
    "band_cholesky_cpu",
    "band_solve",
    "band_solve_cpu",
    "lane_width",
    "unpack_interleaved",
]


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
    free_index: wp.array(dtype=wp.int32),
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
    (i, i) and (i-1, i-1) blocks and minus that on (i, i-1) and (i-1, i).
    Fingers with ``active[b] == 0`` are skipped.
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
# The same factor and solve as C++ for the CPU (compiled away on CUDA), eight
# fingers at a time: thread g factors the fingers ``fingers[8 g .. 8 g + 7]`` (of
# the first ``count[0]`` entries: all fingers, or those still iterating) together, each
# scalar of band_cholesky becoming an 8-wide vector (one AVX-512 register) of the
# eight fingers' entries, so the short inner products need no horizontal sums
# and eight independent chains share each instruction (the envelope is the same
# for every finger). The factor reads A from the band (which it leaves as it is)
# and writes L interleaved, ``l8[8 g bs + W (w p + (p - q)) + lane] = L[p, q]`` of
# finger ``fingers[8 g + lane]`` (``bs = n w``); the solve reads l8. A group of
# fewer than eight fingers (the last of a batch, or the few fingers still iterating)
# runs in the narrowest vectors that hold them, W = 2, 4 or 8 lanes (a lone finger
# costs a quarter of eight), and repeats its first finger in the spare lanes
# (computed, never stored or flagged); threads past the list return. A lane's
# arithmetic does not depend on the other lanes or on W (element-wise operations
# only), so a finger's factor is the same bit for bit in any group.

# The start of both: group g's fingers and ``by_width(body)``, which runs ``body(V{})``
# with V the narrowest vector of 2, 4 or 8 doubles that holds them (lane_width), so
# the factor and the solve of a group always agree on its layout.
_CPU_GROUP = r"""
#if !defined(__CUDA_ARCH__)
#pragma clang diagnostic ignored "-Wvla-cxx-extension"
typedef double v2 __attribute__((vector_size(16), aligned(8)));
typedef double v4 __attribute__((vector_size(32), aligned(8)));
typedef double v8 __attribute__((vector_size(64), aligned(8)));
const int w = bw + 1;
const size_t bs = (size_t)n * (size_t)w;
const int* start = row_start.data;
const int lanes = count.data[0] - 8 * g < 8 ? count.data[0] - 8 * g : 8;
if (lanes <= 0) return;
const int* ids = fingers.data + 8 * g;
auto by_width = [&](auto body) {
    if (lanes <= 2) body(v2{}); else if (lanes <= 4) body(v4{}); else body(v8{});
};
"""

_CHOLESKY_CPU = (
    _CPU_GROUP
    + r"""
// the group's fingers as the lanes of a V
by_width([&](auto zero) {
    typedef decltype(zero) V;
    constexpr int W = sizeof(V) / sizeof(double);
    V* l8 = (V*)(l_interleaved.data + (size_t)g * bs * 8);
    const double* src[W];
    for (int l = 0; l < W; ++l) src[l] = band.data + (size_t)ids[l < lanes ? l : 0] * bs;
    V inv_diag[n];  // 1 / L[i, i]: a multiply instead of a divide in the chain below
    int bad = 0;  // lanes with a non-positive pivot
    for (int j = 0; j < n; ++j) {
        const int lo_j = start[j];
        V* rj = l8 + (size_t)w * j;  // rj[j - k] = L[j, k]
        for (int d = 0; d <= j - lo_j; ++d) {  // A[j, j - d] of the group's fingers
            V x;
            for (int l = 0; l < W; ++l) x[l] = src[l][(size_t)w * j + d];
            rj[d] = x;
        }
        for (int i = lo_j; i < j; ++i) {
            // L[j, i] = (A[j, i] - sum_k L[j, k] L[i, k]) / L[i, i], k from max(lo_j, lo_i)
            const V* x = rj + (j - i) + 1;  // L[j, i - 1 - t]
            const V* y = l8 + (size_t)w * i + 1;  // L[i, i - 1 - t]
            const int count = i - (lo_j > start[i] ? lo_j : start[i]);
            // t = 0 is L[j, i - 1], finished just before: its product goes in last, so the
            // chain from one entry to the next is a multiply-add and a multiplication
            V s0 = {0.0}, s1 = {0.0}, s2 = {0.0}, s3 = {0.0};
            int t = 1;
            for (; t + 4 <= count; t += 4) {
                s0 += x[t] * y[t];
                s1 += x[t + 1] * y[t + 1];
                s2 += x[t + 2] * y[t + 2];
                s3 += x[t + 3] * y[t + 3];
            }
            for (; t < count; ++t) s0 += x[t] * y[t];
            V r = rj[j - i] - ((s0 + s1) + (s2 + s3));
            if (count > 0) r -= x[0] * y[0];
            rj[j - i] = r * inv_diag[i];
        }
        const int count = j - lo_j;
        V s0 = {0.0}, s1 = {0.0};
        int t = 0;
        for (; t + 2 <= count; t += 2) {
            s0 += rj[1 + t] * rj[1 + t];
            s1 += rj[2 + t] * rj[2 + t];
        }
        if (t < count) s0 += rj[1 + t] * rj[1 + t];
        V diag = rj[0] - (s0 + s1), root, inv;
        for (int l = 0; l < W; ++l) {
            double dl = diag[l];
            if (!(dl > 0.0)) {
                if (l < lanes) bad |= 1 << l;
                dl = 1.0e-300;
            }
            root[l] = wp::sqrt(dl);
            inv[l] = 1.0 / root[l];
        }
        rj[0] = root;
        inv_diag[j] = inv;
    }
    for (int l = 0; l < lanes; ++l)
        if ((bad >> l) & 1) failed.data[ids[l]] = 1;
});
#endif
"""
)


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


_SOLVE_CPU = (
    _CPU_GROUP
    + r"""
by_width([&](auto zero) {  // the factor's lane width for this group
    typedef decltype(zero) V;
    constexpr int W = sizeof(V) / sizeof(double);
    const V* l8 = (const V*)(l_interleaved.data + (size_t)g * bs * 8);
    V z0[n], z1[n];  // the two right-hand sides of the group's fingers
    for (int l = 0; l < W; ++l) {
        const double* r = rhs.data + (size_t)ids[l < lanes ? l : 0] * 2 * (size_t)n;
        for (int p = 0; p < n; ++p) {
            z0[p][l] = r[p];
            z1[p][l] = r[n + p];
        }
    }
    // forward: L y = r, z_i = (r_i - sum_{k < i} L[i, k] z_k) / L[i, i]
    for (int i = 0; i < n; ++i) {
        const V* ri = l8 + (size_t)w * i;  // ri[i - k] = L[i, k]
        V s0 = {0.0}, s1 = {0.0};
        for (int k = start[i]; k < i; ++k) {
            s0 += ri[i - k] * z0[k];
            s1 += ri[i - k] * z1[k];
        }
        z0[i] = (z0[i] - s0) / ri[0];
        z1[i] = (z1[i] - s1) / ri[0];
    }
    // backward: L^T z = y, column by column: z_i /= L[i, i]; z_k -= L[i, k] z_i (k < i)
    for (int i = n - 1; i >= 0; --i) {
        const V* ri = l8 + (size_t)w * i;
        const V x0 = z0[i] / ri[0];
        const V x1 = z1[i] / ri[0];
        z0[i] = x0;
        z1[i] = x1;
        for (int k = start[i]; k < i; ++k) {
            z0[k] -= ri[i - k] * x0;
            z1[k] -= ri[i - k] * x1;
        }
    }
    for (int l = 0; l < lanes; ++l) {
        double* r = rhs.data + (size_t)ids[l] * 2 * (size_t)n;
        for (int p = 0; p < n; ++p) {
            r[p] = z0[p][l];
            r[n + p] = z1[p][l];
        }
    }
});
#endif
"""
)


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


# -------------------------------------------------------------------------- CUDA
# The same factor and solve as CUDA, one warp (32 threads) per finger instead of
# one thread: a single thread's chain of dependent loads left the GPU idle
# (about 0.9 s per frame at 12 000 fingers, whatever the batch). Lane l holds the
# entries l and l + 32 of the row or window at hand in registers, so the band
# may be at most 63 wide (bw + 1 <= 64; wider bands take the Warp kernels).
#
# Factor, row j: the row's entries L[j, i], i = lo .. j - 1, solve a triangular
# system whose column k is L[., k]; the lanes' loads of one column are
# contiguous in a column-major copy ``lcol[w q + (p - q)] = L[p, q]`` written
# beside the row-major band (which receives L too, so the CPU and CUDA bands
# agree). Each step broadcasts one finished entry (one shuffle), so a row costs
# its envelope width in shuffle latencies. ``inv_diag`` keeps 1 / L[j, j] for
# the solve. Solve: forward by columns (lcol), backward by rows (band), a ring
# of 64 right-hand-side entries in registers, one broadcast per step.

_CHOLESKY_CUDA = r"""
#if defined(__CUDA_ARCH__)
const unsigned full = 0xffffffffu;
const int w = bw + 1;
double* a = band.data + (size_t)b * (size_t)n * (size_t)w;  // a[w p + (p - q)] = L[p, q]
double* c = lcol.data + (size_t)b * (size_t)n * (size_t)w;  // c[w q + (p - q)] = L[p, q]
double* d = inv_diag.data + (size_t)b * (size_t)n;
const int* start = row_start.data;
bool bad = false;
for (int j = 0; j < n; ++j) {
    const int lo = start[j];
    const int m = j - lo;
    const int i0 = lo + lane, i1 = lo + lane + 32;  // this lane's entries of row j
    double acc0 = i0 < j ? a[(size_t)w * j + (j - i0)] : 0.0;
    double acc1 = i1 < j ? a[(size_t)w * j + (j - i1)] : 0.0;
    for (int t = 0; t < m; ++t) {
        // entry k = lo + t is complete (every column before k is subtracted): scale,
        // broadcast, subtract column k from the entries after it
        const int k = lo + t;
        const double mine = (t < 32 ? acc0 : acc1) * d[k];
        const double v = __shfl_sync(full, mine, t & 31);
        if (lane == (t & 31)) {
            if (t < 32) acc0 = v; else acc1 = v;
        }
        const double* ck = c + (size_t)w * k;  // ck[p - k] = L[p, k]
        if (i0 > k && i0 < j) acc0 -= v * ck[i0 - k];
        if (i1 > k && i1 < j) acc1 -= v * ck[i1 - k];
    }
    if (i0 < j) {
        a[(size_t)w * j + (j - i0)] = acc0;
        c[(size_t)w * i0 + (j - i0)] = acc0;
    }
    if (i1 < j) {
        a[(size_t)w * j + (j - i1)] = acc1;
        c[(size_t)w * i1 + (j - i1)] = acc1;
    }
    double s = acc0 * acc0 + acc1 * acc1;
    for (int off = 16; off > 0; off >>= 1) s += __shfl_xor_sync(full, s, off);
    double diag = a[(size_t)w * j] - s;
    if (!(diag > 0.0)) {
        bad = true;
        diag = 1.0e-300;
    }
    const double ljj = wp::sqrt(diag);
    __syncwarp();  // every lane has read a[w j] before lane 0 overwrites it
    if (lane == 0) {
        a[(size_t)w * j] = ljj;
        c[(size_t)w * j] = ljj;
        d[j] = 1.0 / ljj;
    }
    __syncwarp();  // row j's stores are visible to every lane before row j + 1
}
if (bad && lane == 0) failed.data[b] = 1;
#endif
"""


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


_SOLVE_CUDA = r"""
#if defined(__CUDA_ARCH__)
const unsigned full = 0xffffffffu;
const int w = bw + 1;
const double* a = band.data + (size_t)b * (size_t)n * (size_t)w;
const double* c = lcol.data + (size_t)b * (size_t)n * (size_t)w;
const double* d = inv_diag.data + (size_t)b * (size_t)n;
double* z0 = rhs.data + (size_t)b * 2 * (size_t)n;
double* z1 = z0 + n;
// Lane l, slot s holds the entry p = l + 32 s (mod 64) of the 64 after (forward) or
// before (backward) the current one; r<rhs><slot>.
double r00, r01, r10, r11;
{
    const int p0 = lane, p1 = lane + 32;
    r00 = p0 < n ? z0[p0] : 0.0;
    r10 = p0 < n ? z1[p0] : 0.0;
    r01 = p1 < n ? z0[p1] : 0.0;
    r11 = p1 < n ? z1[p1] : 0.0;
}
// forward, L y = r by columns: y_k = r_k / L[k, k]; r_p -= L[p, k] y_k, p = k + 1 .. k + bw
for (int k = 0; k < n; ++k) {
    const int owner = k & 31;
    const bool hi = (k >> 5) & 1;
    const double y0 = __shfl_sync(full, hi ? r01 : r00, owner) * d[k];
    const double y1 = __shfl_sync(full, hi ? r11 : r10, owner) * d[k];
    const double* ck = c + (size_t)w * k;
    const int q0 = (lane - k) & 63, q1 = (lane + 32 - k) & 63;  // p - k of each slot
    if (q0 >= 1 && q0 <= bw && k + q0 < n) {
        r00 -= ck[q0] * y0;
        r10 -= ck[q0] * y1;
    }
    if (q1 >= 1 && q1 <= bw && k + q1 < n) {
        r01 -= ck[q1] * y0;
        r11 -= ck[q1] * y1;
    }
    if (q0 == 0 || q1 == 0) {  // the owner: store y_k, take over entry k + 64
        z0[k] = y0;
        z1[k] = y1;
        const int p = k + 64;
        const double n0 = p < n ? z0[p] : 0.0, n1 = p < n ? z1[p] : 0.0;
        if (q0 == 0) { r00 = n0; r10 = n1; } else { r01 = n0; r11 = n1; }
    }
}
__syncwarp();  // every y is stored before the backward pass reads them
// backward, L^T x = y by rows: x_i = y_i / L[i, i]; y_k -= L[i, k] x_i, k = i - bw .. i - 1
{
    const int p0 = (n - 1) - ((n - 1 - lane) & 63), p1 = (n - 1) - ((n - 1 - lane - 32) & 63);
    r00 = p0 >= 0 ? z0[p0] : 0.0;
    r10 = p0 >= 0 ? z1[p0] : 0.0;
    r01 = p1 >= 0 ? z0[p1] : 0.0;
    r11 = p1 >= 0 ? z1[p1] : 0.0;
}
for (int i = n - 1; i >= 0; --i) {
    const int owner = i & 31;
    const bool hi = (i >> 5) & 1;
    const double x0 = __shfl_sync(full, hi ? r01 : r00, owner) * d[i];
    const double x1 = __shfl_sync(full, hi ? r11 : r10, owner) * d[i];
    const double* ai = a + (size_t)w * i;  // ai[i - k] = L[i, k]
    const int q0 = (i - lane) & 63, q1 = (i - lane - 32) & 63;  // i - k of each slot
    if (q0 >= 1 && q0 <= bw && i - q0 >= 0) {
        r00 -= ai[q0] * x0;
        r10 -= ai[q0] * x1;
    }
    if (q1 >= 1 && q1 <= bw && i - q1 >= 0) {
        r01 -= ai[q1] * x0;
        r11 -= ai[q1] * x1;
    }
    if (q0 == 0 || q1 == 0) {  // the owner: store x_i, take over entry i - 64
        z0[i] = x0;
        z1[i] = x1;
        const int p = i - 64;
        const double n0 = p >= 0 ? z0[p] : 0.0, n1 = p >= 0 ? z1[p] : 0.0;
        if (q0 == 0) { r00 = n0; r10 = n1; } else { r01 = n0; r11 = n1; }
    }
}
#endif
"""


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
