//! Closed-loop tests with a tiny in-test simulator of (3) (RK4 at the tick,
//! zero-order hold, no IPC, one-tick delay on neighbour estimates).

use crate::distributed_observer::{self, DistributedObserver};
use crate::disturbance_observer::{self, DisturbanceObserver};
use crate::testsupport::*;
use crate::*;
use scenario::{Graph, Leader, Obstacle, Scenario};

/// Whole-swarm simulator: the plant plus one [`Controller`] per follower.
struct Sim {
    sc: Scenario,
    ctrl: Vec<Controller>,
    p: Vec<V3>,
    v: Vec<V3>,
    /// Estimates published at the previous tick.
    est: Vec<(V3, V3)>,
    k: u64,
}

impl Sim {
    fn new(sc: Scenario) -> Self {
        let n = sc.n_followers();
        let ctrl: Vec<Controller> = (0..n).map(|i| Controller::new(&sc, i)).collect();
        let est = ctrl.iter().map(|c| c.estimate()).collect();
        Self {
            p: sc.followers.iter().map(|f| V3::from(f.p0)).collect(),
            v: sc.followers.iter().map(|f| V3::from(f.v0)).collect(),
            sc,
            ctrl,
            est,
            k: 0,
        }
    }

    fn t(&self) -> f64 {
        self.k as f64 * self.sc.dt
    }

    /// One tick; returns the outputs of every agent.
    fn tick(&mut self) -> Vec<AgentOutput> {
        let t = self.t();
        let dt = self.sc.dt;
        let n = self.sc.n_followers();
        let (p0, v0, _) = leader_state(&self.sc.leader, t);
        let obstacles: Vec<ObstacleState> = self
            .sc
            .obstacles
            .iter()
            .map(|o| {
                let (p, v, a) = obstacle_state(o, t);
                ObstacleState {
                    p,
                    v,
                    a,
                    radius: o.radius,
                }
            })
            .collect();
        let peers: Vec<FollowerState> = (0..n)
            .map(|id| FollowerState {
                p: self.p[id],
                v: self.v[id],
            })
            .collect();
        let mut outs = Vec::with_capacity(n);
        for i in 0..n {
            let neighbours: Vec<NeighbourEstimate> = self
                .sc
                .graph
                .neighbours(i)
                .into_iter()
                .map(|j| NeighbourEstimate {
                    id: j,
                    chi: self.est[j].0,
                    zeta: self.est[j].1,
                })
                .collect();
            let input = AgentInput {
                tick: self.k,
                t,
                p: self.p[i],
                v: self.v[i],
                leader: self.sc.graph.has_leader_edge(i).then_some(LeaderState {
                    p: p0,
                    v: v0,
                    a: V3::zeros(),
                }),
                neighbours: &neighbours,
                obstacles: &obstacles,
                peers: &peers,
            };
            outs.push(self.ctrl[i].step(&input));
        }
        for (i, out) in outs.iter().enumerate() {
            self.est[i] = (out.chi, out.zeta);
            let gamma = V3::from(self.sc.followers[i].gamma_diag());
            let d = self.sc.disturbance.clone();
            let theta = move |tt: f64| disturbance(&d, i, tt);
            let (p, v) = rk4_step(self.p[i], self.v[i], gamma, out.u, t, dt, &theta);
            self.p[i] = p;
            self.v[i] = v;
        }
        self.k += 1;
        outs
    }

    /// max_i |p_i − (p_0 + p_i*)| against the true leader.
    fn max_err(&self) -> f64 {
        let (p0, _, _) = leader_state(&self.sc.leader, self.t());
        (0..self.sc.n_followers())
            .map(|i| (self.p[i] - p0 - V3::from(self.sc.followers[i].offset)).norm())
            .fold(0.0, f64::max)
    }

    fn min_h(&self) -> f64 {
        let mut m = f64::INFINITY;
        for o in &self.sc.obstacles {
            let (po, _, _) = obstacle_state(o, self.t());
            for p in &self.p {
                m = m.min((p - po).norm_squared() - o.radius * o.radius);
            }
        }
        m
    }
}

fn inf_norm(v: &V3) -> f64 {
    v.amax()
}

#[test]
fn disturbance_observer_converges_within_bound_15() {
    let sc = paper_scenario();
    let g = sc.disturbance_observer;
    let t_bound = disturbance_observer::fixed_time_bound(&g);
    let dt = 1e-3;
    let gamma = V3::repeat(-0.01);
    for (case, off) in [
        V3::new(0.5, 2.0, -3.0),
        V3::new(2.0, -3.0, 0.5),
        V3::new(-3.0, 0.5, 2.0),
    ]
    .into_iter()
    .enumerate()
    {
        let d = sc.disturbance.clone();
        let theta = move |t: f64| off + disturbance(&d, 1, t);
        let u_of = |t: f64| V3::new(t.sin(), (2.0 * t).cos(), 0.5 * (0.7 * t).sin());
        let mut dobs = DisturbanceObserver::new(g, gamma);
        let (mut p, mut v) = (V3::zeros(), V3::new(0.1, -0.15, 0.17));
        let mut u_prev = V3::zeros();
        let steps = ((t_bound + 10.0) / dt) as usize;
        let mut err_at_t1 = f64::NAN;
        let mut worst_after = 0.0f64;
        for k in 0..=steps {
            let t = k as f64 * dt;
            let th_hat = dobs.step(v, u_prev, dt);
            let err = inf_norm(&(th_hat - theta(t)));
            if k == 1 {
                err_at_t1 = err;
            }
            if t >= t_bound {
                worst_after = worst_after.max(err);
            }
            let u = u_of(t);
            (p, v) = rk4_step(p, v, gamma, u, t, dt, &theta);
            u_prev = u;
        }
        let _ = p;
        eprintln!("DO case {case}: worst after T(15)={t_bound:.2}s: {worst_after:.2e}");
        assert!(
            err_at_t1 > 0.5,
            "case {case}: the test must start far away ({err_at_t1})"
        );
        assert!(
            worst_after < 0.05,
            "case {case}: |Θ̂−Θ|∞ = {worst_after} after T(15) = {t_bound:.2} s"
        );
    }
}

#[test]
fn distributed_observer_converges_within_bound_17() {
    let sc = paper_scenario();
    let n = 4;
    let t_bound = distributed_observer::fixed_time_bound(&sc.observer, &sc.graph, n).unwrap();
    let dt = sc.dt;
    let nbrs: Vec<Vec<usize>> = (0..n).map(|i| sc.graph.neighbours(i)).collect();
    let dirs = [
        V3::new(1.0, -1.0, 0.5),
        V3::new(-0.5, 1.0, 1.0),
        V3::new(1.0, 0.3, -1.0),
        V3::new(-1.0, -1.0, -0.2),
    ];
    for scale in [1.0, 10.0, 50.0] {
        let (p00, _, _) = leader_state(&sc.leader, 0.0);
        let mut obs: Vec<DistributedObserver> = (0..n)
            .map(|i| DistributedObserver::new(sc.observer, p00 + scale * dirs[i], V3::zeros()))
            .collect();
        let steps = ((t_bound + 10.0) / dt) as usize;
        let mut worst_after = 0.0f64;
        let mut first_ok = None;
        for k in 0..=steps {
            let t = k as f64 * dt;
            let (p0, v0, _) = leader_state(&sc.leader, t);
            let err = obs
                .iter()
                .map(|o| {
                    let (c, z) = o.estimate();
                    inf_norm(&(c - p0)).max(inf_norm(&(z - v0)))
                })
                .fold(0.0, f64::max);
            if t >= t_bound {
                worst_after = worst_after.max(err);
            }
            if err < 0.01 && first_ok.is_none() {
                first_ok = Some(t);
            }
            // Synchronous update: every agent sees the others' tick-k values.
            let snapshot: Vec<(V3, V3)> = obs.iter().map(|o| o.estimate()).collect();
            for i in 0..n {
                let leader = sc.graph.has_leader_edge(i).then_some((p0, v0));
                let it = nbrs[i].iter().map(|&j| snapshot[j]);
                obs[i].step(it, leader, dt);
            }
        }
        eprintln!("observer offset {scale}: T(17)={t_bound:.1}s first<0.01 at {first_ok:?}, worst after {worst_after:.2e}");
        assert!(
            worst_after < 0.01,
            "offset {scale} m: error {worst_after} after T(17) = {t_bound:.1} s (first below 0.01 at {first_ok:?})"
        );
    }
}

#[test]
fn closed_loop_tracks_within_bounds_17_plus_29() {
    let mut sc = paper_scenario();
    sc.obstacles.clear();
    let omega = 0.5;
    let t17 = distributed_observer::fixed_time_bound(&sc.observer, &sc.graph, 4).unwrap();
    let t29 = formation::fixed_time_bound(&sc.control, omega).unwrap();
    let t_bound = t17 + t29;
    let mut sim = Sim::new(sc);
    let mut max_err_early = 0.0f64;
    let mut worst_after = 0.0f64;
    let t_end = t_bound + 5.0;
    while sim.t() < t_end {
        let e = sim.max_err();
        if sim.t() < 1.0 {
            max_err_early = max_err_early.max(e);
        }
        if sim.t() >= t_bound {
            worst_after = worst_after.max(e);
        }
        let outs = sim.tick();
        for o in &outs {
            assert!(o.u.iter().all(|x| x.is_finite()));
            assert_eq!(o.qp.status, QpStatus::Skipped);
        }
    }
    eprintln!("closed loop: T={t_bound:.1}s worst err after {worst_after:.3e}");
    assert!(max_err_early > 1.0, "must start out of formation");
    assert!(
        worst_after < 0.1,
        "tracking error {worst_after} m after T(17)+T(29) = {t_bound:.1} s"
    );
}

/// One follower, leader flying along +x, a static obstacle on the way.
fn collision_course(safety: bool) -> Scenario {
    let mut sc = paper_scenario();
    sc.followers.truncate(1);
    sc.followers[0].p0 = [0.0, 0.0, 0.0];
    sc.followers[0].v0 = [2.0, 0.0, 0.0];
    sc.followers[0].offset = [0.0, 0.0, 0.0];
    sc.leader = Leader::ConstantVelocity {
        p0: [0.0, 0.0, 0.0],
        velocity: [2.0, 0.0, 0.0],
    };
    sc.graph = Graph {
        leader_edges: vec![0],
        edges: vec![],
    };
    sc.obstacles = vec![Obstacle {
        position: [vec![20.0], vec![0.3], vec![0.0]],
        radius: 3.0,
    }];
    sc.safety.enabled = safety;
    sc
}

#[test]
fn ecbf_keeps_h_positive_and_unfiltered_run_collides() {
    for safety in [true, false] {
        let mut sim = Sim::new(collision_course(safety));
        let mut min_h = f64::INFINITY;
        let mut solves = 0;
        while sim.t() < 20.0 {
            let outs = sim.tick();
            min_h = min_h.min(sim.min_h());
            if matches!(
                outs[0].qp.status,
                QpStatus::Projected | QpStatus::Solved | QpStatus::Relaxed
            ) {
                solves += 1;
            }
            assert!(outs[0].u.iter().all(|x| x.is_finite()));
        }
        if safety {
            assert!(min_h > 0.0, "filter on: min h = {min_h}");
            assert!(solves > 10, "the barrier must have been active ({solves})");
            assert!(sim.ctrl[0].obstacle_poles(0).is_some());
        } else {
            assert!(min_h < 0.0, "filter off must collide: min h = {min_h}");
        }
    }
}

#[test]
fn ecbf_avoids_a_moving_obstacle_crossing_the_path() {
    let mut sc = collision_course(true);
    // Obstacle coming towards the follower, accelerating (quadratic in t).
    sc.obstacles = vec![Obstacle {
        position: [vec![40.0, -1.0, -0.02], vec![0.5], vec![0.0, 0.0, 0.001]],
        radius: 3.0,
    }];
    let mut sim = Sim::new(sc.clone());
    let mut min_h = f64::INFINITY;
    while sim.t() < 25.0 {
        sim.tick();
        min_h = min_h.min(sim.min_h());
    }
    assert!(min_h > 0.0, "moving obstacle: min h = {min_h}");
    sc.safety.enabled = false;
    let mut sim = Sim::new(sc);
    let mut min_h = f64::INFINITY;
    while sim.t() < 25.0 {
        sim.tick();
        min_h = min_h.min(sim.min_h());
    }
    assert!(min_h < 0.0, "unfiltered must collide: {min_h}");
}

/// Everything except the wall-clock solve time, as bits.
fn fingerprint(o: &AgentOutput) -> Vec<u64> {
    let mut f = Vec::new();
    for v in [o.u, o.u_nominal, o.chi, o.zeta, o.theta_hat] {
        f.extend(v.iter().map(|x| x.to_bits()));
    }
    f.push(o.qp.status as u64);
    f.push(o.qp.active_rows as u64);
    f.push(o.qp.rows as u64);
    f
}

#[test]
fn identical_runs_are_bit_identical() {
    for sc in [collision_course(true), paper_scenario()] {
        let run = |sc: &Scenario| {
            let mut sim = Sim::new(sc.clone());
            let mut prints = Vec::new();
            for _ in 0..3000 {
                for o in sim.tick() {
                    prints.push(fingerprint(&o));
                }
            }
            (prints, sim.p.clone())
        };
        let (a, pa) = run(&sc);
        let (b, pb) = run(&sc);
        assert_eq!(a.len(), b.len());
        assert!(a == b, "outputs differ between identical runs");
        assert!(pa.iter().zip(&pb).all(|(x, y)| x
            .iter()
            .zip(y.iter())
            .all(|(p, q)| p.to_bits() == q.to_bits())));
    }
    // And the collision course actually exercised the QP in that window.
    let mut sim = Sim::new(collision_course(true));
    let solved = (0..8000)
        .filter(|_| {
            matches!(
                sim.tick()[0].qp.status,
                QpStatus::Projected | QpStatus::Solved
            )
        })
        .count();
    assert!(solved > 0);
}

#[test]
fn non_finite_and_foreign_inputs_are_rejected_and_counted() {
    let sc = paper_scenario();
    // Follower 2 (0-based) has neighbours 0 and 1.
    let mut c = Controller::new(&sc, 2);
    let good = c.clone();
    let p = V3::from(sc.followers[2].p0);
    let v = V3::from(sc.followers[2].v0);
    let nb_ok = NeighbourEstimate {
        id: 0,
        chi: V3::new(30.0, 60.0, 0.0),
        zeta: V3::zeros(),
    };
    let nb_nan = NeighbourEstimate {
        id: 1,
        chi: V3::new(f64::NAN, 0.0, 0.0),
        zeta: V3::zeros(),
    };
    let nb_foreign = NeighbourEstimate {
        id: 3,
        chi: V3::zeros(),
        zeta: V3::zeros(),
    };
    let input = |nbs: &'static [NeighbourEstimate]| AgentInput {
        tick: 0,
        t: 0.0,
        p,
        v,
        leader: None,
        neighbours: nbs,
        obstacles: &[],
        peers: &[],
    };
    let nbs: &'static [NeighbourEstimate] =
        Box::leak(vec![nb_ok, nb_nan, nb_foreign, nb_ok].into_boxed_slice());
    let out = c.step(&input(nbs));
    assert_eq!(c.rejected_inputs(), 3);
    assert!(fingerprint(&out).len() == 18);
    for v in [out.u, out.u_nominal, out.chi, out.zeta, out.theta_hat] {
        assert!(v.iter().all(|x| x.is_finite()));
    }
    // Same as a controller that only saw the valid neighbour.
    let mut g = good;
    let only: &'static [NeighbourEstimate] = Box::leak(vec![nb_ok].into_boxed_slice());
    let out2 = g.step(&input(only));
    assert_eq!(fingerprint(&out), fingerprint(&out2));
    assert_eq!(g.rejected_inputs(), 0);
    // Non-finite own state: tick skipped, finite output, counted.
    let bad = AgentInput {
        p: V3::new(f64::INFINITY, 0.0, 0.0),
        ..input(only)
    };
    let before = c.estimate();
    let out = c.step(&bad);
    assert_eq!(out.qp.status, QpStatus::Failed);
    assert!(out.u.iter().all(|x| x.is_finite()));
    assert_eq!(c.estimate(), before);
    assert_eq!(c.rejected_inputs(), 4);
}

#[test]
fn extreme_but_finite_inputs_give_finite_outputs() {
    let sc = paper_scenario();
    let mut c = Controller::new(&sc, 0);
    let obstacles = [ObstacleState {
        p: V3::new(1e6, -1e6, 1e6),
        v: V3::new(1e3, 0.0, 0.0),
        a: V3::zeros(),
        radius: 5.0,
    }];
    for k in 0..50 {
        let s = if k % 2 == 0 { 1e150 } else { -1e150 };
        let nbs = [NeighbourEstimate {
            id: 2,
            chi: V3::repeat(s),
            zeta: V3::repeat(-s),
        }];
        let input = AgentInput {
            tick: k,
            t: k as f64 * 1e-3,
            p: V3::repeat(s * 1e-100),
            v: V3::repeat(1e100),
            leader: Some(LeaderState {
                p: V3::repeat(1e200),
                v: V3::repeat(-1e200),
                a: V3::zeros(),
            }),
            neighbours: &nbs,
            obstacles: &obstacles,
            peers: &[],
        };
        let out = c.step(&input);
        for v in [out.u, out.u_nominal, out.chi, out.zeta, out.theta_hat] {
            assert!(v.iter().all(|x| x.is_finite()), "tick {k}: {out:?}");
        }
        assert!(out.u.iter().all(|x| x.abs() <= 15.0));
    }
}
