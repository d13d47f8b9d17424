//! The paper's Section 5 setup as a resolved [`Scenario`] value, built in code
//! (for tests, benches and other crates' tests; the TOML version lives in
//! `scenarios/paper.toml`). Parameters the paper does not give follow
//! DESIGN.md ("The model").

use scenario::{
    ControlGains, Disturbance, DoGains, Follower, Graph, Leader, Mode, ObserverGains, ObserverInit,
    Obstacle, Runtime, Safety, Scenario, SineTerm,
};

/// Section 5: 4 followers on the helix leader, graph (0,1),(0,2),(1,3),(2,3),(2,4)
/// (paper numbering), six obstacles, the paper's control and DO gains.
pub fn paper_scenario() -> Scenario {
    let offsets = [
        [-3.0, 3.0, 0.0],
        [-3.0, -3.0, 0.0],
        [3.0, 3.0, 0.0],
        [3.0, -3.0, 0.0],
    ];
    let p0 = [
        [30.0, 65.0, 3.0],
        [31.0, 56.0, -4.0],
        [39.0, 66.0, 2.0],
        [41.0, 57.0, -3.0],
    ];
    let followers = (0..4)
        .map(|i| Follower {
            p0: p0[i],
            v0: [0.1, -0.15, 0.17],
            offset: offsets[i],
            mass: 1.0,
            damping: [0.01, 0.01, 0.01],
        })
        .collect();
    let st = |x: f64| vec![x];
    let obstacles = vec![
        Obstacle {
            position: [st(47.0), st(86.0), st(10.0)],
            radius: 5.0,
        },
        Obstacle {
            position: [st(52.0), st(78.0), st(9.0)],
            radius: 4.0,
        },
        Obstacle {
            position: [st(43.0), st(82.0), st(61.5)],
            radius: 5.0,
        },
        Obstacle {
            position: [st(49.0), st(75.0), st(60.5)],
            radius: 5.5,
        },
        Obstacle {
            position: [
                vec![95.0, -0.06],
                vec![15.0, 0.0, 0.001],
                vec![100.0, -0.089],
            ],
            radius: 3.0,
        },
        Obstacle {
            position: [st(69.0), st(83.0), st(124.5)],
            radius: 6.0,
        },
    ];
    let disturbance = Disturbance {
        terms: vec![
            SineTerm {
                axis: 0,
                amplitude: 0.3,
                omega: 0.5,
                phase: 0.0,
                follower_phase: 1.0,
            },
            SineTerm {
                axis: 1,
                amplitude: 0.3,
                omega: 0.4,
                phase: std::f64::consts::FRAC_PI_2,
                follower_phase: 1.0,
            },
            SineTerm {
                axis: 2,
                amplitude: 0.2,
                omega: 0.3,
                phase: 0.0,
                follower_phase: 0.0,
            },
        ],
    };
    let delta1 = disturbance.bound();
    Scenario {
        name: "paper".into(),
        dt: 1e-3,
        duration: 300.0,
        mode: Mode::Lockstep,
        decimation: 1,
        substeps: 1,
        leader: Leader::Helix {
            center: [60.0, 60.0],
            radius: 25.0,
            omega: -0.06,
            phase: std::f64::consts::PI,
            z0: 0.0,
            climb_rate: 0.5,
        },
        followers,
        graph: Graph {
            leader_edges: vec![0, 1],
            edges: vec![(0, 2), (1, 2), (1, 3)],
        },
        obstacles,
        disturbance,
        control: ControlGains {
            k1: 2.0,
            k2: 3.0,
            gamma1: 0.5,
            gamma2: 0.5,
            m1: 1.0,
            m2: 2.0,
            sig_eps: 1e-3,
        },
        observer: ObserverGains {
            k1: 1.5,
            k2: 1.5,
            k3: 0.2,
            a: 1.5,
            b: 0.5,
            init: ObserverInit::OwnPosition,
        },
        disturbance_observer: DoGains {
            kappa1: 4.0,
            kappa2: 2.0,
            kappa3: 3.0,
            eta1: 1.5,
            eta2: 1.5,
            eta3: 0.5,
            n1: 0.5,
            n2: 1.5,
        },
        safety: Safety {
            enabled: true,
            lambda1: 1.0,
            lambda2: 1.0,
            delta1,
            delta2: 0.05,
            u_max: [15.0, 15.0, 15.0],
            slack_weight: 1e4,
            follower_avoidance: false,
            follower_radius: 1.0,
            sensing_radius: None,
        },
        runtime: Runtime {
            agent_timeout_ticks: 1000,
            neighbour_stale_ticks: 50,
            brake_gain: 1.0,
        },
        faults: Vec::new(),
    }
}
