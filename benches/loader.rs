use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use smgraph_native::windows::windows;
use std::hint::black_box;

fn bench_windows(c: &mut Criterion) {
    let mut g = c.benchmark_group("windows");
    let (samples, frames, length) = (1080, 100, 15);
    let count = windows(samples, frames, length, 1, 0, frames - length)
        .unwrap()
        .len();
    g.throughput(Throughput::Elements(count as u64));
    g.bench_function("enumerate_1080x100_len15", |b| {
        b.iter(|| windows(black_box(samples), frames, length, 1, 0, frames - length).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_windows);
criterion_main!(benches);
