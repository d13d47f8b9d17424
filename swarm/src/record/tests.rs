use super::*;
use dynamics::test_support::scenario_with;
use scenario::{Leader, Obstacle, Scenario};
use state::{FollowerState, LeaderState, ObstacleState, QpReport};

/// `n` followers, a leader parked at the origin (offsets 0), the given
/// static obstacles `(centre, d_ob)`, decimation and duration.
fn tiny(n: usize, obstacles: &[([f64; 3], f64)], decimation: u32, duration: f64) -> Scenario {
    let mut sc = scenario_with(n, 1.0, 1);
    sc.duration = duration;
    sc.decimation = decimation;
    sc.leader = Leader::ConstantVelocity {
        p0: [0.0; 3],
        velocity: [0.0; 3],
    };
    for f in &mut sc.followers {
        f.offset = [0.0; 3];
    }
    sc.obstacles = obstacles
        .iter()
        .map(|&(c, r)| Obstacle {
            position: [vec![c[0]], vec![c[1]], vec![c[2]]],
            radius: r,
        })
        .collect();
    sc
}

fn world(sc: &Scenario, tick: u64, ps: &[[f64; 3]]) -> World {
    let t = tick as f64 * sc.dt;
    World {
        tick,
        t,
        leader: LeaderState {
            p: V3::zeros(),
            v: V3::zeros(),
            a: V3::zeros(),
        },
        followers: ps
            .iter()
            .map(|&p| FollowerState {
                p: V3::from(p),
                v: V3::new(0.25, -0.5, 1.0),
            })
            .collect(),
        obstacles: sc
            .obstacles
            .iter()
            .map(|o| ObstacleState {
                p: V3::new(o.position[0][0], o.position[1][0], o.position[2][0]),
                v: V3::zeros(),
                a: V3::zeros(),
                radius: o.radius,
            })
            .collect(),
    }
}

fn report(u: [f64; 3], status: QpStatus, solve_us: f64) -> AgentOutput {
    AgentOutput {
        u: V3::from(u),
        u_nominal: V3::new(1.0, 2.0, 3.0),
        chi: V3::zeros(),
        zeta: V3::zeros(),
        theta_hat: V3::zeros(),
        qp: QpReport {
            status,
            solve_us,
            active_rows: 0,
            rows: 0,
        },
    }
}

fn lines(buf: &[u8]) -> Vec<String> {
    String::from_utf8(buf.to_vec())
        .expect("utf8")
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn header_and_row_format() {
    let sc = tiny(1, &[([0.0, 0.0, 0.0], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut buf = Vec::new();
    let mut rec = Recorder::new(&sc, &mut buf).expect("recorder");
    let w = world(&sc, 0, &[[3.0, 0.0, -4.0]]);
    rec.record(
        &w,
        &plant,
        &[Some(report([0.5, -1.25, 2.0], QpStatus::Skipped, 0.0))],
    )
    .expect("record");
    rec.finish().expect("finish");
    let l = lines(&buf);
    assert_eq!(
        l[0],
        "tick,t,agent,px,py,pz,vx,vy,vz,ux,uy,uz,unx,uny,unz,err,h_min,status"
    );
    assert_eq!(
        l[1],
        "0,0.000000,1,3.000000,0.000000,-4.000000,0.250000,-0.500000,1.000000,\
         0.500000,-1.250000,2.000000,1.000000,2.000000,3.000000,5.000000,24.000000,ok"
    );
    assert_eq!(l.len(), 2);
}

#[test]
fn missing_and_non_finite_inputs_and_no_obstacles() {
    let sc = tiny(2, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut buf = Vec::new();
    let mut rec = Recorder::new(&sc, &mut buf).expect("recorder");
    let mut bad = report([f64::NAN, 1.0, 1.0], QpStatus::Disabled, 0.0);
    bad.u_nominal = V3::new(f64::NAN, 0.0, 0.0);
    let w = world(&sc, 0, &[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]);
    rec.record(&w, &plant, &[None, Some(bad)]).expect("record");
    let m = rec.finish().expect("finish");
    let l = lines(&buf);
    let f1: Vec<&str> = l[1].split(',').collect();
    let f2: Vec<&str> = l[2].split(',').collect();
    assert_eq!(f1.len(), 18);
    assert_eq!(&f1[9..15], ["0.000000"; 6]); // no report: u = u_n = 0
    assert_eq!(&f2[9..12], ["0.000000"; 3]); // rejected u: the plant applies 0
    assert_eq!(f2[12], "NaN"); // u_n as sent
    assert_eq!(f1[16], "inf");
    assert_eq!(m.safety.min_h, None);
    assert_eq!(
        m.safety.min_h_per_agent_obstacle,
        vec![Vec::<Option<f64>>::new(); 2]
    );
    assert_eq!(m.qp.missing, 1);
    assert_eq!(m.qp.disabled, 1);
    assert!(m.non_finite_values >= 2, "{}", m.non_finite_values);
    assert_eq!(m.safety.min_inter_agent_distance, Some(1.0));
    assert_eq!(m.safety.min_inter_agent_pair, Some([1, 2]));
}

#[test]
fn decimation_selects_ticks_but_metrics_use_all() {
    let sc = tiny(2, &[([0.0, 0.0, 0.0], 1.0)], 3, 10.0);
    let plant = Plant::new(&sc);
    let mut buf = Vec::new();
    let mut rec = Recorder::new(&sc, &mut buf).expect("recorder");
    for k in 0..10u64 {
        // Follower 1 dips inside the obstacle only at tick 4 (not written).
        let x = if k == 4 { 0.5 } else { 2.0 };
        let w = world(&sc, k, &[[x, 0.0, 0.0], [0.0, 5.0, 0.0]]);
        rec.record(&w, &plant, &[None, None]).expect("record");
    }
    let m = rec.finish().expect("finish");
    let l = lines(&buf);
    let ticks: Vec<(u64, usize)> = l[1..]
        .iter()
        .map(|r| {
            let mut it = r.split(',');
            let tick = it.next().and_then(|s| s.parse().ok()).expect("tick");
            let agent = it.nth(1).and_then(|s| s.parse().ok()).expect("agent");
            (tick, agent)
        })
        .collect();
    assert_eq!(
        ticks,
        vec![
            (0, 1),
            (0, 2),
            (3, 1),
            (3, 2),
            (6, 1),
            (6, 2),
            (9, 1),
            (9, 2)
        ]
    );
    assert_eq!(m.rows_written, 8);
    assert_eq!(m.ticks_recorded, 10);
    assert_eq!(m.safety.violations, 1);
    assert_eq!(m.safety.min_h, Some(0.25 - 1.0));
    assert_eq!(m.safety.min_h_time_s[0][0], Some(4.0));
}

#[test]
fn safety_metrics_on_hand_made_run() {
    // 2 followers, 2 obstacles; known positions -> known h.
    let sc = tiny(
        2,
        &[([0.0, 0.0, 0.0], 1.0), ([10.0, 0.0, 0.0], 2.0)],
        1,
        10.0,
    );
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let path1 = [
        [3.0, 0.0, 0.0],
        [0.5, 0.0, 0.0],
        [0.0, 0.9, 0.0],
        [9.0, 0.0, 0.0],
    ];
    let path2 = [
        [10.0, 3.0, 0.0],
        [10.0, 2.5, 0.0],
        [6.0, 0.0, 0.0],
        [6.0, 0.0, 0.0],
    ];
    for k in 0..4 {
        let w = world(&sc, k as u64, &[path1[k], path2[k]]);
        rec.record(&w, &plant, &[None, None]).expect("record");
    }
    let m = rec.finish().expect("finish");
    let s = &m.safety;
    // Follower 1 vs obstacle 1: h = 8, -0.75, -0.19, 80 -> min -0.75 at t=1.
    // Follower 1 vs obstacle 2: h = 45, 86.25, 96.81, -3 -> min -3 at t=3.
    // Follower 2 vs obstacle 1: 109 - 1, 106.25 - 1, 35, 35 -> 35 at t=2 (first).
    // Follower 2 vs obstacle 2: 9-4, 6.25-4, 16-4, 12 -> 2.25 at t=1.
    let expect = [[-0.75, -3.0], [35.0, 2.25]];
    for (i, row) in expect.iter().enumerate() {
        for (k, &want) in row.iter().enumerate() {
            let got = s.min_h_per_agent_obstacle[i][k].expect("finite h");
            assert!((got - want).abs() < 1e-12, "[{i}][{k}] {got} vs {want}");
        }
    }
    let some = |r: [f64; 2]| r.map(Some).to_vec();
    assert_eq!(s.min_h_time_s, vec![some([1.0, 3.0]), some([2.0, 1.0])]);
    assert_eq!(s.min_h, Some(-3.0));
    // Negative h: (t1, f1, ob1), (t2, f1, ob1), (t3, f1, ob2).
    assert_eq!(s.violations, 3);
    assert_eq!(s.violating_ticks, 3);
    // Pair distance: |(3,0)-(10,3)|, |(0.5,0)-(10,2.5)|, |(0,0.9)-(6,0)|, 3 -> 3 at t=3.
    assert_eq!(s.min_inter_agent_distance, Some(3.0));
    assert_eq!(s.min_inter_agent_time_s, Some(3.0));
}

#[test]
fn one_follower_has_no_inter_agent_distance() {
    let sc = tiny(1, &[([0.0, 0.0, 0.0], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    rec.record(&world(&sc, 0, &[[2.0, 0.0, 0.0]]), &plant, &[None])
        .expect("record");
    let m = rec.finish().expect("finish");
    assert_eq!(m.safety.min_inter_agent_distance, None);
    assert_eq!(m.safety.min_h, Some(3.0));
    let json = serde_json::to_string(&m).expect("json");
    assert!(json.contains("\"min_inter_agent_distance\":null"), "{json}");
}

#[test]
fn tracking_settle_first_and_since() {
    let sc = tiny(2, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    // max_i err per tick: 0.5, 0.05, 0.2, 0.05, 0.01, 0.099
    let errs = [
        (0.5, 0.01),
        (0.05, 0.0),
        (0.0, 0.2),
        (0.05, 0.04),
        (0.01, 0.0),
        (0.0, 0.099),
    ];
    for (k, &(e1, e2)) in errs.iter().enumerate() {
        let w = world(&sc, k as u64, &[[e1, 0.0, 0.0], [0.0, 0.0, e2]]);
        rec.record(&w, &plant, &[None, None]).expect("record");
    }
    let m = rec.finish().expect("finish");
    assert_eq!(m.tracking.settle_time_s, Some(1.0));
    assert_eq!(m.tracking.settled_since_s, Some(3.0));
    assert_eq!(m.tracking.final_error_m, Some(0.099));
    assert_eq!(m.tracking.max_error_m, Some(0.5));
    assert_eq!(m.tracking.max_error_time_s, Some(0.0));
    // Reports were all None: observers never settle.
    assert_eq!(m.observer, SettleMetric::default());
    assert_eq!(m.disturbance_observer, SettleMetric::default());
}

#[test]
fn never_settled_is_null() {
    let sc = tiny(1, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    for k in 0..3 {
        rec.record(&world(&sc, k, &[[1.0, 0.0, 0.0]]), &plant, &[None])
            .expect("record");
    }
    let m = rec.finish().expect("finish");
    assert_eq!(m.tracking.settle_time_s, None);
    assert_eq!(m.tracking.settled_since_s, None);
}

#[test]
fn observer_and_disturbance_observer_settle() {
    let sc = tiny(2, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    for k in 0..5u64 {
        let w = world(&sc, k, &[[0.0; 3], [0.0; 3]]);
        let mut reps = [0usize, 1].map(|i| {
            let mut r = report([0.0; 3], QpStatus::Skipped, 0.0);
            // Leader is at rest at the origin. Observer error 0.02 at tick 0,
            // 0.005 afterwards; follower 2's ς is off at tick 2.
            let e = if k == 0 { 0.02 } else { 0.005 };
            r.chi = V3::new(e, -e, 0.0);
            r.zeta = V3::new(0.0, 0.0, if k == 2 && i == 1 { 0.011 } else { 0.0 });
            // DO: exact Θ from tick 3 on, off by 0.06 before.
            let theta = plant.disturbance(i, w.t);
            r.theta_hat = theta + V3::new(0.0, if k < 3 { 0.06 } else { 0.049 }, 0.0);
            Some(r)
        });
        if k == 4 {
            reps[0] = None; // a dead agent breaks "every follower settled"
        }
        rec.record(&w, &plant, &reps).expect("record");
    }
    let m = rec.finish().expect("finish");
    assert_eq!(m.observer.settle_time_s, Some(1.0));
    assert_eq!(m.observer.settled_since_s, None);
    assert_eq!(m.disturbance_observer.settle_time_s, Some(3.0));
    assert_eq!(m.disturbance_observer.settled_since_s, None);
}

#[test]
fn qp_counts_and_percentiles() {
    let sc = tiny(1, &[], 1, 1000.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let mut k = 0;
    let mut rec_one = |rec: &mut Recorder<_>, r: Option<AgentOutput>| {
        rec.record(&world(&sc, k, &[[0.0; 3]]), &plant, &[r])
            .expect("record");
        k += 1;
    };
    // 100 solves taking 1..=100 µs, 3 relaxed at 200 µs, 1 failed at 500 µs.
    for us in 1..=100 {
        rec_one(
            &mut rec,
            Some(report([0.0; 3], QpStatus::Solved, us as f64)),
        );
    }
    for _ in 0..3 {
        rec_one(&mut rec, Some(report([0.0; 3], QpStatus::Relaxed, 200.0)));
    }
    rec_one(&mut rec, Some(report([0.0; 3], QpStatus::Failed, 500.0)));
    for _ in 0..7 {
        rec_one(&mut rec, Some(report([0.0; 3], QpStatus::Skipped, 0.0)));
    }
    rec_one(&mut rec, Some(report([0.0; 3], QpStatus::Disabled, 0.0)));
    rec_one(&mut rec, None);
    let q = rec.finish().expect("finish").qp;
    assert_eq!((q.solves, q.infeasible), (104, 4));
    assert_eq!(
        (q.solved, q.relaxed, q.failed, q.skipped, q.disabled, q.missing),
        (100, 3, 1, 7, 1, 1)
    );
    assert!(
        (q.solve_us_p50 - 52.0).abs() < 0.1,
        "p50 {}",
        q.solve_us_p50
    );
    assert!(
        (q.solve_us_p99 - 200.0).abs() < 0.5,
        "p99 {}",
        q.solve_us_p99
    );
    assert!(
        (q.solve_us_max - 500.0).abs() < 0.5,
        "max {}",
        q.solve_us_max
    );
}

#[test]
fn no_solves_gives_zero_percentiles() {
    let sc = tiny(1, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let r = Some(report([0.0; 3], QpStatus::Skipped, 0.0));
    rec.record(&world(&sc, 0, &[[0.0; 3]]), &plant, &[r])
        .expect("record");
    let q = rec.finish().expect("finish").qp;
    assert_eq!((q.solves, q.solve_us_p50, q.solve_us_p99), (0, 0.0, 0.0));
}

#[test]
fn shape_and_order_errors() {
    let sc = tiny(2, &[([0.0; 3], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let w = world(&sc, 5, &[[3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]);
    let e = rec.record(&w, &plant, &[None]).expect_err("short reports");
    assert!(
        matches!(
            e,
            RecordError::Shape {
                what: "reports",
                expected: 2,
                got: 1
            }
        ),
        "{e}"
    );
    let mut w1 = w.clone();
    w1.followers.pop();
    assert!(matches!(
        rec.record(&w1, &plant, &[None, None]),
        Err(RecordError::Shape { .. })
    ));
    rec.record(&w, &plant, &[None, None]).expect("record");
    let e = rec
        .record(&w, &plant, &[None, None])
        .expect_err("same tick twice");
    assert!(
        matches!(e, RecordError::TickOrder { last: 5, got: 5 }),
        "{e}"
    );
}

#[test]
fn a_large_swarm_shares_the_series_budget() {
    assert_eq!(series_samples(1), SERIES_SAMPLES);
    assert_eq!(series_samples(8), SERIES_SAMPLES);
    assert_eq!(series_samples(16), 1500);
    assert_eq!(series_samples(32), 750);
    assert_eq!(series_samples(64), SERIES_SAMPLES_MIN);
    assert_eq!(series_samples(0), SERIES_SAMPLES, "no division by zero");
}

#[test]
fn series_stride_and_shapes() {
    // 30 000 ticks -> stride 10 -> samples at ticks 0, 10, ..., 29 990.
    let sc = tiny(
        2,
        &[([0.0; 3], 1.0), ([5.0, 0.0, 0.0], 1.0)],
        1000,
        30_000.0,
    );
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let ps = [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
    let mut w = world(&sc, 0, &ps);
    for k in 0..30_000u64 {
        w.tick = k;
        w.t = k as f64;
        let qp = if k == 15 {
            QpStatus::Solved
        } else {
            QpStatus::Skipped
        };
        let r = Some(report([0.0; 3], qp, 1.0));
        rec.record(&w, &plant, &[r, r]).expect("record");
    }
    let m = rec.finish().expect("finish");
    let s = &m.series;
    assert_eq!(s.stride, 10);
    assert_eq!(s.t.len(), 3000);
    assert_eq!(s.tick[1], 10);
    assert_eq!(s.p.len(), 2);
    assert_eq!(s.p[1].len(), 3000);
    assert_eq!(s.h.len(), 2);
    assert_eq!(s.h[0].len(), 2);
    assert_eq!(s.h[0][1][0], 9.0 - 1.0);
    assert_eq!(s.obstacles[1][0], [5.0, 0.0, 0.0]);
    assert_eq!(s.obstacle_radius, vec![1.0, 1.0]);
    // The QP attempt at tick 15 shows up in the sample at tick 20.
    let active: Vec<usize> = (0..3000).filter(|&j| s.qp_active[0][j]).collect();
    assert_eq!(active, vec![2]);
    assert_eq!(m.rows_written, 60);
}

#[test]
fn metrics_round_trip_through_json() {
    let sc = tiny(2, &[([0.0; 3], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    for k in 0..4 {
        let w = world(&sc, k, &[[2.0, 0.0, k as f64], [0.0, 0.05, 0.0]]);
        let r = Some(report([1.0, 0.0, 0.0], QpStatus::Relaxed, 12.5));
        rec.record(&w, &plant, &[r, None]).expect("record");
    }
    let m = rec.finish().expect("finish");
    let json = serde_json::to_string(&m).expect("serialise");
    let back: RunMetrics = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(back, m);
}

#[test]
fn csv_is_byte_identical_for_identical_runs() {
    // Drive a real plant twice with the same inputs; compare the bytes.
    let run = || {
        let mut sc = scenario_with(4, 0.01, 2);
        sc.duration = 2.0;
        sc.decimation = 7;
        let mut plant = Plant::new(&sc);
        let mut buf = Vec::new();
        let mut rec = Recorder::new(&sc, &mut buf).expect("recorder");
        for k in 0..sc.ticks() {
            let w = plant.world();
            let inputs: Vec<V3> = (0..4)
                .map(|i| V3::new(0.1 * i as f64, -0.2, (k as f64).sin()))
                .collect();
            let reps: Vec<Option<AgentOutput>> = inputs
                .iter()
                .map(|u| {
                    Some(AgentOutput {
                        u: *u,
                        ..report([0.0; 3], QpStatus::Skipped, 0.0)
                    })
                })
                .collect();
            rec.record(&w, &plant, &reps).expect("record");
            plant.step(&inputs);
        }
        let m = rec.finish().expect("finish");
        (buf, m)
    };
    let (a, ma) = run();
    let (b, mb) = run();
    assert_eq!(a, b);
    assert_eq!(ma, mb);
    // 200 ticks, every 7th (0..=196: 29 ticks) x 4 followers + header.
    assert_eq!(lines(&a).len(), 1 + 29 * 4);
    assert_eq!(ma.safety.min_h_per_agent_obstacle.len(), 4);
    assert_eq!(ma.safety.min_h_per_agent_obstacle[0].len(), 6);
}

#[test]
fn applied_input_and_status_are_written() {
    let sc = tiny(2, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut buf = Vec::new();
    let mut rec = Recorder::new(&sc, &mut buf).expect("recorder");
    let w = world(&sc, 0, &[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]);
    let applied = [V3::new(0.25, 0.5, 0.75), V3::new(-1.0, 0.0, 1.0)];
    let status = [FollowerStatus::Hold, FollowerStatus::Dead];
    rec.record_full(&w, &plant, &[None, None], Some(&applied), Some(&status))
        .expect("record");
    rec.finish().expect("finish");
    let l = lines(&buf);
    let f1: Vec<&str> = l[1].split(',').collect();
    let f2: Vec<&str> = l[2].split(',').collect();
    assert_eq!(&f1[9..12], ["0.250000", "0.500000", "0.750000"]);
    assert_eq!(f1[17], "hold");
    assert_eq!(&f2[9..12], ["-1.000000", "0.000000", "1.000000"]);
    assert_eq!(f2[17], "dead");
}

#[test]
fn non_finite_rows_are_counted_and_left_out_of_every_metric() {
    // Obstacle at the origin, d_ob = 1; follower 2 goes NaN at tick 2 and
    // infinite at tick 3, follower 1 stays at h = 3.
    let sc = tiny(2, &[([0.0; 3], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, Vec::new()).expect("recorder");
    let bad = [
        [0.0, 3.0, 0.0],
        [0.0, 2.0, 0.0],
        [f64::NAN, 0.0, 0.0],
        [f64::INFINITY, 0.0, 0.0],
    ];
    for (k, p2) in bad.iter().enumerate() {
        let w = world(&sc, k as u64, &[[2.0, 0.0, 0.0], *p2]);
        rec.record(&w, &plant, &[None, None]).expect("record");
    }
    let m = rec.finish().expect("finish");
    assert_eq!(m.non_finite_rows, 2);
    assert_eq!(m.first_non_finite_tick, Some(2));
    // min h over the finite rows only: follower 2 at tick 1 (h = 4 - 1).
    assert_eq!(m.safety.min_h, Some(3.0));
    assert_eq!(
        m.safety.min_h_per_agent_obstacle,
        vec![vec![Some(3.0)], vec![Some(3.0)]]
    );
    assert_eq!(m.safety.violations, 0);
    // The infinite error is not the maximum; the last tick has no error.
    assert_eq!(m.tracking.max_error_m, Some(3.0));
    assert_eq!(m.tracking.final_error_m, None);
    assert_eq!(m.tracking.settle_time_s, None);
    // Every value is finite or null: the JSON parses back to the same metrics.
    let json = serde_json::to_string(&m).expect("serialise");
    let back: RunMetrics = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(back, m);
}

#[test]
fn a_follower_never_finite_has_null_minima() {
    let sc = tiny(1, &[([0.0; 3], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let w = world(&sc, 0, &[[f64::NAN, 0.0, 0.0]]);
    rec.record(&w, &plant, &[None]).expect("record");
    let m = rec.finish().expect("finish");
    assert_eq!(m.safety.min_h, None);
    assert_eq!(m.safety.min_h_per_agent_obstacle, vec![vec![None]]);
    assert_eq!(m.safety.min_h_time_s, vec![vec![None]]);
    assert_eq!((m.tracking.max_error_m, m.non_finite_rows), (None, 1));
    let json = serde_json::to_string(&m).expect("serialise");
    let back: RunMetrics = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(back, m);
}

#[test]
fn metrics_holding_non_finite_floats_still_parse() {
    let mut m = RunMetrics {
        t_last: f64::NAN,
        ..RunMetrics::default()
    };
    m.qp.solve_us_max = f64::INFINITY;
    m.safety.min_h = Some(f64::NEG_INFINITY);
    m.tracking.max_error_m = Some(f64::NAN);
    m.safety.min_h_per_agent_obstacle = vec![vec![Some(f64::INFINITY), Some(1.0)]];
    m.series.t = vec![0.0, f64::NAN];
    m.series.leader = vec![[f64::INFINITY, 0.0, 1.0]];
    m.series.h = vec![vec![vec![f64::NEG_INFINITY]]];
    let json = serde_json::to_string(&m).expect("serialise");
    let back: RunMetrics = serde_json::from_str(&json).expect("deserialise");
    assert!(back.t_last.is_nan() && back.qp.solve_us_max.is_nan());
    assert_eq!((back.safety.min_h, back.tracking.max_error_m), (None, None));
    assert_eq!(
        back.safety.min_h_per_agent_obstacle,
        vec![vec![None, Some(1.0)]]
    );
    assert!(back.series.t[1].is_nan() && back.series.leader[0][0].is_nan());
    assert_eq!(back.series.leader[0][2], 1.0);
    assert!(back.series.h[0][0][0].is_nan());
}

#[test]
fn the_diverged_tick_is_written_whatever_the_decimation() {
    let sc = tiny(2, &[], 10, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, Vec::new()).expect("recorder");
    let ok = [FollowerStatus::Ok; 2];
    let gone = [FollowerStatus::Ok, FollowerStatus::Diverged];
    for (k, st) in [(0, &ok), (3, &ok), (7, &gone)] {
        let w = world(&sc, k, &[[1.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0]]);
        rec.record_full(&w, &plant, &[None, None], None, Some(st))
            .expect("record");
    }
    let m = rec.finish().expect("finish");
    assert_eq!(m.rows_written, 4, "tick 0 and the diverged tick 7");
}

#[test]
fn a_dead_followers_error_is_left_out_of_the_settle_metrics() {
    // Follower 1 holds its formation point (err 0); follower 2 is 5 m off
    // and its agent is dead from tick 2 on: the swarm settles at tick 2,
    // the largest error is follower 2's 5 m of tick 1 (alive then), and the
    // observers settle once the only follower counted reports settled.
    let sc = tiny(2, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut buf = Vec::new();
    let mut rec = Recorder::new(&sc, &mut buf).expect("recorder");
    let settled = Some(report([0.0; 3], QpStatus::Skipped, 0.0));
    let alive = [FollowerStatus::Ok; 2];
    let dead = [FollowerStatus::Ok, FollowerStatus::Dead];
    for k in 0..5u64 {
        let w = world(&sc, k, &[[0.0; 3], [5.0, 0.0, 0.0]]);
        let st = if k < 2 { &alive } else { &dead };
        let reps = [settled, if k < 2 { settled } else { None }];
        rec.record_full(&w, &plant, &reps, None, Some(st))
            .expect("record");
    }
    let m = rec.finish().expect("finish");
    let t2 = 2.0 * sc.dt;
    assert_eq!(m.tracking.settle_time_s, Some(t2));
    assert_eq!(m.tracking.settled_since_s, Some(t2));
    assert_eq!(m.tracking.final_error_m, Some(0.0));
    assert_eq!(m.tracking.max_error_m, Some(5.0));
    assert_eq!(m.tracking.max_error_time_s, Some(0.0));
    assert_eq!(m.observer.settle_time_s, Some(0.0));
    assert_eq!(m.observer.settled_since_s, Some(0.0));
    // Its rows are written as always, with its error.
    let l = lines(&buf);
    let last: Vec<&str> = l[l.len() - 1].split(',').collect();
    assert_eq!((last[15], last[17]), ("5.000000", "dead"));
}

#[test]
fn a_swarm_whose_agents_are_all_dead_settles_nothing() {
    let sc = tiny(1, &[], 1, 10.0);
    let plant = Plant::new(&sc);
    let mut rec = Recorder::new(&sc, std::io::sink()).expect("recorder");
    let w = world(&sc, 0, &[[0.0; 3]]);
    rec.record_full(&w, &plant, &[None], None, Some(&[FollowerStatus::Dead]))
        .expect("record");
    let m = rec.finish().expect("finish");
    assert_eq!(m.tracking.settle_time_s, None);
    assert_eq!(m.tracking.final_error_m, None);
    assert_eq!(m.tracking.max_error_m, None);
    assert_eq!(m.observer.settle_time_s, None);
    assert_eq!(m.disturbance_observer.settle_time_s, None);
}

/// Without the figures' series, every row and every other metric is the
/// same; only the series is empty.
#[test]
fn a_recorder_without_series_records_the_same_rows_and_metrics() {
    let sc = tiny(2, &[([0.0, 0.0, 0.0], 1.0)], 1, 10.0);
    let plant = Plant::new(&sc);
    let (mut with, mut without) = (Vec::new(), Vec::new());
    let mut a = Recorder::new(&sc, &mut with).expect("recorder");
    let mut b = Recorder::new(&sc, &mut without)
        .expect("recorder")
        .without_series();
    for k in 0..20u64 {
        let x = 3.0 - 0.1 * k as f64;
        let w = world(&sc, k, &[[x, 0.0, 0.0], [0.0, x, 1.0]]);
        let r = [
            Some(report([0.1, 0.0, 0.0], QpStatus::Skipped, 0.0)),
            Some(report([0.0, 0.2, 0.0], QpStatus::Solved, 4.0)),
        ];
        a.record(&w, &plant, &r).expect("record");
        b.record(&w, &plant, &r).expect("record");
    }
    let mut ma = a.finish().expect("finish");
    let mb = b.finish().expect("finish");
    assert_eq!(with, without, "the same rows");
    assert!(ma.series.t.len() >= 2, "the series is kept by default");
    assert!(mb.series.t.is_empty() && mb.series.p.is_empty());
    ma.series = mb.series.clone();
    assert_eq!(
        serde_json::to_value(&ma).expect("json"),
        serde_json::to_value(&mb).expect("json"),
        "the same metrics"
    );
}
