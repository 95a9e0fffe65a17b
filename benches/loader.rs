//! Loader speed at the paper's sizes: S = 1080 trajectories of T = 100 frames,
//! N = 12 nodes in D = 3, F = 4 actions, windows of L = 15 frames.
//!
//! `gather/*` reports bytes written per second beside `memcpy` of the same
//! number of bytes (one contiguous copy: the physical limit), with and without
//! node permutations, on rayon's default pool and on one thread. Results land
//! in `target/criterion/*/new/estimates.json`.
//!
//! Before criterion runs, a side-by-side pass times memcpy and the gathers
//! call by call, interleaved round after round, and keeps each one's fastest
//! and median call: on a shared, busy machine the fastest call is the honest
//! estimate of the code's speed, and interleaving exposes every variant to the
//! same load. It writes `target/criterion/side_by_side.json`;
//! `python -m smgraph.loader_bench --criterion target/criterion` folds both
//! into its JSON report.

use criterion::{criterion_group, BenchmarkId, Criterion, Throughput};
use smgraph_native::gather::{gather_windows, Layout};
use smgraph_native::shuffle::{epoch_order, node_permutations, Pcg64};
use smgraph_native::windows::windows;
use std::hint::black_box;
use std::time::{Duration, Instant};

const S: usize = 1080;
const T: usize = 100;
const N: usize = 12;
const D: usize = 3;
const F: usize = 4;
const L: usize = 15;
const BATCHES: [usize; 4] = [32, 128, 512, 1024];
const LAYOUT: Layout = Layout {
    samples: S,
    frames: T,
    nodes: N,
    dim: D,
    features: F,
};

/// A rayon pool of one thread: the gathers' serial speed.
fn one_thread_pool() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
}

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
    let layout = LAYOUT;
    let one_thread = one_thread_pool();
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

/// A named closure timed by the side-by-side pass.
type Variant<'a> = (&'static str, Box<dyn FnMut() + Send + 'a>);

/// Fastest and median seconds of single calls of each closure, interleaved.
fn interleaved(fs: &mut [Variant<'_>], rounds: usize, calls: usize) -> Vec<(f64, f64)> {
    let mut samples: Vec<Vec<f64>> = vec![Vec::with_capacity(rounds * calls); fs.len()];
    for _ in 0..rounds {
        for (k, (_, f)) in fs.iter_mut().enumerate() {
            for _ in 0..calls {
                let t0 = Instant::now();
                f();
                samples[k].push(t0.elapsed().as_secs_f64());
            }
        }
    }
    samples
        .into_iter()
        .map(|mut v| {
            v.sort_by(f64::total_cmp);
            (v[0], v[v.len() / 2])
        })
        .collect()
}

fn side_by_side() {
    let (pos, act) = data();
    let layout = LAYOUT;
    let one_thread = one_thread_pool();
    let mut rows = Vec::new();
    for b in BATCHES {
        let (samples, starts) = batch(b);
        let perms = node_permutations(b, N, 2, 0, 0);
        let (np, na) = (b * N * L * D, b * L * F);
        let bytes = ((np + na) * 4) as f64;
        let (pos, act, layout) = (&pos, &act, &layout);
        let (samples, starts, perms) = (&samples, &starts, &perms);
        let variants = || -> Vec<Variant<'_>> {
            let gather = move |p: Option<&[u32]>, op: &mut [f32], oa: &mut [f32]| {
                gather_windows(pos, act, layout, samples, starts, L, p, op, oa).unwrap()
            };
            let (mut dst, mut win) = (vec![0.0f32; np + na], vec![0.0f32; np + na]);
            let (mut op, mut oa) = (vec![0.0f32; np], vec![0.0f32; na]);
            let (mut op2, mut oa2) = (vec![0.0f32; np], vec![0.0f32; na]);
            vec![
                // One contiguous copy of the output's size: the physical limit.
                (
                    "memcpy",
                    Box::new(move || dst.copy_from_slice(black_box(&pos[..np + na]))),
                ),
                // The same source bytes copied window by window, without relabelling
                // or transposing: the memory-access limit of this access pattern.
                (
                    "window_memcpy",
                    Box::new(move || {
                        let (wp, wa) = win.split_at_mut(np);
                        for k in 0..b {
                            let (s, t) = (samples[k] as usize, starts[k] as usize);
                            let from = (s * T + t) * N * D;
                            wp[k * N * L * D..(k + 1) * N * L * D]
                                .copy_from_slice(&pos[from..from + N * L * D]);
                            let from = (s * T + t) * F;
                            wa[k * L * F..(k + 1) * L * F]
                                .copy_from_slice(&act[from..from + L * F]);
                        }
                    }),
                ),
                ("plain", Box::new(move || gather(None, &mut op, &mut oa))),
                (
                    "permuted",
                    Box::new(move || gather(Some(perms), &mut op2, &mut oa2)),
                ),
            ]
        };
        let calls = (20_000 / b).max(10);
        let pools = [("default", None), ("1thread", Some(&one_thread))];
        for (pool_name, pool) in pools {
            let mut fs = variants();
            let times = match pool {
                None => interleaved(&mut fs, 20, calls),
                Some(pool) => pool.install(|| interleaved(&mut fs, 20, calls)),
            };
            let memcpy_best = times[0].0;
            for ((name, _), (best, median)) in fs.iter().zip(&times) {
                println!(
                    "side_by_side B={b:5} {pool_name:8} {name:14} best {:9.2} us {:7.2} GB/s \
                     {:.2}x memcpy (median {:9.2} us)",
                    best * 1e6,
                    bytes / best / 1e9,
                    memcpy_best / best,
                    median * 1e6
                );
                rows.push(format!(
                    "{{\"batch_size\": {b}, \"pool\": \"{pool_name}\", \"name\": \"{name}\", \
                     \"bytes\": {bytes}, \"best_s\": {best:e}, \"median_s\": {median:e}, \
                     \"best_bytes_per_s\": {:e}, \"over_memcpy\": {:.4}}}",
                    bytes / best,
                    memcpy_best / best
                ));
            }
        }
    }
    let dir = std::path::Path::new(&std::env::var("CARGO_TARGET_DIR").unwrap_or("target".into()))
        .join("criterion");
    std::fs::create_dir_all(&dir).unwrap();
    let json = format!(
        "{{\"threads\": {}, \"rows\": [\n  {}\n]}}\n",
        rayon::current_num_threads(),
        rows.join(",\n  ")
    );
    std::fs::write(dir.join("side_by_side.json"), json).unwrap();
}

criterion_group!(benches, bench_gather, bench_windows, bench_shuffle);

fn main() {
    side_by_side();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
