//! Fixed-time backstepping formation law (23)–(25) and its settling-time
//! bound (29).
//!
//! ```text
//! z1 = p − χ − p*,          ż1 = v − ς
//! α  = −k1 z1 − γ1 sig^{2−m1/m2}(z1) − γ2 sig^{m1/m2}(z1) + ς          (23)
//! z2 = v − α                                                          (24)
//! u_n = −k2 z2 − z1 − γ1 sig^{2−m1/m2}(z2) − γ2 sig^{m1/m2}(z2)
//!       + α̇ − Θ̂ − Γ v                                                 (25)
//! α̇  = −k1 ż1 − γ1 D(sig^{2−m1/m2})(z1)∘ż1 − γ2 D_ε(sig^{m1/m2})(z1)∘ż1 + ς̇
//! ```
//!
//! `D_ε` is the regularised derivative of [`crate::sig::dsig`] (the exact one
//! is singular at z1 = 0 because m1/m2 < 1); `∘` is the elementwise product
//! (sig acts elementwise, so its Jacobian is diagonal). ż1 uses ς as the
//! paper does (ż1 = v − ς).

use crate::sig::{dsig_v, sig_v};
use scenario::ControlGains;
use state::V3;

/// Inputs of the law at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawInput {
    pub p: V3,
    pub v: V3,
    /// Formation offset p_i^*.
    pub p_star: V3,
    /// χ_i, ς_i, ς̇_i from the distributed observer (16).
    pub chi: V3,
    pub zeta: V3,
    pub zeta_dot: V3,
    /// Θ̂_i from the disturbance observer (10).
    pub theta_hat: V3,
    /// Diagonal of Γ_i.
    pub gamma: V3,
}

/// The law's outputs and intermediate signals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// Nominal input u_n (25).
    pub u_n: V3,
    pub z1: V3,
    pub z2: V3,
    pub alpha: V3,
    pub alpha_dot: V3,
}

/// Evaluate (23)–(25).
pub fn nominal_law(g: &ControlGains, x: &LawInput) -> LawOutput {
    let r = g.m1 / g.m2;
    let r2 = 2.0 - r;
    let z1 = x.p - x.chi - x.p_star;
    let z1_dot = x.v - x.zeta;
    let alpha = -g.k1 * z1 - g.gamma1 * sig_v(&z1, r2) - g.gamma2 * sig_v(&z1, r) + x.zeta;
    let alpha_dot = -g.k1 * z1_dot
        - g.gamma1 * dsig_v(&z1, r2, g.sig_eps).component_mul(&z1_dot)
        - g.gamma2 * dsig_v(&z1, r, g.sig_eps).component_mul(&z1_dot)
        + x.zeta_dot;
    let z2 = x.v - alpha;
    let u_n = -g.k2 * z2 - z1 - g.gamma1 * sig_v(&z2, r2) - g.gamma2 * sig_v(&z2, r) + alpha_dot
        - x.theta_hat
        - x.gamma.component_mul(&x.v);
    LawOutput {
        u_n,
        z1,
        z2,
        alpha,
        alpha_dot,
    }
}

/// Fixed-time bound (29) of Theorem 1 for (z1, z2), with ω ∈ (0, 1) the
/// fraction of the decay rate reserved against the residual ε_i = ‖z2‖‖Θ̃‖:
///
/// `t ≤ 2m2/(γ1 ω 2^{(3m2−m1)/(2m2)} (m2−m1)) + 2m2/(γ2 ω 2^{(m1+m2)/(2m2)} (m2−m1))`.
///
/// Returns `None` for ω outside (0, 1] or m2 ≤ m1.
pub fn fixed_time_bound(g: &ControlGains, omega: f64) -> Option<f64> {
    if !(omega > 0.0 && omega <= 1.0) || g.m2 <= g.m1 {
        return None;
    }
    let (m1, m2) = (g.m1, g.m2);
    let e1 = (3.0 * m2 - m1) / (2.0 * m2);
    let e2 = (m1 + m2) / (2.0 * m2);
    Some(
        2.0 * m2 / (g.gamma1 * omega * 2f64.powf(e1) * (m2 - m1))
            + 2.0 * m2 / (g.gamma2 * omega * 2f64.powf(e2) * (m2 - m1)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sig::sig;
    use crate::testsupport::paper_scenario;

    fn input() -> LawInput {
        LawInput {
            p: V3::new(1.0, -2.0, 0.5),
            v: V3::new(0.3, 0.1, -0.2),
            p_star: V3::new(-3.0, 3.0, 0.0),
            chi: V3::new(2.0, -4.0, 0.1),
            zeta: V3::new(0.5, 0.0, 0.2),
            zeta_dot: V3::new(0.01, -0.02, 0.0),
            theta_hat: V3::new(0.1, 0.2, -0.1),
            gamma: V3::repeat(-0.01),
        }
    }

    #[test]
    fn law_matches_hand_computation_on_x_axis() {
        let g = paper_scenario().control;
        let x = input();
        let o = nominal_law(&g, &x);
        // x axis by hand
        let z1 = 1.0 - 2.0 + 3.0; // 2
        let alpha = -2.0 * z1 - 0.5 * sig(z1, 1.5) - 0.5 * sig(z1, 0.5) + 0.5;
        let z2 = 0.3 - alpha;
        let z1d = 0.3 - 0.5;
        let ad = -2.0 * z1d
            - 0.5 * 1.5 * z1.powf(0.5) * z1d
            - 0.5 * 0.5 * (z1 * z1 + 1e-6f64).powf(-0.25) * z1d
            + 0.01;
        let u = -3.0 * z2 - z1 - 0.5 * sig(z2, 1.5) - 0.5 * sig(z2, 0.5) + ad - 0.1 + 0.01 * 0.3;
        assert!((o.z1.x - z1).abs() < 1e-12);
        assert!((o.alpha.x - alpha).abs() < 1e-12);
        assert!((o.alpha_dot.x - ad).abs() < 1e-9);
        assert!((o.u_n.x - u).abs() < 1e-9, "{} vs {}", o.u_n.x, u);
    }

    #[test]
    fn alpha_dot_matches_finite_difference_along_a_path() {
        // Move p, v, χ, ς along a smooth path and compare α̇ with dα/dt.
        let g = paper_scenario().control;
        let path = |t: f64| {
            let mut x = input();
            x.p += V3::new(t.sin(), 0.3 * t, -0.2 * t * t);
            x.zeta = input().zeta + V3::new(0.01 * t, -0.02 * t, 0.0);
            x.chi = input().chi + input().zeta * t + V3::new(0.005 * t * t, -0.01 * t * t, 0.0);
            x.zeta_dot = V3::new(0.01, -0.02, 0.0);
            x
        };
        let t = 0.7;
        let h = 1e-5;
        let a_plus = nominal_law(&g, &path(t + h)).alpha;
        let a_minus = nominal_law(&g, &path(t - h)).alpha;
        let fd = (a_plus - a_minus) / (2.0 * h);
        // The law takes ż1 = v − ς; feed it the path's true d/dt(p − χ).
        let dz1 = (path(t + h).p - path(t + h).chi - path(t - h).p + path(t - h).chi) / (2.0 * h);
        let mut x = path(t);
        x.v = dz1 + x.zeta;
        let ad_true = nominal_law(&g, &x).alpha_dot;
        assert!((fd - ad_true).norm() < 1e-4, "fd={fd:?} ad={ad_true:?}");
    }

    #[test]
    fn bound_29() {
        let g = paper_scenario().control;
        let t = fixed_time_bound(&g, 0.5).unwrap();
        let by_hand = 4.0 / (0.5 * 0.5 * 2f64.powf(1.25)) + 4.0 / (0.5 * 0.5 * 2f64.powf(0.75));
        assert!((t - by_hand).abs() < 1e-12);
        assert!(fixed_time_bound(&g, 0.0).is_none());
    }
}
