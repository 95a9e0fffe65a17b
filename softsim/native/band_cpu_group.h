// The start of the CPU band factor and solve (band_cholesky_cpu.h, band_solve_cpu.h;
// softsim.banded prepends it to both): group g's fingers and by_width(body), which runs
// body(V{}) with V the narrowest vector of 2, 4 or 8 doubles that holds them
// (tests/reference_kernels.py: lane_width), so the factor and the solve of a group agree on
// its layout. In scope: n, bw, row_start, fingers, count and g (the group).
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
