//! Loader speed at the paper's sizes: S = 1080 trajectories of T = 100 frames,
//! N = 12 nodes in D = 3, F = 4 actions, windows of L = 15 frames.
//!
//! `gather/*` reports bytes written per second beside `memcpy` of the same
//! number of bytes (one contiguous copy: the physical limit), with and without
//! node permutations, on rayon's default pool and on one thread. Results land
//! in `target/criterion/*/new/estimates.json`; `python -m smgraph.loader_bench
//! --criterion target/criterion` folds them into its JSON report.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use smgraph_native::gather::{gather_windows, Layout};
use smgraph_native::shuffle::{epoch_order, node_permutations, Pcg64};
use smgraph_native::windows::windows;
use std::hint::black_box;
use std::time::Duration;

const S: usize = 1080;
const T: usize = 100;
const N: usize = 12;
const D: usize = 3;
const F: usize = 4;
const L: usize = 15;
const BATCHES: [usize; 4] = [32, 128, 512, 1024];

fn data() -> (Vec<f32>, Vec<f32>) {
    let mut rng = Pcg64::keyed(0, 0, 0, 0);
    let mut f = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
            .collect()
    };
    (f(S * T * N * D), f(S * T * F))
}

/// `b` windows drawn from an epoch order, as the loader does.
fn batch(b: usize) -> (Vec<u32>, Vec<u32>) {
    let all = windows(S, T, L, 1, 0, T - L).unwrap();
    let order = epoch_order(all.len() as u32, 1, 0);
    order[..b]
        .iter()
        .map(|&i| (all[i as usize].sample, all[i as usize].start))
        .unzip()
}

fn bench_gather(c: &mut Criterion) {
    let (pos, act) = data();
    let layout = Layout {
        samples: S,
        frames: T,
        nodes: N,
        dim: D,
        features: F,
    };
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mut g = c.benchmark_group("gather");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    for b in BATCHES {
        let (samples, starts) = batch(b);
        let perms = node_permutations(b, N, 2, 0, 0);
        let (np, na) = (b * N * L * D, b * L * F);
        let mut out_p = vec![0.0f32; np];
        let mut out_a = vec![0.0f32; na];
        let bytes = ((np + na) * 4) as u64;
        g.throughput(Throughput::Bytes(bytes));

        let mut dst = vec![0.0f32; np + na];
        g.bench_with_input(BenchmarkId::new("memcpy", b), &b, |bch, _| {
            bch.iter(|| dst.copy_from_slice(black_box(&pos[..np + na])))
        });
        for (name, p) in [("plain", None), ("permuted", Some(&perms[..]))] {
            g.bench_with_input(BenchmarkId::new(name, b), &b, |bch, _| {
                bch.iter(|| {
                    gather_windows(
                        &pos, &act, &layout, &samples, &starts, L, p, &mut out_p, &mut out_a,
                    )
                    .unwrap()
                })
            });
            g.bench_with_input(
                BenchmarkId::new(format!("{name}_1thread"), b),
                &b,
                |bch, _| {
                    one_thread.install(|| {
                        bch.iter(|| {
                            gather_windows(
                                &pos, &act, &layout, &samples, &starts, L, p, &mut out_p,
                                &mut out_a,
                            )
                            .unwrap()
                        })
                    })
                },
            );
        }
    }
    g.finish();
}

fn bench_windows(c: &mut Criterion) {
    let mut g = c.benchmark_group("windows");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    let count = windows(S, T, L, 1, 0, T - L).unwrap().len();
    g.throughput(Throughput::Elements(count as u64));
    g.bench_function("enumerate_1080x100_len15", |b| {
        b.iter(|| windows(black_box(S), T, L, 1, 0, T - L).unwrap())
    });
    g.finish();
}

fn bench_shuffle(c: &mut Criterion) {
    let mut g = c.benchmark_group("shuffle");
    g.measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    let w = windows(S, T, L, 1, 0, T - L).unwrap().len() as u32;
    g.throughput(Throughput::Elements(w as u64));
    g.bench_function("epoch_order_92880", |b| {
        b.iter(|| epoch_order(black_box(w), 7, 3))
    });
    g.throughput(Throughput::Elements(1024));
    g.bench_function("node_permutations_1024x12", |b| {
        b.iter(|| node_permutations(black_box(1024), N, 7, 3, 0))
    });
    g.finish();
}

criterion_group!(benches, bench_gather, bench_windows, bench_shuffle);
criterion_main!(benches);
