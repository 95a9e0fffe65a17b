// Body of softsim.banded._cholesky_cuda (a wp.func_native; CUDA only, compiled away on
// the CPU). In scope: n, bw, row_start, band, lcol, inv_diag, failed, b (the finger)
// and lane (0..31).
//
// band_cholesky (softsim/banded.py) with one warp (32 threads) per finger instead of one
// thread: a single thread's chain of dependent loads left the GPU idle. Lane l holds the
// entries l and l + 32 of the row at hand in registers, so the band may be at most 63
// wide (bw + 1 <= 64). Row j's entries L[j, i], i = lo .. j - 1, solve a triangular
// system whose column k is L[., k]; the lanes' loads of one column are contiguous in a
// column-major copy lcol[w q + (p - q)] = L[p, q] written beside the row-major band
// (which receives L too, so the CPU and CUDA bands agree). Each step broadcasts one
// finished entry (one shuffle), so a row costs its envelope width in shuffle latencies.
// inv_diag keeps 1 / L[j, j] for the solve.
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
