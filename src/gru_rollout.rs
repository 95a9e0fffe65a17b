//! The eval-mode rollout of the NRI's GRU decoder in one native call, its
//! products in int8 ([`crate::qgemm`]: AMX where the CPU has it).
//!
//! Every step of `total = burn_in - 1 + steps`, for `BN` nodes (`B` graphs of
//! `n` nodes) with hidden size `H`, `t` message-carrying edge types and `M`
//! message edges sorted by type:
//!
//! ```text
//! messages   a_m   = tanh(F[send_m, k H..] + F[recv_m, (t + k) H..])    (type k of edge m)
//!            agg_r = sum_{m -> r} tanh(a_m W2_k + b2_k)                 (step 0: agg0)
//! gates      g     = agg Wg;  gi = gi_act[s, b] + [x, x - x_prev] W_state
//!            r, z  = sigmoid(g[:2H] + gi[:2H]);  c = tanh(gi[2H:] + r * g[2H:])
//!            h     = c + z (h - c)
//! products   F     = h [W1 | Wo1] + b_cat    ([BN, (2t + 1) H]; the last step: h Wo1 + bo1)
//! output     pred  = relu(relu(F[2tH..]) Wfc2 + b) Wfc3 + bfc3 + x      (steps s >= burn_in - 1)
//! ```
//!
//! `x` is the given frame during the burn-in and the previous prediction after
//! it. This is `smgraph.models.nri_inference.RolloutDecoder.loop` with every
//! product but the two small ones (`W_state`, `Wfc3`, float32) in int8; the
//! element-wise functions are rational and polynomial approximations good to a few ulp.

use rayon::prelude::*;

use crate::error::{check_len, PipelineError};
use crate::qgemm::{gemm, Int8Linear, QuantRows, N_BLOCK};

/// The decoder's weights, quantised and packed once.
#[derive(Clone, Debug)]
pub struct GruRollout {
    /// Hidden size `H`, message-carrying edge types `t`, position dimensions `D`.
    pub hid: usize,
    pub types: usize,
    pub dims: usize,
    /// Whether the state input is `[x, x - x_prev]` (else `x`).
    pub velocity: bool,
    /// `[W1 | Wo1]`; its blocks from column `2 t H` on are the output layer alone.
    fused: Int8Linear,
    second: Vec<Int8Linear>,
    gates: Int8Linear,
    fc2: Int8Linear,
    fc3_w: Vec<f32>,
    fc3_b: Vec<f32>,
    w_state: Vec<f32>,
}

/// Float32 weights of the decoder, row-major `[inputs, outputs]`, as the model holds them.
pub struct GruWeights<'a> {
    /// `[W1 | Wo1]` `[H, (2t + 1) H]` and its bias `[(2t + 1) H]` (the message layer's
    /// first bias on the sender half, zeros on the receiver half, then the output's).
    pub fused_w: &'a [f32],
    pub fused_b: &'a [f32],
    /// The message layers' second products `[t, H, H]`, biases `[t, H]`.
    pub second_w: &'a [f32],
    pub second_b: &'a [f32],
    /// Hidden-state gates `[H, 3H]` (no bias).
    pub gates_w: &'a [f32],
    /// Output MLP: `[H, H]` + `[H]` (relu), then `[H, D]` + `[D]`.
    pub fc2_w: &'a [f32],
    pub fc2_b: &'a [f32],
    pub fc3_w: &'a [f32],
    pub fc3_b: &'a [f32],
    /// State part of the input gates `[S, 3H]`, `S = D` or `2 D` with velocities.
    pub w_state: &'a [f32],
}

/// The message edges, sorted by type: type `k` is `starts[k]..starts[k + 1]`.
pub struct RolloutEdges<'a> {
    pub send: &'a [u32],
    pub recv: &'a [u32],
    pub starts: &'a [usize],
}

/// What one call of [`GruRollout::run`] reads, for `BN = B n` node rows.
pub struct RolloutInput<'a> {
    /// The given frames `[burn_in, BN, D]`.
    pub frames: &'a [f32],
    pub burn_in: usize,
    /// Node rows `BN` and nodes per graph `n`.
    pub bn: usize,
    pub nodes: usize,
    /// The action part of the input gates, with their bias: `[total, B, 3H]`,
    /// `total = burn_in - 1 + steps`.
    pub gi_act: &'a [f32],
    /// The messages of the zero state at the receivers `[BN, H]`.
    pub agg0: &'a [f32],
    pub edges: RolloutEdges<'a>,
    /// Predicted frames.
    pub steps: usize,
}

impl GruRollout {
    /// Quantise and pack the weights of a decoder with hidden size `hid`, `types`
    /// message-carrying edge types and `dims`-dimensional positions.
    pub fn new(
        w: &GruWeights<'_>,
        hid: usize,
        types: usize,
        dims: usize,
        velocity: bool,
    ) -> Result<Self, PipelineError> {
        if hid == 0 || dims == 0 {
            return Err(PipelineError::Shape {
                name: "hid, dims",
                detail: format!("must be positive, got hid={hid}, dims={dims}"),
            });
        }
        let (h, t) = (hid, types);
        let fw = (2 * t + 1) * h;
        let s_dim = if velocity { 2 * dims } else { dims };
        check_len("fused_w", w.fused_w.len(), &[h, fw])?;
        check_len("fused_b", w.fused_b.len(), &[fw])?;
        check_len("second_w", w.second_w.len(), &[t, h, h])?;
        check_len("second_b", w.second_b.len(), &[t, h])?;
        check_len("gates_w", w.gates_w.len(), &[h, 3 * h])?;
        check_len("fc2_w", w.fc2_w.len(), &[h, h])?;
        check_len("fc2_b", w.fc2_b.len(), &[h])?;
        check_len("fc3_w", w.fc3_w.len(), &[h, dims])?;
        check_len("fc3_b", w.fc3_b.len(), &[dims])?;
        check_len("w_state", w.w_state.len(), &[s_dim, 3 * h])?;
        Ok(GruRollout {
            hid,
            types,
            dims,
            velocity,
            fused: Int8Linear::new(w.fused_w, Some(w.fused_b), h, fw),
            second: (0..t)
                .map(|k| {
                    Int8Linear::new(
                        &w.second_w[k * h * h..(k + 1) * h * h],
                        Some(&w.second_b[k * h..(k + 1) * h]),
                        h,
                        h,
                    )
                })
                .collect(),
            gates: Int8Linear::new(w.gates_w, None, h, 3 * h),
            fc2: Int8Linear::new(w.fc2_w, Some(w.fc2_b), h, h),
            fc3_w: w.fc3_w.to_vec(),
            fc3_b: w.fc3_b.to_vec(),
            w_state: w.w_state.to_vec(),
        })
    }

    /// The state input's width `S` (`D`, or `2 D` with velocities).
    pub fn state_dim(&self) -> usize {
        if self.velocity {
            2 * self.dims
        } else {
            self.dims
        }
    }

    fn check(&self, inp: &RolloutInput<'_>) -> Result<(), PipelineError> {
        let (h, d) = (self.hid, self.dims);
        let RolloutInput {
            frames,
            burn_in,
            bn,
            nodes,
            gi_act,
            agg0,
            ref edges,
            steps,
        } = *inp;
        if burn_in == 0 || steps == 0 || nodes == 0 || !bn.is_multiple_of(nodes) {
            return Err(PipelineError::Shape {
                name: "burn_in, steps, nodes",
                detail: format!(
                    "need burn_in >= 1, steps >= 1 and nodes dividing {bn} node rows, \
                     got burn_in={burn_in}, steps={steps}, nodes={nodes}"
                ),
            });
        }
        let total = burn_in - 1 + steps;
        check_len("frames", frames.len(), &[burn_in, bn, d])?;
        check_len("gi_act", gi_act.len(), &[total, bn / nodes, 3 * h])?;
        check_len("agg0", agg0.len(), &[bn, h])?;
        let m = edges.send.len();
        check_len("recv", edges.recv.len(), &[m])?;
        let st = edges.starts;
        if st.len() != self.types + 1
            || st[0] != 0
            || st[self.types] != m
            || st.windows(2).any(|p| p[0] > p[1])
        {
            return Err(PipelineError::Shape {
                name: "starts",
                detail: format!(
                    "must be {} non-decreasing offsets from 0 to the {m} edges, got {st:?}",
                    self.types + 1
                ),
            });
        }
        for (name, idx) in [("send", edges.send), ("recv", edges.recv)] {
            if let Some((item, &v)) = idx.iter().enumerate().find(|(_, &v)| v as usize >= bn) {
                return Err(PipelineError::IndexOutOfRange {
                    name,
                    item,
                    index: v as usize,
                    bound: bn,
                });
            }
        }
        Ok(())
    }

    /// Run the rollout -> predictions `[BN, steps, D]`; every input is checked first.
    pub fn run(&self, inp: &RolloutInput<'_>) -> Result<Vec<f32>, PipelineError> {
        self.check(inp)?;
        Ok(self.run_checked(inp))
    }

    /// [`GruRollout::run`] with the graphs split into `threads` contiguous groups rolled
    /// out in parallel on rayon's pool: the same predictions bit for bit (graphs are
    /// independent, and every product is per row), about `threads` times the throughput
    /// for batches of rollouts.
    pub fn run_parallel(
        &self,
        inp: &RolloutInput<'_>,
        threads: usize,
    ) -> Result<Vec<f32>, PipelineError> {
        self.check(inp)?;
        let batch = inp.bn / inp.nodes;
        let parts = threads.clamp(1, batch);
        if parts == 1 {
            return Ok(self.run_checked(inp));
        }
        let (n, d, g3) = (inp.nodes, self.dims, 3 * self.hid);
        let e = &inp.edges;
        for k in 0..self.types {
            let (lo, hi) = (e.starts[k], e.starts[k + 1]);
            let graph = |m: usize| e.send[m] as usize / n;
            if let Some(m) = (lo..hi).find(|&m| {
                e.recv[m] as usize / n != graph(m) || (m > lo && graph(m) < graph(m - 1))
            }) {
                return Err(PipelineError::Shape {
                    name: "send, recv",
                    detail: format!(
                        "edge {m} ({} -> {}) breaks the split by graph: each edge must join \
                         two nodes of one graph, and within a type the edges must be in \
                         graph order",
                        e.send[m], e.recv[m]
                    ),
                });
            }
        }
        let bounds: Vec<(usize, usize)> = (0..parts)
            .map(|p| (p * batch / parts, (p + 1) * batch / parts))
            .collect();
        let results: Vec<Vec<f32>> = bounds
            .par_iter()
            .map(|&(g0, g1)| {
                let (r0, r1) = (g0 * n, g1 * n);
                let frames: Vec<f32> = (0..inp.burn_in)
                    .flat_map(|s| inp.frames[(s * inp.bn + r0) * d..(s * inp.bn + r1) * d].iter())
                    .copied()
                    .collect();
                let total = inp.burn_in - 1 + inp.steps;
                let gi_act: Vec<f32> = (0..total)
                    .flat_map(|s| inp.gi_act[(s * batch + g0) * g3..(s * batch + g1) * g3].iter())
                    .copied()
                    .collect();
                // within a type the edges are in graph order: each group's are a sub-range
                let (mut send, mut recv, mut starts) = (Vec::new(), Vec::new(), vec![0]);
                for k in 0..self.types {
                    let (lo, hi) = (e.starts[k], e.starts[k + 1]);
                    let of_type = &e.send[lo..hi];
                    let a = lo + of_type.partition_point(|&v| (v as usize) < r0);
                    let b = lo + of_type.partition_point(|&v| (v as usize) < r1);
                    send.extend(e.send[a..b].iter().map(|&v| v - r0 as u32));
                    recv.extend(e.recv[a..b].iter().map(|&v| v - r0 as u32));
                    starts.push(send.len());
                }
                let part = RolloutInput {
                    frames: &frames,
                    burn_in: inp.burn_in,
                    bn: r1 - r0,
                    nodes: n,
                    gi_act: &gi_act,
                    agg0: &inp.agg0[r0 * self.hid..r1 * self.hid],
                    edges: RolloutEdges {
                        send: &send,
                        recv: &recv,
                        starts: &starts,
                    },
                    steps: inp.steps,
                };
                self.run_checked(&part)
            })
            .collect();
        Ok(results.concat()) // [BN, steps, D]: groups of whole rows, in order
    }

    fn run_checked(&self, inp: &RolloutInput<'_>) -> Vec<f32> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has the features the variant is compiled for.
            return unsafe { self.run_avx512(inp) };
        }
        self.run_body::<false>(inp)
    }

    /// [`GruRollout::run_body`] compiled for AVX-512, its tanh and sigmoid 16 lanes at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2,fma")]
    unsafe fn run_avx512(&self, inp: &RolloutInput<'_>) -> Vec<f32> {
        self.run_body::<true>(inp)
    }

    /// The rollout; `AVX512`: the element-wise functions in AVX-512 (only from `run_avx512`).
    #[inline(always)]
    fn run_body<const AVX512: bool>(&self, inp: &RolloutInput<'_>) -> Vec<f32> {
        let RolloutInput {
            frames,
            burn_in,
            bn,
            nodes,
            gi_act,
            agg0,
            ref edges,
            steps,
        } = *inp;
        let (h, t, d) = (self.hid, self.types, self.dims);
        let batch = bn / nodes;
        let total = burn_in - 1 + steps;
        let s_dim = self.state_dim();
        let fnp = self.fused.np;
        let mut preds = vec![0.0f32; bn * steps * d];
        let mut hidden = vec![0.0f32; bn * h];
        let mut fused = vec![0.0f32; bn * fnp]; // F of the last step, [BN, np] (np >= (2t+1) H)
        let mut out1 = vec![0.0f32; bn * h]; // relu(output layer 1)
        let mut agg = vec![0.0f32; bn * h];
        let mut gi = vec![0.0f32; bn * 3 * h];
        let mut g = vec![0.0f32; bn * 3 * h];
        let mut y = vec![0.0f32; bn * h];
        let mut state = vec![0.0f32; bn * s_dim];
        let mut x = vec![0.0f32; bn * d];
        let mut prev = frames[..bn * d].to_vec();
        let mut msg = Vec::new();
        let mut tmp = vec![0.0f32; h];
        let mut rz = vec![0.0f32; 2 * h];
        let mut q = QuantRows::default();
        let mut acc: Vec<i32> = Vec::new();
        for s in 0..total {
            // the input x and the state part of the input gates
            if s < burn_in {
                x.copy_from_slice(&frames[s * bn * d..(s + 1) * bn * d]);
            } else {
                let p = s - burn_in; // the prediction of step s - 1
                for i in 0..bn {
                    x[i * d..(i + 1) * d].copy_from_slice(&preds[(i * steps + p) * d..][..d]);
                }
            }
            for i in 0..bn {
                for c in 0..d {
                    state[i * s_dim + c] = x[i * d + c];
                    if self.velocity {
                        state[i * s_dim + d + c] = x[i * d + c] - prev[i * d + c];
                    }
                }
                let b = i / nodes;
                let row = &mut gi[i * 3 * h..(i + 1) * 3 * h];
                row.copy_from_slice(&gi_act[(s * batch + b) * 3 * h..][..3 * h]);
                for c in 0..s_dim {
                    let sc = state[i * s_dim + c];
                    for (o, wv) in row
                        .iter_mut()
                        .zip(&self.w_state[c * 3 * h..(c + 1) * 3 * h])
                    {
                        *o += sc * wv;
                    }
                }
            }
            // messages of the last step's hidden state, summed at the receivers
            if s == 0 {
                agg.copy_from_slice(agg0);
            } else {
                agg.fill(0.0);
                for k in 0..t {
                    let (lo, hi) = (edges.starts[k], edges.starts[k + 1]);
                    if hi == lo {
                        continue;
                    }
                    let rows = hi - lo;
                    msg.clear();
                    msg.resize(rows * h, 0.0f32);
                    for (mi, m) in (lo..hi).enumerate() {
                        let fs = &fused[edges.send[m] as usize * fnp + k * h..][..h];
                        let fr = &fused[edges.recv[m] as usize * fnp + (t + k) * h..][..h];
                        let row = &mut msg[mi * h..(mi + 1) * h];
                        for ((o, &a), &b) in row.iter_mut().zip(fs).zip(fr) {
                            *o = a + b;
                        }
                        tanh_in_place::<AVX512>(row);
                    }
                    let layer = &self.second[k];
                    product(
                        &msg,
                        rows,
                        h,
                        layer,
                        0,
                        layer.np / N_BLOCK,
                        &mut q,
                        &mut acc,
                    );
                    // the messages (their inputs are quantised in q: msg is free again)
                    dequantise(&q, &acc, layer, rows, 0..h, &mut msg, h);
                    for (mi, m) in (lo..hi).enumerate() {
                        let row = &mut msg[mi * h..(mi + 1) * h];
                        tanh_in_place::<AVX512>(row);
                        let dst = &mut agg[edges.recv[m] as usize * h..][..h];
                        for (o, &v) in dst.iter_mut().zip(row.iter()) {
                            *o += v;
                        }
                    }
                }
            }
            // the GRU update
            let gl = &self.gates;
            product(&agg, bn, h, gl, 0, gl.np / N_BLOCK, &mut q, &mut acc);
            dequantise(&q, &acc, gl, bn, 0..3 * h, &mut g, 3 * h);
            for i in 0..bn {
                let (gr, ir) = (
                    &g[i * 3 * h..(i + 1) * 3 * h],
                    &gi[i * 3 * h..(i + 1) * 3 * h],
                );
                let hr = &mut hidden[i * h..(i + 1) * h];
                for j in 0..2 * h {
                    rz[j] = gr[j] + ir[j];
                }
                sigmoid_in_place::<AVX512>(&mut rz);
                for j in 0..h {
                    tmp[j] = ir[2 * h + j] + rz[j] * gr[2 * h + j];
                }
                tanh_in_place::<AVX512>(&mut tmp);
                for j in 0..h {
                    let c = tmp[j];
                    hr[j] = c + rz[h + j] * (hr[j] - c);
                }
            }
            // the next step's message products and the output layer 1; the last step
            // needs only that layer: the blocks of fused from column 2 t H on
            let fl = &self.fused;
            let c0 = if s + 1 < total { 0 } else { 2 * t * h };
            product(
                &hidden,
                bn,
                h,
                fl,
                c0 / N_BLOCK,
                fl.np / N_BLOCK,
                &mut q,
                &mut acc,
            );
            dequantise(&q, &acc, fl, bn, c0..fnp, &mut fused, fnp);
            for i in 0..bn {
                for (o, &v) in out1[i * h..(i + 1) * h]
                    .iter_mut()
                    .zip(&fused[i * fnp + 2 * t * h..][..h])
                {
                    *o = v.max(0.0);
                }
            }
            if s + 1 >= burn_in {
                let p = s + 1 - burn_in;
                let l2 = &self.fc2;
                product(&out1, bn, h, l2, 0, l2.np / N_BLOCK, &mut q, &mut acc);
                dequantise(&q, &acc, l2, bn, 0..h, &mut y, h);
                for i in 0..bn {
                    let yr = &y[i * h..(i + 1) * h];
                    for c in 0..d {
                        let mut v = self.fc3_b[c] + x[i * d + c];
                        for (j, &yv) in yr.iter().enumerate() {
                            v += yv.max(0.0) * self.fc3_w[j * d + c];
                        }
                        preds[(i * steps + p) * d + c] = v;
                    }
                }
            }
            prev.copy_from_slice(&x);
        }
        preds
    }
}

/// Quantise `rows x k` of `x` (row stride `k`) into `q` and multiply by `w`'s blocks `nb0..nb1`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn product(
    x: &[f32],
    rows: usize,
    k: usize,
    w: &Int8Linear,
    nb0: usize,
    nb1: usize,
    q: &mut QuantRows,
    acc: &mut Vec<i32>,
) {
    q.fill(x, rows, k, k);
    if acc.len() < q.mp * w.np {
        acc.resize(q.mp * w.np, 0); // gemm writes every entry it is asked for: no clearing
    }
    gemm(q, w, nb0, nb1, acc);
}

/// `out[i, j] = acc[i, j] sa[i] sw[j] + b[j]` for `rows` rows and the columns `cols`
/// (`out` row stride `stride`).
#[inline(always)]
fn dequantise(
    q: &QuantRows,
    acc: &[i32],
    w: &Int8Linear,
    rows: usize,
    cols: std::ops::Range<usize>,
    out: &mut [f32],
    stride: usize,
) {
    for i in 0..rows {
        let sa = q.scale[i];
        let src = &acc[i * w.np + cols.start..i * w.np + cols.end];
        for (((o, &c), &sw), &b) in out[i * stride + cols.start..i * stride + cols.end]
            .iter_mut()
            .zip(src)
            .zip(&w.scale[cols.clone()])
            .zip(&w.bias[cols.clone()])
        {
            *o = c as f32 * (sa * sw) + b;
        }
    }
}

/// Cephes' `expf`: `exp(r) = 1 + r + r^2 P(r)` on `|r| <= ln 2 / 2`, `P`'s coefficients from
/// the highest power down.
const EXP_POLY: [f32; 6] = [
    1.987_569_1e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    0.166_666_65,
    0.5,
];

/// `exp(x)` for `x` in about `[-87, 88]`: Cephes' single-precision polynomial after
/// range reduction by `ln 2` (about 1 ulp). Branch-free, and the integer part is taken
/// from a float's bits (adding 1.5 * 2^23 rounds to it), so loops of it vectorise.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let t = x * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC; // x / ln 2 rounded to nearest even
    let ni = t.to_bits() as i32 - MAGIC.to_bits() as i32;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4; // ln 2 in two parts
    let mut p = EXP_POLY[0];
    for &c in &EXP_POLY[1..] {
        p = p * r + c;
    }
    let e = p * r * r + r + 1.0;
    e * f32::from_bits(((ni + 127) << 23) as u32)
}

/// Eigen's single-precision rational `tanh`: `x P(x^2) / Q(x^2)`, `P` of degree 6 and `Q`
/// of degree 3 in `x^2` (coefficients from the highest power down), `|x|` clamped to
/// `TANH_CLAMP` where it reaches +-1.
const TANH_P: [f32; 7] = [
    -2.760_768_5e-16,
    2.000_188e-13,
    -8.604_672e-11,
    5.122_297e-8,
    1.485_722_4e-5,
    6.372_619_3e-4,
    4.893_524_6e-3,
];
const TANH_Q: [f32; 4] = [1.198_258_4e-6, 1.185_347_1e-4, 2.268_434_6e-3, 4.893_525e-3];
const TANH_CLAMP: f32 = 7.905_311;

/// `tanh(x)` as Eigen's rational function (`TANH_P`, `TANH_Q`): absolute error below
/// 4e-7, no `exp`, one division.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let x = x.clamp(-TANH_CLAMP, TANH_CLAMP);
    let x2 = x * x;
    let mut p = TANH_P[0];
    for &c in &TANH_P[1..] {
        p = p * x2 + c;
    }
    let mut q = TANH_Q[0];
    for &c in &TANH_Q[1..] {
        q = q * x2 + c;
    }
    x * p / q
}

/// `1 / (1 + exp(-x))`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `x = tanh(x)` element-wise; `AVX512` (callers compiled for it only): 16 lanes at a time.
#[inline(always)]
fn tanh_in_place<const AVX512: bool>(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if AVX512 {
        // SAFETY: AVX512 is set only inside functions compiled for (and run on) AVX-512.
        unsafe { avx512::map_in_place(x, avx512::tanh16, tanh) };
        return;
    }
    x.iter_mut().for_each(|v| *v = tanh(*v));
}

/// `x = sigmoid(x)` element-wise, as [`tanh_in_place`].
#[inline(always)]
fn sigmoid_in_place<const AVX512: bool>(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if AVX512 {
        // SAFETY: as in tanh_in_place.
        unsafe { avx512::map_in_place(x, avx512::sigmoid16, sigmoid) };
        return;
    }
    x.iter_mut().for_each(|v| *v = sigmoid(*v));
}

/// [`exp`], [`tanh`] and [`sigmoid`] on 16 lanes, the division as a reciprocal estimate
/// refined by one Newton step (relative error about 1e-7, like the division).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx512f")]
    pub unsafe fn map_in_place(x: &mut [f32], f16: unsafe fn(__m512) -> __m512, f: fn(f32) -> f32) {
        let mut chunks = x.chunks_exact_mut(16);
        for c in &mut chunks {
            let v = _mm512_loadu_ps(c.as_ptr());
            _mm512_storeu_ps(c.as_mut_ptr(), f16(v));
        }
        chunks.into_remainder().iter_mut().for_each(|v| *v = f(*v));
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn exp16(x: __m512) -> __m512 {
        let magic = _mm512_set1_ps(12_582_912.0);
        let x = _mm512_min_ps(
            _mm512_max_ps(x, _mm512_set1_ps(-87.0)),
            _mm512_set1_ps(88.0),
        );
        let t = _mm512_fmadd_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E), magic);
        let n = _mm512_sub_ps(t, magic);
        let ni = _mm512_sub_epi32(_mm512_castps_si512(t), _mm512_castps_si512(magic));
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693_359_4), x);
        let r = _mm512_fmadd_ps(n, _mm512_set1_ps(2.121_944_4e-4), r);
        let mut p = _mm512_set1_ps(super::EXP_POLY[0]);
        for &c in &super::EXP_POLY[1..] {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
        }
        let one = _mm512_set1_ps(1.0);
        let e = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, one));
        let pow2 = _mm512_slli_epi32::<23>(_mm512_add_epi32(ni, _mm512_set1_epi32(127)));
        _mm512_mul_ps(e, _mm512_castsi512_ps(pow2))
    }

    /// `1 / d` for `d > 0` (normal): the 14-bit estimate and one Newton step.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn recip16(d: __m512) -> __m512 {
        let y = _mm512_rcp14_ps(d);
        _mm512_mul_ps(y, _mm512_fnmadd_ps(d, y, _mm512_set1_ps(2.0)))
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn tanh16(x: __m512) -> __m512 {
        let c = super::TANH_CLAMP;
        let x = _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-c)), _mm512_set1_ps(c));
        let x2 = _mm512_mul_ps(x, x);
        let mut p = _mm512_set1_ps(super::TANH_P[0]);
        for &k in &super::TANH_P[1..] {
            p = _mm512_fmadd_ps(p, x2, _mm512_set1_ps(k));
        }
        let mut q = _mm512_set1_ps(super::TANH_Q[0]);
        for &k in &super::TANH_Q[1..] {
            q = _mm512_fmadd_ps(q, x2, _mm512_set1_ps(k));
        }
        _mm512_mul_ps(_mm512_mul_ps(x, p), recip16(q))
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn sigmoid16(x: __m512) -> __m512 {
        let e = exp16(_mm512_sub_ps(_mm512_setzero_ps(), x));
        recip16(_mm512_add_ps(e, _mm512_set1_ps(1.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qgemm::tests::lcg;

    #[test]
    fn the_elementwise_functions_match_std() {
        let mut worst = [0.0f64; 3];
        for i in -20000..=20000 {
            let x = i as f32 * 1e-3;
            worst[0] = worst[0].max(((exp(x) as f64) / (x as f64).exp() - 1.0).abs());
            worst[1] = worst[1].max((tanh(x) as f64 - (x as f64).tanh()).abs());
            worst[2] = worst[2].max((sigmoid(x) as f64 - 1.0 / (1.0 + (-x as f64).exp())).abs());
        }
        assert!(worst[0] < 3e-7, "exp relative error {}", worst[0]);
        assert!(worst[1] < 4e-7, "tanh absolute error {}", worst[1]);
        assert!(worst[2] < 2e-7, "sigmoid absolute error {}", worst[2]);
        assert!((tanh(50.0) - 1.0).abs() < 2e-7 && tanh(-50.0) == -tanh(50.0));
        assert!(tanh(f32::INFINITY) <= 1.0 + 2e-7 && sigmoid(200.0) == 1.0);
        assert!(sigmoid(-200.0) < 1e-30);
    }

    #[test]
    fn parallel_groups_of_graphs_give_the_serial_rollout() {
        let (h, t, d, n, batch, burn_in, steps) = (24, 2, 3, 4, 5, 3, 4);
        let mut seed = 11;
        let mut r = |len: usize, scale: f32| -> Vec<f32> {
            (0..len).map(|_| lcg(&mut seed) * scale).collect()
        };
        let fw = (2 * t + 1) * h;
        let w = [
            r(h * fw, 0.3),
            r(fw, 0.1),
            r(t * h * h, 0.3),
            r(t * h, 0.1),
            r(h * 3 * h, 0.3),
            r(h * h, 0.3),
            r(h, 0.1),
            r(h * d, 0.3),
            r(d, 0.1),
            r(2 * d * 3 * h, 0.3),
        ];
        let weights = GruWeights {
            fused_w: &w[0],
            fused_b: &w[1],
            second_w: &w[2],
            second_b: &w[3],
            gates_w: &w[4],
            fc2_w: &w[5],
            fc2_b: &w[6],
            fc3_w: &w[7],
            fc3_b: &w[8],
            w_state: &w[9],
        };
        let roll = GruRollout::new(&weights, h, t, d, true).unwrap();
        let bn = batch * n;
        let total = burn_in - 1 + steps;
        let (frames, gi_act, agg0) = (
            r(burn_in * bn * d, 1.0),
            r(total * batch * 3 * h, 0.5),
            r(bn * h, 0.5),
        );
        // every ordered pair of each graph; type by parity, graphs in order within a type
        let (mut send, mut recv, mut starts) = (Vec::new(), Vec::new(), vec![0]);
        for k in 0..t {
            for g in 0..batch {
                for a in 0..n {
                    for b in (0..n).filter(|&b| b != a && (a + b) % t == k) {
                        send.push((g * n + a) as u32);
                        recv.push((g * n + b) as u32);
                    }
                }
            }
            starts.push(send.len());
        }
        let inp = RolloutInput {
            frames: &frames,
            burn_in,
            bn,
            nodes: n,
            gi_act: &gi_act,
            agg0: &agg0,
            edges: RolloutEdges {
                send: &send,
                recv: &recv,
                starts: &starts,
            },
            steps,
        };
        let serial = roll.run(&inp).unwrap();
        assert!(serial.iter().all(|v| v.is_finite()) && serial.len() == bn * steps * d);
        for threads in [1, 2, 3, 5, 8] {
            assert_eq!(
                roll.run_parallel(&inp, threads).unwrap(),
                serial,
                "threads {threads}"
            );
        }
        // an edge between two graphs cannot be split
        let mut bad = recv.clone();
        bad[0] = (n + 1) as u32;
        let cross = RolloutInput {
            edges: RolloutEdges {
                send: &send,
                recv: &bad,
                starts: &starts,
            },
            ..inp
        };
        assert!(matches!(
            roll.run_parallel(&cross, 2),
            Err(PipelineError::Shape { .. })
        ));
    }

    #[test]
    fn the_avx512_lanes_match_the_scalar_functions() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            let xs: Vec<f32> = (-3000..3000).map(|i| i as f32 * 7e-3).collect(); // 6000: a remainder
            let (mut t, mut s) = (xs.clone(), xs.clone());
            #[target_feature(enable = "avx512f")]
            unsafe fn both(t: &mut [f32], s: &mut [f32]) {
                tanh_in_place::<true>(t);
                sigmoid_in_place::<true>(s);
            }
            // SAFETY: checked above.
            unsafe { both(&mut t, &mut s) };
            for (i, &x) in xs.iter().enumerate() {
                assert!(
                    (t[i] - tanh(x)).abs() < 4e-7,
                    "tanh({x}): {} vs {}",
                    t[i],
                    tanh(x)
                );
                assert!(
                    (s[i] - sigmoid(x)).abs() < 4e-7,
                    "sigmoid({x}): {} vs {}",
                    s[i],
                    sigmoid(x)
                );
            }
        }
    }
}
