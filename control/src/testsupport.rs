//! Test helpers: a seeded LCG and the pieces of an in-test simulator of (3)
//! (the plant library's own leader, obstacles, disturbance and RK4; no IPC).

pub use crate::fixtures::paper_scenario;
use crate::V3;
use scenario::{Disturbance, Leader, Obstacle};

/// Small deterministic generator (64-bit LCG, Knuth's constants).
pub struct Lcg(u64);

impl Lcg {
    pub fn new(seed: u64) -> Self {
        Self(
            seed.wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407),
        )
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [−s, s]³.
    pub fn v3(&mut self, s: f64) -> V3 {
        V3::new(
            (2.0 * self.unit() - 1.0) * s,
            (2.0 * self.unit() - 1.0) * s,
            (2.0 * self.unit() - 1.0) * s,
        )
    }
}

// The in-test simulators use the plant library itself (a dev-dependency):
// the controller is tested against the same model the runtime integrates.

/// Leader (p0, v0, a0) at t.
pub fn leader_state(l: &Leader, t: f64) -> (V3, V3, V3) {
    let s = dynamics::leader::leader_state(l, t);
    (s.p, s.v, s.a)
}

/// Obstacle centre, velocity and acceleration at t.
pub fn obstacle_state(o: &Obstacle, t: f64) -> (V3, V3, V3) {
    let s = dynamics::obstacles::obstacle_state(o, t);
    (s.p, s.v, s.a)
}

/// Θ_i(t) for follower `index` (0-based; the scenario's i is 1-based).
pub fn disturbance(d: &Disturbance, index: usize, t: f64) -> V3 {
    dynamics::disturbance::theta(d, index, t)
}

/// One RK4 step of (3) over [t, t+dt] with u held constant and Θ = theta(t).
pub fn rk4_step(
    p: V3,
    v: V3,
    gamma: V3,
    u: V3,
    t: f64,
    dt: f64,
    theta: &dyn Fn(f64) -> V3,
) -> (V3, V3) {
    let s =
        dynamics::dynamics::rk4_step(&dynamics::FollowerState { p, v }, &gamma, &u, t, dt, theta);
    (s.p, s.v)
}
