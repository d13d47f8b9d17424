//! Cost of recording one tick (`Recorder::record`: CSV row formatting and
//! the run metrics) for N followers.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use dynamics::{test_support, Plant};
use state::{AgentOutput, QpReport, QpStatus, V3};
use std::hint::black_box;
use swarm::record::Recorder;

fn bench_record(c: &mut Criterion) {
    let mut g = c.benchmark_group("recorder_tick");
    for &n in &[4usize, 16, 64] {
        let mut sc = test_support::scenario_with(n, 1e-3, 2);
        sc.decimation = 10;
        let plant = Plant::new(&sc);
        let report = AgentOutput {
            u: V3::new(0.1, 0.2, 0.3),
            u_nominal: V3::new(0.1, 0.2, 0.3),
            chi: V3::zeros(),
            zeta: V3::zeros(),
            theta_hat: V3::zeros(),
            qp: QpReport {
                status: QpStatus::Skipped,
                solve_us: 0.0,
                active_rows: 0,
                rows: 0,
            },
        };
        let reports = vec![Some(report); n];
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            let mut rec = match Recorder::new(&sc, std::io::sink()) {
                Ok(r) => r,
                Err(e) => panic!("recorder: {e}"),
            };
            let mut world = plant.world();
            let mut tick = 0u64;
            b.iter(|| {
                world.tick = tick;
                world.t = tick as f64 * sc.dt;
                tick += 1;
                if let Err(e) = rec.record(black_box(&world), &plant, &reports) {
                    panic!("record: {e}");
                }
            });
        });
    }
    g.finish();
}

criterion_group!(benches, bench_record);
criterion_main!(benches);
