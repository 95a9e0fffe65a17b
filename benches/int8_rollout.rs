//! The native int8 rollout of the NRI's GRU decoder at the benchmark's sizes:
//! H = 400 hidden units, 2 message-carrying edge types, one hand of N = 12
//! nodes (132 directed edges, 66 per type), D = 3, burn-in 5 + 10 predicted
//! steps (14 GRU steps), one thread.
//!
//! `int8_gemm/*` times the step's products alone (activations quantised once,
//! outside the timing) and reports multiply-adds per second; `int8_rollout`
//! times `GruRollout::run` end to end. Both run on the process's int8 path
//! (`SMGRAPH_INT8_PATH=avx512-vnni` or `=portable` selects a slower one).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use smgraph_native::gru_rollout::{GruRollout, GruWeights, RolloutEdges, RolloutInput};
use smgraph_native::qgemm::{gemm, gemm_path, Int8Linear, QuantRows, N_BLOCK};
use std::hint::black_box;

const H: usize = 400;
const TYPES: usize = 2;
const N: usize = 12;
const D: usize = 3;

/// Uniform values in [-scale, scale) from a 64-bit LCG (reproducible, no dependency).
fn values(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
        })
        .collect()
}

fn bench_gemm(c: &mut Criterion) {
    let mut group = c.benchmark_group(format!("int8_gemm/{}", gemm_path().name()));
    // one step's shapes: [W1 | Wo1], a message type, the hidden gates, the output layer
    for (m, n) in [(N, 5 * H), (66, H), (N, 3 * H), (N, H)] {
        let w = Int8Linear::new(&values(H * n, 1, 0.05), None, H, n);
        let mut q = QuantRows::default();
        q.fill(&values(m * H, 2, 1.0), m, H, H);
        let mut acc = vec![0i32; q.mp * w.np];
        group.throughput(Throughput::Elements((m * H * n) as u64));
        group.bench_function(BenchmarkId::from_parameter(format!("{m}x{H}x{n}")), |b| {
            b.iter(|| gemm(black_box(&q), &w, 0, w.np / N_BLOCK, &mut acc))
        });
    }
    group.finish();
}

fn bench_rollout(c: &mut Criterion) {
    let fw = (2 * TYPES + 1) * H;
    let w = [
        values(H * fw, 3, 0.05),
        values(fw, 4, 0.1),
        values(TYPES * H * H, 5, 0.05),
        values(TYPES * H, 6, 0.1),
        values(H * 3 * H, 7, 0.05),
        values(H * H, 8, 0.05),
        values(H, 9, 0.1),
        values(H * D, 10, 0.05),
        values(D, 11, 0.1),
        values(2 * D * 3 * H, 12, 0.1),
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
    let roll = GruRollout::new(&weights, H, TYPES, D, true).expect("valid shapes");
    let (burn_in, steps) = (5, 10);
    let total = burn_in - 1 + steps;
    let frames = values(burn_in * N * D, 13, 1.0);
    let gi_act = values(total * 3 * H, 14, 0.5);
    let agg0 = values(N * H, 15, 0.5);
    // every ordered pair of the hand, the first half of type 0, the rest of type 1
    let (mut send, mut recv) = (Vec::new(), Vec::new());
    for s in 0..N as u32 {
        for r in (0..N as u32).filter(|&r| r != s) {
            send.push(s);
            recv.push(r);
        }
    }
    let starts = [0, send.len() / 2, send.len()];
    let inp = RolloutInput {
        frames: &frames,
        burn_in,
        bn: N,
        nodes: N,
        gi_act: &gi_act,
        agg0: &agg0,
        edges: RolloutEdges {
            send: &send,
            recv: &recv,
            starts: &starts,
        },
        steps,
    };
    c.bench_function(&format!("int8_rollout/{}", gemm_path().name()), |b| {
        b.iter(|| roll.run(black_box(&inp)).expect("valid inputs"))
    });
}

criterion_group!(benches, bench_gemm, bench_rollout);
criterion_main!(benches);
