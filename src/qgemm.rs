//! Int8 matrix products for inference: weights quantised per output channel,
//! activations per row, both symmetric, accumulated exactly in `i32`.
//!
//! `y[i, j] = (sum_k qa[i, k] qw[k, j]) * sa[i] * sw[j] + b[j]` with
//! `qa = round(a / sa)`, `sa[i] = max_k |a[i, k]| / 127` (and the same per
//! column of `W`). The weights are packed once ([`Int8Linear::new`]) into the
//! tile layout of Intel AMX (`TDPBSSD`: blocks of 64 inputs x 16 outputs,
//! four consecutive inputs of one output next to each other). On a CPU with
//! AMX the product runs on the tile unit; elsewhere AVX-512 VNNI or a portable
//! loop computes the same integers, so every path gives bit-identical results.

use std::sync::OnceLock;

/// Inputs per tile row block (bytes of one tile row).
pub const K_BLOCK: usize = 64;
/// Outputs per tile (i32 columns of one tile row).
pub const N_BLOCK: usize = 16;
/// Rows per tile.
pub const M_BLOCK: usize = 16;
const TILE_BYTES: usize = K_BLOCK * N_BLOCK;

fn round_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

/// `x` (f32) quantised with `1 / scale`: clamped to `-127..=127`, rounded to nearest even
/// by adding 1.5 * 2^23 (the float's last bits are then the integer), branch-free so that
/// loops of it vectorise (a NaN gives some value in range, never undefined behaviour).
#[inline(always)]
fn quantise(x: f32, inv_scale: f32) -> i8 {
    const MAGIC: f32 = 12_582_912.0;
    let r = (x * inv_scale).clamp(-127.0, 127.0) + MAGIC;
    (r.to_bits() as i32 - MAGIC.to_bits() as i32) as i8
}

/// `max |x|` (0 for an empty slice; NaNs are skipped), as 16 independent lanes so it vectorises.
#[inline(always)]
pub fn abs_max(x: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let chunks = x.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for (m, v) in lanes.iter_mut().zip(c) {
            let a = v.abs();
            *m = if a > *m { a } else { *m };
        }
    }
    let mut r = 0.0f32;
    for v in rest.iter().chain(&lanes) {
        let a = v.abs();
        r = if a > r { a } else { r };
    }
    r
}

/// A linear layer `x W + b` with `W` int8 per output channel, packed for [`gemm`].
#[derive(Clone, Debug)]
pub struct Int8Linear {
    /// Inputs and outputs.
    pub k: usize,
    pub n: usize,
    /// `k` rounded up to [`K_BLOCK`], `n` to [`N_BLOCK`].
    pub kp: usize,
    pub np: usize,
    /// Tiles `[np / 16][kp / 64]` of 16 rows x 64 bytes: row `r` of tile `(nb, kb)`
    /// holds inputs `kb 64 + 4 r .. + 4` of outputs `nb 16 .. + 16`, output-major.
    packed: Vec<i8>,
    /// Per output: the dequantisation scale and the bias (zero when there is none), `[np]`.
    pub scale: Vec<f32>,
    pub bias: Vec<f32>,
    /// Per output: 128 times the sum of its quantised weights, `[np]` (the VNNI path
    /// multiplies unsigned activations, shifted by 128, and takes this back off).
    colsum128: Vec<i32>,
}

impl Int8Linear {
    /// Quantise and pack `weight` (`[k, n]` row-major) with an optional `bias` `[n]`.
    pub fn new(weight: &[f32], bias: Option<&[f32]>, k: usize, n: usize) -> Self {
        assert_eq!(weight.len(), k * n, "weight must be [k, n]");
        if let Some(b) = bias {
            assert_eq!(b.len(), n, "bias must be [n]");
        }
        let (kp, np) = (round_up(k.max(1), K_BLOCK), round_up(n.max(1), N_BLOCK));
        let mut scale = vec![1.0f32; np];
        for (j, s) in scale.iter_mut().enumerate().take(n) {
            let amax = (0..k)
                .map(|i| weight[i * n + j].abs())
                .fold(0.0f32, f32::max);
            *s = if amax > 0.0 { amax / 127.0 } else { 1.0 };
        }
        let kblocks = kp / K_BLOCK;
        let mut packed = vec![0i8; kp * np];
        for i in 0..k {
            let (kb, r, q) = (i / K_BLOCK, (i % K_BLOCK) / 4, i % 4);
            for j in 0..n {
                let (nb, c) = (j / N_BLOCK, j % N_BLOCK);
                let at = (nb * kblocks + kb) * TILE_BYTES + r * K_BLOCK + c * 4 + q;
                packed[at] = quantise(weight[i * n + j], 1.0 / scale[j]);
            }
        }
        let mut b = vec![0.0f32; np];
        if let Some(src) = bias {
            b[..n].copy_from_slice(src);
        }
        let mut lin = Int8Linear {
            k,
            n,
            kp,
            np,
            packed,
            scale,
            bias: b,
            colsum128: vec![0; np],
        };
        for j in 0..n {
            lin.colsum128[j] = 128 * (0..k).map(|i| lin.weight_q(i, j) as i32).sum::<i32>();
        }
        lin
    }

    /// The quantised weight `W[i, j]` as stored (for tests and references).
    pub fn weight_q(&self, i: usize, j: usize) -> i8 {
        let kblocks = self.kp / K_BLOCK;
        let (kb, r, q) = (i / K_BLOCK, (i % K_BLOCK) / 4, i % 4);
        let (nb, c) = (j / N_BLOCK, j % N_BLOCK);
        self.packed[(nb * kblocks + kb) * TILE_BYTES + r * K_BLOCK + c * 4 + q]
    }
}

/// Rows of activations quantised for [`gemm`]: `[mp, kp]` int8 (zero padded) and a scale per
/// row (`data` may be longer than `mp * kp`: a buffer reused across shapes).
#[derive(Clone, Debug, Default)]
pub struct QuantRows {
    pub rows: usize,
    pub mp: usize,
    pub kp: usize,
    pub data: Vec<i8>,
    pub scale: Vec<f32>,
}

impl QuantRows {
    /// Quantise `rows` rows of `k` values, row `i` at `x[i * stride ..][..k]`, per row.
    /// Reuses this buffer's memory; pads to whole tiles with zeros.
    #[inline(always)]
    pub fn fill(&mut self, x: &[f32], rows: usize, k: usize, stride: usize) {
        let (mp, kp) = (round_up(rows.max(1), M_BLOCK), round_up(k.max(1), K_BLOCK));
        self.rows = rows;
        self.mp = mp;
        self.kp = kp;
        // every byte is written below (no clearing pass): rows, their padding, padding rows
        if self.data.len() < mp * kp {
            self.data.resize(mp * kp, 0);
        }
        self.scale.clear();
        self.scale.resize(mp, 1.0);
        for i in 0..rows {
            let row = &x[i * stride..i * stride + k];
            let amax = abs_max(row);
            let s = if amax > 0.0 { amax / 127.0 } else { 1.0 };
            self.scale[i] = s;
            let inv = 1.0 / s;
            let dst = &mut self.data[i * kp..(i + 1) * kp];
            for (d, &v) in dst[..k].iter_mut().zip(row) {
                *d = quantise(v, inv);
            }
            dst[k..].fill(0);
        }
        self.data[rows * kp..mp * kp].fill(0);
    }
}

/// Where the int8 products run, fastest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum GemmPath {
    Amx,
    Vnni,
    Portable,
}

impl GemmPath {
    /// "amx", "avx512-vnni" or "portable".
    pub fn name(self) -> &'static str {
        match self {
            GemmPath::Amx => "amx",
            GemmPath::Vnni => "avx512-vnni",
            GemmPath::Portable => "portable",
        }
    }
}

/// The path [`gemm`] takes in this process, chosen once: the fastest the CPU has (AMX
/// needs the kernel's permission for the tile registers, requested here), or a slower
/// one named by the environment variable `SMGRAPH_INT8_PATH` (`avx512-vnni`,
/// `portable`; it cannot select a path the CPU lacks, and other values are ignored).
pub fn gemm_path() -> GemmPath {
    static PATH: OnceLock<GemmPath> = OnceLock::new();
    *PATH.get_or_init(|| {
        let best = if amx::request() {
            GemmPath::Amx
        } else if vnni_available() {
            GemmPath::Vnni
        } else {
            GemmPath::Portable
        };
        let asked = std::env::var("SMGRAPH_INT8_PATH").ok();
        let asked = [GemmPath::Amx, GemmPath::Vnni, GemmPath::Portable]
            .into_iter()
            .find(|p| asked.as_deref() == Some(p.name()));
        asked.map_or(best, |p| p.max(best))
    })
}

/// `c[i, j] = sum_k a[i, k] W[k, j]` for output blocks `nb0..nb1` (columns
/// `16 nb0 .. 16 nb1`) of `w`; `c` is `[a.mp, w.np]` row-major (other columns untouched).
/// On the [`gemm_path`]; the same integers on each.
pub fn gemm(a: &QuantRows, w: &Int8Linear, nb0: usize, nb1: usize, c: &mut [i32]) {
    assert_eq!(a.kp, w.kp, "activations and weights disagree on the inputs");
    assert!(
        nb1 <= w.np / N_BLOCK && nb0 <= nb1,
        "output blocks out of range"
    );
    assert!(c.len() >= a.mp * w.np, "c must be [mp, np]");
    match gemm_path() {
        // SAFETY: the CPU has AMX-INT8 and the permission was granted; the shapes were checked.
        GemmPath::Amx => unsafe { amx::gemm(a, w, nb0, nb1, c) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX-512 VNNI; the shapes were checked.
        GemmPath::Vnni => unsafe { vnni::gemm(a, w, nb0, nb1, c) },
        _ => gemm_portable(a, w, nb0, nb1, c),
    }
}

/// Whether the CPU has AVX-512 VNNI (the path [`gemm`] takes where AMX is missing).
pub fn vnni_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The portable [`gemm`] (also the reference the AMX path is tested against).
pub fn gemm_portable(a: &QuantRows, w: &Int8Linear, nb0: usize, nb1: usize, c: &mut [i32]) {
    let kblocks = w.kp / K_BLOCK;
    for i in 0..a.rows {
        let arow = &a.data[i * a.kp..(i + 1) * a.kp];
        for nb in nb0..nb1 {
            let mut acc = [0i32; N_BLOCK];
            for kb in 0..kblocks {
                let tile = &w.packed[(nb * kblocks + kb) * TILE_BYTES..][..TILE_BYTES];
                let ablk = &arow[kb * K_BLOCK..(kb + 1) * K_BLOCK];
                for r in 0..K_BLOCK / 4 {
                    let av = &ablk[4 * r..4 * r + 4];
                    let trow = &tile[r * K_BLOCK..(r + 1) * K_BLOCK];
                    for (col, wv) in acc.iter_mut().zip(trow.chunks_exact(4)) {
                        *col += av[0] as i32 * wv[0] as i32
                            + av[1] as i32 * wv[1] as i32
                            + av[2] as i32 * wv[2] as i32
                            + av[3] as i32 * wv[3] as i32;
                    }
                }
            }
            c[i * w.np + nb * N_BLOCK..][..N_BLOCK].copy_from_slice(&acc);
        }
    }
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
mod amx {
    use super::{Int8Linear, QuantRows, K_BLOCK, M_BLOCK, N_BLOCK, TILE_BYTES};
    use std::arch::asm;
    use std::arch::x86_64::__cpuid_count;

    /// CPUID says AMX-TILE and AMX-INT8, and Linux grants the tile data state
    /// (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`).
    pub fn request() -> bool {
        // SAFETY: CPUID leaf 7 exists on every x86_64 CPU this runs on (safe to call from 1.87).
        #[allow(unused_unsafe)]
        let leaf = unsafe { __cpuid_count(7, 0) };
        if (leaf.edx >> 24) & 1 == 0 || (leaf.edx >> 25) & 1 == 0 {
            return false;
        }
        const SYS_ARCH_PRCTL: i64 = 158;
        const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
        const XFEATURE_XTILEDATA: i64 = 18;
        let ret: i64;
        // SAFETY: a plain system call; it only changes this process's permitted state.
        unsafe {
            asm!("syscall",
                inlateout("rax") SYS_ARCH_PRCTL => ret,
                in("rdi") ARCH_REQ_XCOMP_PERM, in("rsi") XFEATURE_XTILEDATA,
                lateout("rcx") _, lateout("r11") _, options(nostack));
        }
        ret == 0
    }

    /// Palette 1, every tile 16 rows x 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig([u8; 64]);

    const CONFIG: TileConfig = {
        let mut c = [0u8; 64];
        c[0] = 1;
        let mut t = 0;
        while t < 8 {
            c[16 + 2 * t] = 64;
            c[48 + t] = 16;
            t += 1;
        }
        TileConfig(c)
    };

    /// Tiles: tmm0-3 accumulate four output blocks, tmm4 holds the activations'
    /// block, tmm5-7 the weights' (the fourth block reuses tmm5).
    ///
    /// # Safety
    /// AMX must be available ([`request`]) and the shapes checked by the caller.
    pub unsafe fn gemm(a: &QuantRows, w: &Int8Linear, nb0: usize, nb1: usize, c: &mut [i32]) {
        let kblocks = w.kp / K_BLOCK;
        let a_stride = a.kp;
        let c_stride = w.np * 4;
        let wp = w.packed.as_ptr();
        asm!("ldtilecfg [{}]", in(reg) CONFIG.0.as_ptr(), options(nostack));
        for mb in 0..a.mp / M_BLOCK {
            let ap = a.data.as_ptr().add(mb * M_BLOCK * a_stride);
            let cp = (c.as_mut_ptr() as *mut u8).add(mb * M_BLOCK * c_stride);
            let mut nb = nb0;
            while nb + 4 <= nb1 {
                asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    options(nostack)
                );
                for kb in 0..kblocks {
                    let at = ap.add(kb * K_BLOCK);
                    let w0 = wp.add((nb * kblocks + kb) * TILE_BYTES);
                    let step = kblocks * TILE_BYTES;
                    asm!(
                        "tileloadd tmm4, [{a} + {sa} * 1]",
                        "tileloadd tmm5, [{w0} + {sw} * 1]",
                        "tdpbssd tmm0, tmm4, tmm5",
                        "tileloadd tmm6, [{w1} + {sw} * 1]",
                        "tdpbssd tmm1, tmm4, tmm6",
                        "tileloadd tmm7, [{w2} + {sw} * 1]",
                        "tdpbssd tmm2, tmm4, tmm7",
                        "tileloadd tmm5, [{w3} + {sw} * 1]",
                        "tdpbssd tmm3, tmm4, tmm5",
                        a = in(reg) at, sa = in(reg) a_stride,
                        w0 = in(reg) w0, w1 = in(reg) w0.add(step),
                        w2 = in(reg) w0.add(2 * step), w3 = in(reg) w0.add(3 * step),
                        sw = in(reg) K_BLOCK, options(nostack));
                }
                let c0 = cp.add(nb * N_BLOCK * 4);
                asm!(
                    "tilestored [{c0} + {s} * 1], tmm0",
                    "tilestored [{c1} + {s} * 1], tmm1",
                    "tilestored [{c2} + {s} * 1], tmm2",
                    "tilestored [{c3} + {s} * 1], tmm3",
                    c0 = in(reg) c0, c1 = in(reg) c0.add(64), c2 = in(reg) c0.add(128),
                    c3 = in(reg) c0.add(192), s = in(reg) c_stride, options(nostack));
                nb += 4;
            }
            while nb < nb1 {
                asm!("tilezero tmm0", options(nostack));
                for kb in 0..kblocks {
                    asm!(
                        "tileloadd tmm4, [{a} + {sa} * 1]",
                        "tileloadd tmm5, [{w0} + {sw} * 1]",
                        "tdpbssd tmm0, tmm4, tmm5",
                        a = in(reg) ap.add(kb * K_BLOCK), sa = in(reg) a_stride,
                        w0 = in(reg) wp.add((nb * kblocks + kb) * TILE_BYTES),
                        sw = in(reg) K_BLOCK, options(nostack));
                }
                asm!("tilestored [{c} + {s} * 1], tmm0",
                    c = in(reg) cp.add(nb * N_BLOCK * 4), s = in(reg) c_stride, options(nostack));
                nb += 1;
            }
        }
        asm!("tilerelease", options(nostack));
    }
}

/// AVX-512 VNNI: twelve rows x two output blocks of `i32` accumulators in registers; per
/// four inputs one broadcast of each row's (shifted, unsigned) activations and one
/// `VPDPBUSD` per row and block against a 64-byte row of the packed tile.
#[cfg(target_arch = "x86_64")]
pub mod vnni {
    use super::{Int8Linear, QuantRows, K_BLOCK, N_BLOCK, TILE_BYTES};
    use std::arch::x86_64::*;

    const ROWS: usize = 12;

    /// # Safety
    /// The CPU must have AVX-512 F, BW and VNNI ([`super::vnni_available`]); shapes checked.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn gemm(a: &QuantRows, w: &Int8Linear, nb0: usize, nb1: usize, c: &mut [i32]) {
        if a.rows == 0 || nb0 == nb1 {
            return;
        }
        let kblocks = w.kp / K_BLOCK;
        let kp = a.kp;
        // unsigned activations a + 128 (the sign bit flipped), taken back off through colsum128
        let au: Vec<u8> = a.data[..a.rows * kp]
            .iter()
            .map(|&v| (v as u8) ^ 0x80)
            .collect();
        let wp = w.packed.as_ptr();
        for i0 in (0..a.rows).step_by(ROWS) {
            // rows past the last repeat it (their results are not stored)
            let rows: [*const u8; ROWS] =
                std::array::from_fn(|i| au.as_ptr().add((i0 + i).min(a.rows - 1) * kp));
            let mut nb = nb0;
            while nb < nb1 {
                let pair = nb + 1 < nb1;
                let nb2 = if pair { nb + 1 } else { nb };
                let mut acc = [[_mm512_setzero_si512(); 2]; ROWS];
                for kb in 0..kblocks {
                    let t0 = wp.add((nb * kblocks + kb) * TILE_BYTES);
                    let t1 = wp.add((nb2 * kblocks + kb) * TILE_BYTES);
                    for r in 0..K_BLOCK / 4 {
                        let w0 = _mm512_loadu_si512(t0.add(r * K_BLOCK) as *const _);
                        let w1 = _mm512_loadu_si512(t1.add(r * K_BLOCK) as *const _);
                        for (i, row) in rows.iter().enumerate() {
                            let x = (row.add(kb * K_BLOCK + 4 * r) as *const i32).read_unaligned();
                            let b = _mm512_set1_epi32(x);
                            acc[i][0] = _mm512_dpbusd_epi32(acc[i][0], b, w0);
                            acc[i][1] = _mm512_dpbusd_epi32(acc[i][1], b, w1);
                        }
                    }
                }
                for (i, blocks) in acc.iter().enumerate().take((a.rows - i0).min(ROWS)) {
                    for (j, &v) in blocks.iter().enumerate().take(if pair { 2 } else { 1 }) {
                        let col = (nb + j) * N_BLOCK;
                        let corr = _mm512_loadu_si512(w.colsum128.as_ptr().add(col) as *const _);
                        let dst = c.as_mut_ptr().add((i0 + i) * w.np + col);
                        _mm512_storeu_si512(dst as *mut _, _mm512_sub_epi32(v, corr));
                    }
                }
                nb += 2;
            }
        }
    }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
mod amx {
    use super::{Int8Linear, QuantRows};

    pub fn request() -> bool {
        false
    }

    pub unsafe fn gemm(a: &QuantRows, w: &Int8Linear, nb0: usize, nb1: usize, c: &mut [i32]) {
        super::gemm_portable(a, w, nb0, nb1, c)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Uniform values in [-1, 1) from a 64-bit LCG (the tests' reproducible inputs).
    pub(crate) fn lcg(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    fn naive(a: &QuantRows, w: &Int8Linear, i: usize, j: usize) -> i32 {
        (0..w.k)
            .map(|p| a.data[i * a.kp + p] as i32 * w.weight_q(p, j) as i32)
            .sum()
    }

    #[test]
    fn quantisation_is_per_row_and_per_column() {
        let w = Int8Linear::new(&[1.0, -0.5, 0.25, 2.0], Some(&[3.0, 4.0]), 2, 2);
        assert_eq!((w.weight_q(0, 0), w.weight_q(1, 0)), (127, 32)); // 0.25 / (1 / 127) = 31.75
        assert_eq!((w.weight_q(0, 1), w.weight_q(1, 1)), (-32, 127));
        assert_eq!(&w.bias[..2], &[3.0, 4.0]);
        let mut q = QuantRows::default();
        q.fill(&[0.0, 0.0, -2.0, 1.0], 2, 2, 2);
        assert_eq!((q.scale[0], q.data[0]), (1.0, 0));
        assert_eq!((q.data[q.kp], q.data[q.kp + 1]), (-127, 64)); // 63.5 rounds to even
        let inv = 1.0;
        let got: Vec<i8> = [
            -200.0,
            -127.5,
            -2.5,
            -0.5,
            0.49,
            1.5,
            126.6,
            1e9,
            f32::INFINITY,
        ]
        .iter()
        .map(|&x| quantise(x, inv))
        .collect();
        assert_eq!(got, [-127, -127, -2, 0, 0, 2, 127, 127, 127]);
        assert_eq!(abs_max(&[]), 0.0);
        let long: Vec<f32> = (0..37).map(|i| (i as f32 - 20.0) * 0.5).collect();
        assert_eq!(abs_max(&long), 10.0);
        assert_eq!(abs_max(&[f32::NAN, -3.0]), 3.0);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn both_paths_equal_the_naive_product(
            m in 1usize..40, k in 1usize..150, n in 1usize..90, seed in any::<u64>()
        ) {
            let mut s = seed;
            let wf: Vec<f32> = (0..k * n).map(|_| lcg(&mut s)).collect();
            let xf: Vec<f32> = (0..m * k).map(|_| lcg(&mut s) * 3.0).collect();
            let w = Int8Linear::new(&wf, None, k, n);
            let mut a = QuantRows::default();
            a.fill(&xf, m, k, k);
            let nbs = w.np / N_BLOCK;
            let mut c = vec![0i32; a.mp * w.np];
            gemm_portable(&a, &w, 0, nbs, &mut c);
            for i in 0..m {
                for j in 0..n {
                    prop_assert_eq!(c[i * w.np + j], naive(&a, &w, i, j));
                }
            }
            let mut c2 = vec![7i32; a.mp * w.np];
            gemm(&a, &w, 0, nbs, &mut c2);
            for i in 0..m {
                prop_assert_eq!(&c2[i * w.np..(i + 1) * w.np], &c[i * w.np..(i + 1) * w.np]);
            }
            #[cfg(target_arch = "x86_64")]
            if vnni_available() {
                let mut c3 = vec![7i32; a.mp * w.np];
                // SAFETY: checked just above.
                unsafe { vnni::gemm(&a, &w, 0, nbs, &mut c3) };
                for i in 0..m {
                    prop_assert_eq!(&c3[i * w.np..(i + 1) * w.np], &c[i * w.np..(i + 1) * w.np]);
                }
            }
        }
    }

    #[test]
    fn a_block_range_leaves_the_other_columns() {
        let (m, k, n) = (5, 70, 100);
        let mut s = 3;
        let wf: Vec<f32> = (0..k * n).map(|_| lcg(&mut s)).collect();
        let xf: Vec<f32> = (0..m * k).map(|_| lcg(&mut s)).collect();
        let w = Int8Linear::new(&wf, None, k, n);
        let mut a = QuantRows::default();
        a.fill(&xf, m, k, k);
        let mut c = vec![-1i32; a.mp * w.np];
        // columns 16..112 of 0..112: four blocks on AMX's four-wide path, two on its single one
        gemm(&a, &w, 1, 7, &mut c);
        for (j, &v) in c[..w.np].iter().enumerate() {
            let want = if j >= 16 { naive(&a, &w, 0, j) } else { -1 };
            assert_eq!(v, want, "column {j}");
        }
    }
}
