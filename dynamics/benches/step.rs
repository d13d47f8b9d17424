//! Cost of one plant tick (`Plant::step`, RK4 with the scenario's sub-steps)
//! for N followers.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use dynamics::test_support;
use dynamics::{Plant, V3};
use std::hint::black_box;

fn bench_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant_step");
    for &n in &[4usize, 16, 64] {
        let sc = test_support::scenario_with(n, 1e-3, 2);
        let inputs: Vec<V3> = (0..n).map(|i| V3::new(0.1 * i as f64, -0.2, 0.3)).collect();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            let mut plant = Plant::new(&sc);
            b.iter(|| plant.step(black_box(&inputs)));
        });
    }
    g.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
