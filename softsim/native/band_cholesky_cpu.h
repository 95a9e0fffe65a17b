// Body of softsim.banded._cholesky_cpu (a wp.func_native; CPU only), after
// band_cpu_group.h. In scope: n, bw, row_start, fingers, count, band, l_interleaved,
// failed, g.
//
// band_cholesky (softsim/banded.py) for eight fingers at a time: thread g factors the
// fingers fingers[8 g .. 8 g + 7] (of the first count[0] entries: all fingers, or those
// still iterating) together, each scalar of band_cholesky becoming an 8-wide vector (one
// AVX-512 register) of the eight fingers' entries, so the short inner products need no
// horizontal sums and eight independent chains share each instruction (the envelope is
// the same for every finger). It reads A from the band (which it leaves as it is) and
// writes L interleaved, l8[8 g bs + W (w p + (p - q)) + lane] = L[p, q] of finger
// fingers[8 g + lane] (bs = n w); the solve reads l8. A group of fewer than eight
// fingers runs in the narrowest vectors that hold them, W = 2, 4 or 8 lanes, and
// repeats its first finger in the spare lanes (computed, never stored or flagged);
// threads past the list return. A lane's arithmetic does not depend on the other lanes
// or on W (element-wise operations only), so a finger's factor is the same bit for bit
// in any group.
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
