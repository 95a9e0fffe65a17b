// Body of softsim.kernels._element_system_cpu (a wp.func_native; CPU only, compiled
// away on CUDA). In scope: the arrays u, u_prev, tets, dm_inv, rest_volume, mu, lam,
// slots, vertex_force, inverted, band; the scalars stiffness_damping, num_tets,
// num_vertices, n, bw; and tid, this thread's index.
//
// corotated_element_system (softsim/kernels.py) as C++ vectorised across tets: one
// thread takes LANES consecutive tets of one finger, held as structure-of-arrays lanes
// x[k][l], and every step but the gather and the band scatter is a loop over the lanes
// that clang vectorises (Warp builds CPU kernels with -march=native). The Jacobi SVD is
// jacobi_svd3's, lane by lane with masks: a lane stops rotating once its off-diagonal
// is below the tolerance, and the sweeps stop when every lane has. The formulas and the
// band's order of additions are those of corotated_element_system, which it must agree
// with to rounding (tests/test_softsim_kernels.py; docs/simulator.md, Fast twins).
#define LANES 8
#define UNROLL _Pragma("unroll")
#define LANE_LOOP _Pragma("clang loop vectorize(enable) vectorize_width(8) interleave_count(1)") \
    for (int l = 0; l < LANES; ++l)
const int chunks = (num_tets + LANES - 1) / LANES;
const int b = tid / chunks;
const int e0 = (tid - b * chunks) * LANES;
const int count = num_tets - e0 < LANES ? num_tets - e0 : LANES;
const double* uu = (const double*)u.data + (size_t)3 * (size_t)b * (size_t)num_vertices;
const double* up = (const double*)u_prev.data + (size_t)3 * (size_t)b * (size_t)num_vertices;
const int* tt = (const int*)tets.data;
const double* dmd = (const double*)dm_inv.data;
const double m = mu.data[b];
const double la = lam.data[b];
const double cd = stiffness_damping;
// gather (lanes past the last tet repeat it; their results are not written)
double du[9][LANES], dd[9][LANES], dmi[9][LANES], vol[LANES];
for (int l = 0; l < LANES; ++l) {
    const int e = e0 + (l < count ? l : count - 1);
    const int* t = tt + 4 * e;
    const double* x0 = uu + 3 * t[0];
    const double* p0 = up + 3 * t[0];
    UNROLL for (int k = 0; k < 3; ++k) {
        const double* xk = uu + 3 * t[k + 1];
        const double* pk = up + 3 * t[k + 1];
        UNROLL for (int i = 0; i < 3; ++i) {
            du[3 * i + k][l] = xk[i] - x0[i];  // dU[i, k]: column k = corner k + 1
            dd[3 * i + k][l] = (xk[i] - x0[i]) - (pk[i] - p0[i]);
        }
    }
    UNROLL for (int k = 0; k < 9; ++k) dmi[k][l] = dmd[9 * e + k];
    vol[l] = rest_volume.data[e];
}
// F = I + dU Dm^-1, det F, A = F^T F
double f[9][LANES], a00[LANES], a11[LANES], a22[LANES], a01[LANES], a02[LANES], a12[LANES];
double v[9][LANES], tol[LANES];
int flip[LANES];
LANE_LOOP {
    double fl[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            fl[3 * i + j] = (i == j ? 1.0 : 0.0) + (du[3 * i][l] * dmi[j][l]
                + du[3 * i + 1][l] * dmi[3 + j][l] + du[3 * i + 2][l] * dmi[6 + j][l]);
    UNROLL for (int k = 0; k < 9; ++k) f[k][l] = fl[k];
    const double det = fl[0] * (fl[4] * fl[8] - fl[5] * fl[7])
        - fl[1] * (fl[3] * fl[8] - fl[5] * fl[6]) + fl[2] * (fl[3] * fl[7] - fl[4] * fl[6]);
    flip[l] = det <= 0.0;
    a00[l] = fl[0] * fl[0] + fl[3] * fl[3] + fl[6] * fl[6];
    a11[l] = fl[1] * fl[1] + fl[4] * fl[4] + fl[7] * fl[7];
    a22[l] = fl[2] * fl[2] + fl[5] * fl[5] + fl[8] * fl[8];
    a01[l] = fl[0] * fl[1] + fl[3] * fl[4] + fl[6] * fl[7];
    a02[l] = fl[0] * fl[2] + fl[3] * fl[5] + fl[6] * fl[8];
    a12[l] = fl[1] * fl[2] + fl[4] * fl[5] + fl[7] * fl[8];
    const double scale = a00[l] + a11[l] + a22[l];
    tol[l] = 1.0e-30 * scale * scale;
    UNROLL for (int k = 0; k < 9; ++k) v[k][l] = (k % 4 == 0) ? 1.0 : 0.0;
}
// cyclic Jacobi on A, masked per lane
for (int sweep = 0; sweep < 12; ++sweep) {
    int active = 0;
    for (int l = 0; l < count; ++l)
        active |= a01[l] * a01[l] + a02[l] * a02[l] + a12[l] * a12[l] > tol[l];
    if (!active) break;
    LANE_LOOP {
        const bool on = a01[l] * a01[l] + a02[l] * a02[l] + a12[l] * a12[l] > tol[l];
        double x00 = a00[l], x11 = a11[l], x22 = a22[l], x01 = a01[l], x02 = a02[l], x12 = a12[l];
        double vl[9];
        UNROLL for (int k = 0; k < 9; ++k) vl[k] = v[k][l];
#define JACOBI_ROT(APP, AQQ, APQ, AX, AY, P, Q)                                          \
        {                                                                                 \
            const bool go = on && APQ != 0.0;                                             \
            const double th = (AQQ - APP) / (2.0 * APQ);                                  \
            const double tr = (th < 0.0 ? -1.0 : 1.0)                                     \
                / (wp::abs(th) + wp::sqrt(th * th + 1.0));                                \
            const double cr = 1.0 / wp::sqrt(tr * tr + 1.0);                              \
            const double t = go ? tr : 0.0;                                               \
            const double c = go ? cr : 1.0;                                               \
            const double s = go ? tr * cr : 0.0;                                          \
            APP = go ? APP - t * APQ : APP;                                               \
            AQQ = go ? AQQ + t * APQ : AQQ;                                               \
            APQ = go ? 0.0 : APQ;                                                         \
            const double ax = AX, ay = AY;                                                \
            AX = go ? c * ax - s * ay : ax;                                               \
            AY = go ? s * ax + c * ay : ay;                                               \
            UNROLL for (int r = 0; r < 3; ++r) {                                                 \
                const double vp = vl[3 * r + P], vq = vl[3 * r + Q];                      \
                vl[3 * r + P] = go ? c * vp - s * vq : vp;                                \
                vl[3 * r + Q] = go ? s * vp + c * vq : vq;                                \
            }                                                                             \
        }
        JACOBI_ROT(x00, x11, x01, x02, x12, 0, 1)
        JACOBI_ROT(x00, x22, x02, x01, x12, 0, 2)
        JACOBI_ROT(x11, x22, x12, x01, x02, 1, 2)
#undef JACOBI_ROT
        a00[l] = x00; a11[l] = x11; a22[l] = x22; a01[l] = x01; a02[l] = x02; a12[l] = x12;
        UNROLL for (int k = 0; k < 9; ++k) v[k][l] = vl[k];
    }
}
// U from F V by Gram-Schmidt; s; the rank-deficient lanes are redone with wp::svd3
double uo[9][LANES], sg[3][LANES];
int degenerate[LANES];
LANE_LOOP {
    double bm[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            bm[3 * i + j] = f[3 * i][l] * v[j][l] + f[3 * i + 1][l] * v[3 + j][l]
                + f[3 * i + 2][l] * v[6 + j][l];
    const double s0 = wp::sqrt(bm[0] * bm[0] + bm[3] * bm[3] + bm[6] * bm[6]);
    const double inv0 = 1.0 / (s0 > 1.0e-300 ? s0 : 1.0e-300);
    const double u00 = bm[0] * inv0, u10 = bm[3] * inv0, u20 = bm[6] * inv0;
    const double d = u00 * bm[1] + u10 * bm[4] + u20 * bm[7];
    const double c0 = bm[1] - d * u00, c1 = bm[4] - d * u10, c2 = bm[7] - d * u20;
    const double s1 = wp::sqrt(c0 * c0 + c1 * c1 + c2 * c2);
    degenerate[l] = !(s1 > 1.0e-9 * s0);
    const double u01 = c0 / s1, u11 = c1 / s1, u21 = c2 / s1;
    const double u02 = u10 * u21 - u20 * u11;
    const double u12 = u20 * u01 - u00 * u21;
    const double u22 = u00 * u11 - u10 * u01;
    uo[0][l] = u00; uo[1][l] = u01; uo[2][l] = u02;
    uo[3][l] = u10; uo[4][l] = u11; uo[5][l] = u12;
    uo[6][l] = u20; uo[7][l] = u21; uo[8][l] = u22;
    sg[0][l] = s0;
    sg[1][l] = s1;
    sg[2][l] = u02 * bm[2] + u12 * bm[5] + u22 * bm[8];
}
for (int l = 0; l < count; ++l) {
    if (!degenerate[l]) continue;
    wp::mat_t<3, 3, double> fm, um, vm;
    wp::vec_t<3, double> sv;
    UNROLL for (int k = 0; k < 9; ++k) fm.data[k / 3][k % 3] = f[k][l];
    wp::svd3(fm, um, sv, vm);
    UNROLL for (int k = 0; k < 9; ++k) {
        uo[k][l] = um.data[k / 3][k % 3];
        v[k][l] = vm.data[k / 3][k % 3];
    }
    UNROLL for (int k = 0; k < 3; ++k) sg[k][l] = sv.c[k];
}
// forces, and per corner the vectors the stiffness blocks are made of
double force[12][LANES], blk[90][LANES];
double rg[12][LANES], rg1[12][LANES], rg2[12][LANES], qg[36][LANES], qgw[36][LANES];
double lap[10][LANES];
LANE_LOOP {
    double ul[9], vl[9], r[9], fl[9], g[4][3];
    UNROLL for (int k = 0; k < 9; ++k) { ul[k] = uo[k][l]; vl[k] = v[k][l]; fl[k] = f[k][l]; }
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            r[3 * i + j] = ul[3 * i] * vl[3 * j] + ul[3 * i + 1] * vl[3 * j + 1]
                + ul[3 * i + 2] * vl[3 * j + 2];
    const double trf = r[0] * fl[0] + r[3] * fl[3] + r[6] * fl[6] + r[1] * fl[1] + r[4] * fl[4]
        + r[7] * fl[7] + r[2] * fl[2] + r[5] * fl[5] + r[8] * fl[8];
    double p[9];
    UNROLL for (int k = 0; k < 9; ++k) p[k] = 2.0 * m * (fl[k] - r[k]) + la * (trf - 3.0) * r[k];
    // damping stress: cd R (2 mu sym(R^T dF) + lam tr(R^T dF) I), dF = (dU - dU_prev) Dm^-1
    double dfm[9], rfd[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            dfm[3 * i + j] = dd[3 * i][l] * dmi[j][l] + dd[3 * i + 1][l] * dmi[3 + j][l]
                + dd[3 * i + 2][l] * dmi[6 + j][l];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            rfd[3 * i + j] = r[i] * dfm[j] + r[3 + i] * dfm[3 + j] + r[6 + i] * dfm[6 + j];
    const double trd = rfd[0] + rfd[4] + rfd[8];
    double inner[9];
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            inner[3 * i + j] = 2.0 * m * (0.5 * (rfd[3 * i + j] + rfd[3 * j + i]))
                + (i == j ? la * trd : 0.0);
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            p[3 * i + j] += cd * (r[3 * i] * inner[j] + r[3 * i + 1] * inner[3 + j]
                + r[3 * i + 2] * inner[6 + j]);
    const double vo = vol[l];
    // H = -vol P Dm^-T: corner k + 1's force is column k
    UNROLL for (int i = 0; i < 3; ++i) {
        double tot = 0.0;
        UNROLL for (int k = 0; k < 3; ++k) {
            const double h = -vo * (p[3 * i] * dmi[3 * k][l] + p[3 * i + 1] * dmi[3 * k + 1][l]
                + p[3 * i + 2] * dmi[3 * k + 2][l]);
            force[3 * (k + 1) + i][l] = h;
            tot += h;
        }
        force[i][l] = -tot;
    }
    // shape gradients: g_0 = -(sum of Dm^-1's rows), g_{k+1} = row k
    UNROLL for (int j = 0; j < 3; ++j) {
        g[1][j] = dmi[j][l];
        g[2][j] = dmi[3 + j][l];
        g[3][j] = dmi[6 + j][l];
        g[0][j] = -(dmi[j][l] + dmi[3 + j][l] + dmi[6 + j][l]);
    }
    // twist modes Q_t = (u_i v_j^T - u_j v_i^T) / sqrt 2 for (i, j) = (0,1), (0,2), (1,2)
    const double sq = 1.0 / wp::sqrt(2.0);
    const int pi[3] = {0, 0, 1}, pj[3] = {1, 2, 2};
    double q[3][9], wq[3];
    const double s0 = sg[0][l], s1 = sg[1][l], s2 = sg[2][l];
    const double trs = s0 + s1 + s2;
    const double ss[3] = {s0 + s1, s0 + s2, s1 + s2};
    UNROLL for (int t = 0; t < 3; ++t) {
        UNROLL for (int i = 0; i < 3; ++i)
            UNROLL for (int j = 0; j < 3; ++j)
                q[t][3 * i + j] = (ul[3 * i + pi[t]] * vl[3 * j + pj[t]]
                    - ul[3 * i + pj[t]] * vl[3 * j + pi[t]]) * sq;
        const double den = ss[t] > 1.0e-6 ? ss[t] : 1.0e-6;
        const double gam = (la * (trs - 3.0) - 2.0 * m) * 2.0 / den;
        wq[t] = gam > -2.0 * m ? gam : -2.0 * m;
    }
    // per corner: R g, Q_t g, and the same scaled by the rank-one terms' weights
    const double k1 = vo * (la + cd * la), k2 = vo * cd * m;
    const double kq[3] = {vo * wq[0], vo * wq[1], vo * wq[2]};
    const double lap_coeff = vo * (2.0 + cd) * m;
    UNROLL for (int a = 0; a < 4; ++a)
        UNROLL for (int i = 0; i < 3; ++i) {
            const double x = r[3 * i] * g[a][0] + r[3 * i + 1] * g[a][1] + r[3 * i + 2] * g[a][2];
            rg[3 * a + i][l] = x;
            rg1[3 * a + i][l] = k1 * x;
            rg2[3 * a + i][l] = k2 * x;
            UNROLL for (int t = 0; t < 3; ++t) {
                const double y = q[t][3 * i] * g[a][0] + q[t][3 * i + 1] * g[a][1]
                    + q[t][3 * i + 2] * g[a][2];
                qg[12 * t + 3 * a + i][l] = y;
                qgw[12 * t + 3 * a + i][l] = kq[t] * y;
            }
        }
    int pair = 0;
    UNROLL for (int a = 0; a < 4; ++a)
        UNROLL for (int c = 0; c <= a; ++c, ++pair)
            lap[pair][l] = lap_coeff * (g[a][0] * g[c][0] + g[a][1] * g[c][1] + g[a][2] * g[c][2]);
}
// the stiffness blocks K[a, c] (a >= c) of the ten corner pairs. Corner 0's shape gradient
// is minus the sum of the others', and every term is linear in each corner's vectors, so
// K[a, 0] = -sum_{c > 0} K[a, c] and K[0, 0] = -sum_{a > 0} K[a, 0]: only the six blocks
// of corners 1-3 are products (a separate loop: fewer live values, less spilling).
LANE_LOOP {
    double kk[4][4][9];  // kk[a][c] for a, c >= 1 (both triangles), then column 0
    UNROLL for (int a = 1; a < 4; ++a)
        UNROLL for (int c = 1; c <= a; ++c)
            UNROLL for (int i = 0; i < 3; ++i)
                UNROLL for (int j = 0; j < 3; ++j) {
                    const int ai = 3 * a + i, aj = 3 * a + j, ci = 3 * c + i, cj = 3 * c + j;
                    const double x = rg1[ai][l] * rg[cj][l] + rg[ci][l] * rg2[aj][l]
                        + qgw[ai][l] * qg[cj][l] + qgw[12 + ai][l] * qg[12 + cj][l]
                        + qgw[24 + ai][l] * qg[24 + cj][l];
                    kk[a][c][3 * i + j] = x;
                    kk[c][a][3 * j + i] = x;  // K[c, a] = K[a, c]^T
                }
    int pair = 0;
    UNROLL for (int a = 1; a < 4; ++a)
        UNROLL for (int c = 1; c <= a; ++c)
            UNROLL for (int i = 0; i < 3; ++i) {
                const int p = a * (a + 1) / 2 + c;
                kk[a][c][4 * i] += lap[p][l];
                if (c != a) kk[c][a][4 * i] += lap[p][l];
            }
    UNROLL for (int a = 1; a < 4; ++a)
        UNROLL for (int k = 0; k < 9; ++k)
            kk[a][0][k] = -(kk[a][1][k] + kk[a][2][k] + kk[a][3][k]);
    UNROLL for (int i = 0; i < 3; ++i)
        UNROLL for (int j = 0; j < 3; ++j)
            kk[0][0][3 * i + j] =
                -(kk[1][0][3 * j + i] + kk[2][0][3 * j + i] + kk[3][0][3 * j + i]);
    UNROLL for (int a = 0; a < 4; ++a)
        UNROLL for (int c = 0; c <= a; ++c, ++pair)
            UNROLL for (int k = 0; k < 9; ++k) blk[9 * pair + k][l] = kk[a][c][k];
}
// add the forces to the corners' vertices, flag inversions, add the lower band through the
// precomputed slots (element_band_slots: in corotated_element_system's order, each entry
// once per tet)
wp::vec_t<3, double>* out = vertex_force.data + (size_t)b * (size_t)num_vertices;
double* bnd = band.data + (size_t)b * (size_t)n * (size_t)(bw + 1);
// the finger's first thread clears its band and forces (a CPU launch runs its threads in
// order): they are then in cache for the additions that follow, and need no separate pass
if (e0 == 0) {
    memset(bnd, 0, sizeof(double) * (size_t)n * (size_t)(bw + 1));
    memset(out, 0, sizeof(wp::vec_t<3, double>) * (size_t)num_vertices);
}
for (int l = 0; l < count; ++l) {
    const int e = e0 + l;
    const int* t = tt + 4 * e;
    for (int k = 0; k < 4; ++k)
        out[t[k]] +=
            wp::vec_t<3, double>(force[3 * k][l], force[3 * k + 1][l], force[3 * k + 2][l]);
    if (flip[l]) inverted.data[b] = 1;
    const int* dst = slots.data + 90 * e;
    for (int k = 0; k < 90; ++k)
        if (dst[k] >= 0) bnd[dst[k]] += blk[k][l];
}
#undef LANE_LOOP
#undef UNROLL
#undef LANES
