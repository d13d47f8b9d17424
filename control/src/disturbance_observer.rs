//! Fixed-time sliding-mode disturbance observer (10) and its settling-time
//! bounds (12), (14), (15).
//!
//! Continuous form (10):
//!
//! ```text
//! μ = v − v̂,  v̂̇ = u + Γ v + Θ̂
//! s = μ̇ + κ1 ℘
//! ℘̇ = κ2 sig(μ̇)^{n1} + κ3 sig(μ̇)^{n2}
//! Θ̂̇ = κ1 ℘̇ + η1 sig(s)^{n1} + η2 sig(s)^{n2} + η3 sign(s)
//! ```
//!
//! # Discretisation
//!
//! The observer needs μ̇ = v̇ − v̂̇ = Θ − Θ̂ = Θ̃. The plant's acceleration is not
//! measured, so at tick k it is taken from successive velocity samples:
//!
//! `μ̇_k = (v_k − v_{k−1})/dt − (u_{k−1} + Γ v_{k−1} + Θ̂_{k−1})`
//!
//! i.e. the measured mean acceleration over the last tick minus the model's
//! prediction with the input u_{k−1} that was actually held over that tick.
//! Under (3) with zero-order-hold input this equals the mean of Θ over the tick
//! minus Θ̂_{k−1} up to O(dt) (the Γ(v(t) − v_{k−1}) term), so μ̇_k = Θ̃ + O(dt).
//! v̂ itself is never needed. Then s, ℘̇, Θ̂̇ are evaluated as in (10) and ℘, Θ̂
//! are advanced by forward Euler: `℘_k = ℘_{k−1} + dt ℘̇`,
//! `Θ̂_k = Θ̂_{k−1} + dt Θ̂̇`. On the first tick there is no previous sample:
//! Θ̂ stays 0 and the sample is stored.

use crate::sig::{sig, sig_v, sign_v};
use scenario::DoGains;
use state::V3;

/// State of the disturbance observer (10) of one follower.
#[derive(Debug, Clone, PartialEq)]
pub struct DisturbanceObserver {
    gains: DoGains,
    /// Diagonal of Γ_i.
    gamma: V3,
    /// ℘_i.
    wp: V3,
    /// Θ̂_i.
    theta_hat: V3,
    /// v_{k−1} (None before the first sample).
    prev_v: Option<V3>,
}

impl DisturbanceObserver {
    pub fn new(gains: DoGains, gamma_diag: V3) -> Self {
        Self {
            gains,
            gamma: gamma_diag,
            wp: V3::zeros(),
            theta_hat: V3::zeros(),
            prev_v: None,
        }
    }

    /// Current Θ̂_i.
    pub fn theta_hat(&self) -> V3 {
        self.theta_hat
    }

    /// Current ℘_i.
    pub fn wp(&self) -> V3 {
        self.wp
    }

    /// Drop the stored velocity sample (after a skipped tick): the next call
    /// only stores its sample, as on the first tick; Θ̂ and ℘ are kept.
    pub fn forget_sample(&mut self) {
        self.prev_v = None;
    }

    /// One tick: `v` is v_k, `u_prev` the input held over [t_{k−1}, t_k].
    /// Returns Θ̂_k. Non-finite results are not applied (state kept).
    pub fn step(&mut self, v: V3, u_prev: V3, dt: f64) -> V3 {
        let Some(v_prev) = self.prev_v else {
            self.prev_v = Some(v);
            return self.theta_hat;
        };
        let g = &self.gains;
        let predicted = u_prev + self.gamma.component_mul(&v_prev) + self.theta_hat;
        let mu_dot = (v - v_prev) / dt - predicted;
        let s = mu_dot + g.kappa1 * self.wp;
        let wp_dot = g.kappa2 * sig_v(&mu_dot, g.n1) + g.kappa3 * sig_v(&mu_dot, g.n2);
        let theta_dot = g.kappa1 * wp_dot
            + g.eta1 * sig_v(&s, g.n1)
            + g.eta2 * sig_v(&s, g.n2)
            + g.eta3 * sign_v(&s);
        let wp = self.wp + dt * wp_dot;
        let th = self.theta_hat + dt * theta_dot;
        if wp.iter().chain(th.iter()).all(|x| x.is_finite()) {
            self.wp = wp;
            self.theta_hat = th;
        }
        self.prev_v = Some(v);
        self.theta_hat
    }
}

/// t1 of (12): reaching time of the sliding variable s,
/// `2/(2^{(n1+1)/2} η1 (1−n1)) + 2/(2^{(n2+1)/2} η2 (n2−1))`.
pub fn t_reach_bound(g: &DoGains) -> f64 {
    2.0 / (2f64.powf((g.n1 + 1.0) / 2.0) * g.eta1 * (1.0 - g.n1))
        + 2.0 / (2f64.powf((g.n2 + 1.0) / 2.0) * g.eta2 * (g.n2 - 1.0))
}

/// t2 of (14): convergence time of ℘ on the sliding surface,
/// `2/(2^{(n1+1)/2} κ2 κ1^{n1} (1−n1)) + 2/(2^{(n2+1)/2} κ3 κ1^{n2} (n2−1))`.
pub fn t_sliding_bound(g: &DoGains) -> f64 {
    2.0 / (2f64.powf((g.n1 + 1.0) / 2.0) * g.kappa2 * sig(g.kappa1, g.n1) * (1.0 - g.n1))
        + 2.0 / (2f64.powf((g.n2 + 1.0) / 2.0) * g.kappa3 * sig(g.kappa1, g.n2) * (g.n2 - 1.0))
}

/// T of (15) = (12) + (14): Θ̂ → Θ within this time from any initial error.
pub fn fixed_time_bound(g: &DoGains) -> f64 {
    t_reach_bound(g) + t_sliding_bound(g)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testsupport::paper_scenario;

    #[test]
    fn bounds_of_paper_gains() {
        let g = paper_scenario().disturbance_observer;
        // (12) by hand: 2/(2^0.75·1.5·0.5) + 2/(2^1.25·1.5·0.5)
        let t1 = 2.0 / (2f64.powf(0.75) * 0.75) + 2.0 / (2f64.powf(1.25) * 0.75);
        assert!((t_reach_bound(&g) - t1).abs() < 1e-12);
        // (14): κ1^{n1} = 2, κ1^{n2} = 8
        let t2 =
            2.0 / (2f64.powf(0.75) * 2.0 * 2.0 * 0.5) + 2.0 / (2f64.powf(1.25) * 3.0 * 8.0 * 0.5);
        assert!((t_sliding_bound(&g) - t2).abs() < 1e-12);
        assert!((fixed_time_bound(&g) - t1 - t2).abs() < 1e-12);
    }

    #[test]
    fn first_tick_only_stores() {
        let g = paper_scenario().disturbance_observer;
        let mut d = DisturbanceObserver::new(g, V3::repeat(-0.01));
        assert_eq!(
            d.step(V3::new(1.0, 2.0, 3.0), V3::repeat(5.0), 1e-3),
            V3::zeros()
        );
        // Second tick with a velocity jump: the estimate moves in its direction.
        let th = d.step(V3::new(1.001, 2.0, 3.0), V3::zeros(), 1e-3);
        assert!(th.x > 0.0);
    }
}
