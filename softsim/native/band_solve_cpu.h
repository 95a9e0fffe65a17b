// Body of softsim.banded._solve_cpu (a wp.func_native; CPU only), after
// band_cpu_group.h. In scope: l_interleaved, n, bw, row_start, fingers, count, rhs, g.
//
// band_solve (softsim/banded.py) for the two right-hand sides rhs[b, 0:2] of eight
// fingers at a time, from band_cholesky_cpu.h's interleaved factor of the same group.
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
