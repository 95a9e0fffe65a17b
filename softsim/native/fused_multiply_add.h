// The first line of a C++ kernel body whose multiplications and additions may fuse into
// multiply-adds (one rounding instead of two: SimConfig.fused_multiply_add; Warp compiles
// CPU code without contraction, CUDA code with it).
#pragma clang fp contract(fast)
