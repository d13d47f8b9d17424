//! One `Controller::step` on the paper setup (Section 5), (a) far from every
//! obstacle (the QP is skipped), (b) close to obstacle 1 and heading into it
//! (the QP must solve; the box binds too, so clarabel solves it), (c) the
//! bare safety-filter QP of case (b), and (d) a QP with one binding row
//! (answered in closed form).

use control::ecbf::{robust_rows, Poles, Row};
use control::fixtures::paper_scenario;
use control::qp::{clamp_box, SafetyFilter};
use control::{
    AgentInput, Controller, FollowerState, LeaderState, NeighbourEstimate, ObstacleState, QpStatus,
    V3,
};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use std::hint::black_box;

fn obstacles(sc: &scenario::Scenario) -> Vec<ObstacleState> {
    sc.obstacles
        .iter()
        .map(|o| ObstacleState {
            p: V3::new(o.position[0][0], o.position[1][0], o.position[2][0]),
            v: V3::new(
                o.position[0].get(1).copied().unwrap_or(0.0),
                o.position[1].get(1).copied().unwrap_or(0.0),
                o.position[2].get(1).copied().unwrap_or(0.0),
            ),
            a: V3::zeros(),
            radius: o.radius,
        })
        .collect()
}

/// Criterion reports means and medians; the tail matters for a 1 kHz loop.
/// Time `n` single calls (each on a fresh value from `fresh`, its making
/// not timed) and print p50/p90/p99/p99.9/max.
fn tail_latency<T>(name: &str, n: usize, mut fresh: impl FnMut() -> T, mut call: impl FnMut(T)) {
    let mut ns: Vec<u64> = Vec::with_capacity(n);
    for _ in 0..n {
        let x = fresh();
        let t0 = std::time::Instant::now();
        call(x);
        ns.push(t0.elapsed().as_nanos() as u64);
    }
    ns.sort_unstable();
    let q = |f: f64| ns[((n as f64 - 1.0) * f).round() as usize] as f64 / 1000.0;
    println!(
        "{name:<32} tail over {n} calls: p50 {:.2} µs  p90 {:.2}  p99 {:.2}  p99.9 {:.2}  max {:.2}",
        q(0.5),
        q(0.9),
        q(0.99),
        q(0.999),
        q(1.0)
    );
}

fn bench(c: &mut Criterion) {
    let sc = paper_scenario();
    let obs = obstacles(&sc);
    let peers: Vec<FollowerState> = sc
        .followers
        .iter()
        .map(|f| FollowerState {
            p: V3::from(f.p0),
            v: V3::from(f.v0),
        })
        .collect();
    no_barrier(c, &sc, &obs, &peers);
    let (p_near, v_near, u_n) = active_barrier(c, &sc, &obs, &peers);
    bare_qp(c, &sc, &obs, p_near, v_near, u_n);
}

/// (a) follower 1 (index 0) at its initial state, 28 m from obstacle 1.
fn no_barrier(
    c: &mut Criterion,
    sc: &scenario::Scenario,
    obs: &[ObstacleState],
    peers: &[FollowerState],
) {
    let leader = Some(LeaderState {
        p: V3::new(35.0, 60.0, 0.0),
        v: V3::new(0.0, 1.5, 0.5),
        a: V3::zeros(),
    });
    let nbs = [NeighbourEstimate {
        id: 2,
        chi: V3::new(35.0, 60.0, 0.0),
        zeta: V3::new(0.0, 1.5, 0.5),
    }];
    let p_far = V3::from(sc.followers[0].p0);
    let v_far = V3::from(sc.followers[0].v0);
    let far = |tick: u64| AgentInput {
        tick,
        t: tick as f64 * sc.dt,
        p: p_far,
        v: v_far,
        leader,
        neighbours: &nbs,
        obstacles: obs,
        peers,
    };
    let mut warm = Controller::new(sc, 0);
    warm.step(&far(0));
    let out = warm.clone().step(&far(1));
    assert_eq!(
        out.qp.status,
        QpStatus::Skipped,
        "case (a) must not need the QP"
    );
    c.bench_function("control_step/no_barrier", |b| {
        b.iter_batched_ref(
            || warm.clone(),
            |ctrl| black_box(ctrl.step(black_box(&far(1)))),
            BatchSize::SmallInput,
        )
    });
    tail_latency(
        "control_step/no_barrier",
        20_000,
        || warm.clone(),
        |mut ctrl| {
            black_box(ctrl.step(black_box(&far(1))));
        },
    );
}

/// (b) 6 m from the centre of obstacle 1 (d = 5), flying into it at 4 m/s,
/// with the leader estimate behind the obstacle: steady (one controller
/// stepped tick after tick) and cold (a fresh clone every call). Returns
/// the state and the nominal input of the case, for the bare QP.
fn active_barrier(
    c: &mut Criterion,
    sc: &scenario::Scenario,
    obs: &[ObstacleState],
    peers: &[FollowerState],
) -> (V3, V3, V3) {
    let ob1 = obs[0].p;
    let p_near = ob1 + V3::new(-6.0, 0.0, 0.0);
    let v_near = V3::new(4.0, 0.0, 0.0);
    let target = ob1 + V3::new(10.0, 0.5, 0.0);
    let nbs_near = [NeighbourEstimate {
        id: 2,
        chi: target,
        zeta: V3::new(2.0, 0.0, 0.0),
    }];
    let near = |tick: u64| AgentInput {
        tick,
        t: tick as f64 * sc.dt,
        p: p_near,
        v: v_near,
        leader: Some(LeaderState {
            p: target,
            v: V3::new(2.0, 0.0, 0.0),
            a: V3::zeros(),
        }),
        neighbours: &nbs_near,
        obstacles: obs,
        peers,
    };
    // The controller starts with χ(0) = target (OwnPosition init with
    // p_1(0) = target + p_1^*), so u_n drives it towards the target, through
    // the obstacle.
    let mut sc_near = sc.clone();
    sc_near.followers[0].p0 = (target + V3::from(sc.followers[0].offset)).into();
    sc_near.followers[0].v0 = v_near.into();
    let mut warm = Controller::new(&sc_near, 0);
    warm.step(&near(0));
    let out = warm.clone().step(&near(1));
    assert!(solved(out.qp.status), "case (b) must solve the QP: {out:?}");
    println!("case (b): the QP is {:?}", out.qp.status);
    // Steady state, as in an agent: one controller stepped tick after tick
    // (its observers move on, the geometry stays), so the QP's clarabel
    // solver is kept and only takes new data (`qp::Solvers`).
    let mut steady = warm.clone();
    let tick = std::cell::Cell::new(1);
    let steady_step = |ctrl: &mut Controller| {
        let out = ctrl.step(&near(tick.get()));
        tick.set(tick.get() + 1);
        out
    };
    c.bench_function("control_step/active_barrier", |b| {
        b.iter(|| black_box(steady_step(black_box(&mut steady))))
    });
    let kept_solving = (0..1000)
        .filter(|_| solved(steady_step(&mut steady).qp.status))
        .count();
    assert_eq!(
        kept_solving,
        1000,
        "case (b) left the barrier after {} ticks",
        tick.get()
    );
    // Cold: a fresh clone every call (it keeps no solver), so each call also
    // sets clarabel up: the first tick a barrier binds.
    c.bench_function("control_step/active_barrier_cold", |b| {
        b.iter_batched_ref(
            || warm.clone(),
            |ctrl| black_box(ctrl.step(black_box(&near(1)))),
            BatchSize::SmallInput,
        )
    });
    tail_latency(
        "control_step/active_barrier",
        20_000,
        || (),
        |()| {
            black_box(steady_step(&mut steady));
        },
    );
    tail_latency(
        "control_step/active_barrier_cold",
        20_000,
        || warm.clone(),
        |mut ctrl| {
            black_box(ctrl.step(black_box(&near(1))));
        },
    );
    assert!(
        solved(steady_step(&mut steady).qp.status),
        "case (b) left the barrier after {} ticks",
        tick.get()
    );
    (p_near, v_near, out.u_nominal)
}

/// The QP found its optimum (in closed form or with clarabel).
fn solved(s: QpStatus) -> bool {
    matches!(s, QpStatus::Projected | QpStatus::Solved)
}

/// (c) the bare QP of case (b): 12 rows (6 obstacles), u_n from (b).
fn bare_qp(
    c: &mut Criterion,
    sc: &scenario::Scenario,
    obs: &[ObstacleState],
    p_near: V3,
    v_near: V3,
    u_n: V3,
) {
    let gamma = V3::from(sc.followers[0].gamma_diag());
    let poles = Poles {
        lambda1: sc.safety.lambda1,
        lambda2: sc.safety.lambda2,
    };
    let rows: Vec<_> = obs
        .iter()
        .flat_map(|o| {
            robust_rows(
                &p_near,
                &v_near,
                &gamma,
                o,
                poles,
                sc.safety.delta1,
                sc.safety.delta2,
            )
        })
        .collect();
    let mut filter = SafetyFilter::new(V3::from(sc.safety.u_max), sc.safety.slack_weight);
    let status = filter.filter(&u_n, &rows).report.status;
    assert!(solved(status), "{status:?}");
    println!("case (c): the QP is {status:?}");
    c.bench_function("qp/solve_12_rows", |b| {
        b.iter(|| black_box(filter.filter(black_box(&u_n), black_box(&rows))))
    });
    // (d) one binding row (a UAV near one obstacle), which the closed form
    // answers: the normal of case (c)'s most violated row, its bound set
    // 0.1 beyond a nominal input well inside the box (in case (c) the box
    // binds too, which takes clarabel).
    let Some(worst) = rows
        .iter()
        .copied()
        .min_by(|a, b| a.margin(&u_n).total_cmp(&b.margin(&u_n)))
    else {
        return;
    };
    let u_in = 0.5 * clamp_box(&u_n, &filter.u_max());
    let one = [Row {
        g: worst.g,
        c: worst.g.dot(&u_in) + 0.1 * worst.g.norm(),
    }];
    let status = filter.filter(&u_in, &one).report.status;
    assert_eq!(status, QpStatus::Projected, "case (d)");
    c.bench_function("qp/one_binding_row", |b| {
        b.iter(|| black_box(filter.filter(black_box(&u_in), black_box(&one))))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
