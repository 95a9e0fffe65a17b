// Body of softsim.banded._solve_cuda (a wp.func_native; CUDA only). In scope: n, bw,
// band, lcol, inv_diag, rhs, b (the finger) and lane (0..31).
//
// band_solve (softsim/banded.py) for the two right-hand sides rhs[b, 0:2] with one warp
// per finger, from band_cholesky_cuda.cu's factor: forward by columns (lcol), backward
// by rows (band), a ring of 64 right-hand-side entries in registers, one broadcast per
// step.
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
