//! Micro-benchmarks of the pieces `orchestrator bench` puts around every
//! tick (so their cost can be subtracted from its figures): the trivial
//! agent, building the world message, recording a latency.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use ipc_types::WorldMsg;
use orchestrator::bench::proto::{self, TimedEstimate};

fn protocol(c: &mut Criterion) {
    let mut w = WorldMsg::default();
    proto::fill_world(&mut w, 7, 16, 0.001);
    let l = proto::leader(7, 0.001);
    let nb = [TimedEstimate::default(); 2];
    c.bench_function("trivial agent step (with leader)", |b| {
        b.iter(|| proto::trivial_agent(black_box(0), black_box(&w), Some(black_box(&l)), &[]))
    });
    c.bench_function("trivial agent step (2 neighbours)", |b| {
        b.iter(|| proto::trivial_agent(black_box(5), black_box(&w), None, black_box(&nb)))
    });
    c.bench_function("fill world message (16 agents)", |b| {
        let mut w = WorldMsg::default();
        let mut k = 0;
        b.iter(|| {
            k += 1;
            proto::fill_world(black_box(&mut w), k, 16, 0.001)
        })
    });
    c.bench_function("copy world message", |b| {
        b.iter(|| {
            let copy: WorldMsg = *black_box(&w);
            black_box(copy.tick)
        })
    });
    c.bench_function("CLOCK_MONOTONIC read", |b| b.iter(proto::now_ns));
    c.bench_function("histogram record", |b| {
        let mut h = proto::histogram();
        let mut v = 1000u64;
        b.iter(|| {
            v = v.wrapping_mul(6364136223846793005).wrapping_add(1) % 1_000_000 + 1;
            h.record(black_box(v)).ok()
        })
    });
}

criterion_group!(benches, protocol);
criterion_main!(benches);
