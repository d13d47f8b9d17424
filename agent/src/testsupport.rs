//! Test helpers: a seeded LCG and a tiny in-test simulator of (3) (RK4, no IPC).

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

/// Leader (p0, v0, a0) at t (helix and constant velocity only).
pub fn leader_state(l: &Leader, t: f64) -> (V3, V3, V3) {
    match l {
        Leader::Helix {
            center,
            radius,
            omega,
            phase,
            z0,
            climb_rate,
        } => {
            let th = omega * t + phase;
            (
                V3::new(
                    center[0] + radius * th.cos(),
                    center[1] + radius * th.sin(),
                    z0 + climb_rate * t,
                ),
                V3::new(
                    -radius * omega * th.sin(),
                    radius * omega * th.cos(),
                    *climb_rate,
                ),
                V3::new(
                    -radius * omega * omega * th.cos(),
                    -radius * omega * omega * th.sin(),
                    0.0,
                ),
            )
        }
        Leader::ConstantVelocity { p0, velocity } => {
            let v = V3::from(*velocity);
            (V3::from(*p0) + v * t, v, V3::zeros())
        }
        Leader::Waypoints { .. } => unimplemented!("not needed in agent tests"),
    }
}

/// Obstacle centre, velocity and acceleration at t.
pub fn obstacle_state(o: &Obstacle, t: f64) -> (V3, V3, V3) {
    let mut p = V3::zeros();
    let mut v = V3::zeros();
    let mut a = V3::zeros();
    for ax in 0..3 {
        for (k, c) in o.position[ax].iter().enumerate() {
            let kf = k as f64;
            p[ax] += c * t.powi(k as i32);
            if k >= 1 {
                v[ax] += kf * c * t.powi(k as i32 - 1);
            }
            if k >= 2 {
                a[ax] += kf * (kf - 1.0) * c * t.powi(k as i32 - 2);
            }
        }
    }
    (p, v, a)
}

/// Θ_i(t) for follower `index` (0-based; the scenario's i is 1-based).
pub fn disturbance(d: &Disturbance, index: usize, t: f64) -> V3 {
    let i = (index + 1) as f64;
    let mut th = V3::zeros();
    for term in &d.terms {
        th[term.axis] +=
            term.amplitude * (term.omega * t + term.phase + term.follower_phase * i).sin();
    }
    th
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
    let f = |tt: f64, v: V3| gamma.component_mul(&v) + u + theta(tt);
    let k1p = v;
    let k1v = f(t, v);
    let k2p = v + 0.5 * dt * k1v;
    let k2v = f(t + 0.5 * dt, v + 0.5 * dt * k1v);
    let k3p = v + 0.5 * dt * k2v;
    let k3v = f(t + 0.5 * dt, v + 0.5 * dt * k2v);
    let k4p = v + dt * k3v;
    let k4v = f(t + dt, v + dt * k3v);
    (
        p + dt / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p),
        v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
    )
}
