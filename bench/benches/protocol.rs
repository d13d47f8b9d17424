//! Micro-benchmarks of the pieces `orchestrator bench` puts around every
//! tick (so their cost can be subtracted from its figures): the trivial
//! agent, building the world message, recording a latency.

use std::hint::black_box;

use bench::proto;
use criterion::{criterion_group, criterion_main, Criterion};
use ipc_types::{EstimateMsg, WorldMsg};

fn protocol(c: &mut Criterion) {
    let mut w = WorldMsg::default();
    proto::fill_world(&mut w, 7, 16, 0.001);
    let l = proto::leader(7, 0.001);
    let nb = [EstimateMsg::default(); 2];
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

/// The iceoryx2 operations of one tick, within one process (no scheduling):
/// what a yield-polling turn costs on top of the context switch.
fn iceoryx2_ops(c: &mut Criterion) {
    use iceoryx2::prelude::*;
    use ipc_types::{services, CommandMsg, RunRoot, ServiceNames};
    let Ok(root) = RunRoot::create(&ipc_types::root::base_dir(), std::process::id()) else {
        return;
    };
    let run = root.ids();
    let Ok(cfg) = run.iox_config() else { return };
    let Ok(node) = NodeBuilder::new()
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    else {
        return;
    };
    let names = ServiceNames::new(&run.run_id, 4);
    let (Ok(ws), Ok(cs)) = (
        services::world(&node, &names),
        services::command(&node, &names, 0),
    ) else {
        return;
    };
    let (Ok(wp), Ok(wsub)) = (
        ws.publisher_builder().create(),
        ws.subscriber_builder().create(),
    ) else {
        return;
    };
    let (Ok(cp), Ok(csub)) = (
        cs.publisher_builder().create(),
        cs.subscriber_builder().create(),
    ) else {
        return;
    };
    let mut w = WorldMsg::default();
    proto::fill_world(&mut w, 1, 4, 0.001);
    c.bench_function("iceoryx2 world send_copy + receive + copy out", |b| {
        b.iter(|| {
            let _ = wp.send_copy(w);
            let mut out = WorldMsg::default();
            while let Ok(Some(s)) = wsub.receive() {
                out = *s;
            }
            black_box(out.tick)
        })
    });
    c.bench_function("iceoryx2 world send_copy + receive, read in place", |b| {
        b.iter(|| {
            let _ = wp.send_copy(w);
            let mut t = 0;
            while let Ok(Some(s)) = wsub.receive() {
                t = s.followers[1].p[0] as u64 + s.tick;
            }
            black_box(t)
        })
    });
    c.bench_function("iceoryx2 command send_copy + receive", |b| {
        let cmd = CommandMsg::default();
        b.iter(|| {
            let _ = cp.send_copy(cmd);
            while let Ok(Some(s)) = csub.receive() {
                black_box(s.tick);
            }
        })
    });
    c.bench_function("iceoryx2 receive on an empty subscriber", |b| {
        b.iter(|| black_box(csub.receive().ok().flatten().is_none()))
    });
    c.bench_function("sched_yield (nobody else runnable)", |b| {
        b.iter(runtime::wait::yield_now)
    });
    drop((wp, wsub, cp, csub, ws, cs, node));
    drop(root);
}

criterion_group! {
    name = benches;
    // No HTML/PDF plots: they need a system font this machine class lacks.
    config = Criterion::default().without_plots();
    targets = protocol, iceoryx2_ops
}
criterion_main!(benches);
