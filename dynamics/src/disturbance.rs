//! External disturbance Θ_i(t) of the outer-loop model (3).
//!
//! The resolved scenario describes Θ_i as a sum of sinusoids per axis
//! ([`scenario::SineTerm`]). The term for follower `i` (0-based in code) is
//!
//! ```text
//! a · sin(ω t + φ + φ_f · (i + 1))
//! ```
//!
//! i.e. the per-follower phase multiplies the paper's 1-based follower number
//! (the paper's `+ i` in e.g. `0.3 sin(0.5 t + i)`). The bounds
//! [`scenario::Disturbance::bound`] and [`scenario::Disturbance::rate_bound`]
//! hold for this form.

use crate::V3;
use scenario::{Disturbance, SineTerm};

/// Θ_i(t) for follower `i` (0-based), paper eq. (3).
pub fn theta(d: &Disturbance, i: usize, t: f64) -> V3 {
    let mut out = V3::zeros();
    for term in &d.terms {
        if term.axis < 3 {
            out[term.axis] += term.amplitude * term_arg(term, i, t).sin();
        }
    }
    out
}

/// Θ̇_i(t), the exact time derivative of [`theta`].
pub fn theta_dot(d: &Disturbance, i: usize, t: f64) -> V3 {
    let mut out = V3::zeros();
    for term in &d.terms {
        if term.axis < 3 {
            out[term.axis] += term.amplitude * term.omega * term_arg(term, i, t).cos();
        }
    }
    out
}

/// ω t + φ + φ_f (i + 1) for 0-based follower `i`.
fn term_arg(term: &SineTerm, i: usize, t: f64) -> f64 {
    term.omega * t + term.phase + term.follower_phase * (i as f64 + 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The disturbance set of the design choices (docs/ARCHITECTURE.md):
    /// Θ_i = [0.3 sin(0.5t+i), 0.3 cos(0.4t+i), 0.2 sin(0.3t)], plus a second
    /// term on x so per-axis sums are exercised.
    fn design_disturbance() -> Disturbance {
        let s = |axis, amplitude, omega, phase, follower_phase| SineTerm {
            axis,
            amplitude,
            omega,
            phase,
            follower_phase,
        };
        Disturbance {
            terms: vec![
                s(0, 0.3, 0.5, 0.0, 1.0),
                s(1, 0.3, 0.4, std::f64::consts::FRAC_PI_2, 1.0),
                s(2, 0.2, 0.3, 0.0, 0.0),
                s(0, -0.1, 2.0, 0.3, 0.5),
            ],
        }
    }

    #[test]
    fn follower_phase_uses_one_based_index() {
        let d = design_disturbance();
        for i in 0..4 {
            for &t in &[0.0, 1.3, 17.0] {
                let th = theta(&d, i, t);
                let k = i as f64 + 1.0;
                let ex = 0.3 * (0.5 * t + k).sin() - 0.1 * (2.0 * t + 0.3 + 0.5 * k).sin();
                let ey = 0.3 * (0.4 * t + k).cos();
                let ez = 0.2 * (0.3 * t).sin();
                assert!((th.x - ex).abs() < 1e-12, "x: {} vs {ex}", th.x);
                assert!((th.y - ey).abs() < 1e-12, "y: {} vs {ey}", th.y);
                assert!((th.z - ez).abs() < 1e-12, "z: {} vs {ez}", th.z);
            }
        }
    }

    #[test]
    fn respects_bound_and_rate_bound_on_grid() {
        let d = design_disturbance();
        let (b, rb) = (d.bound(), d.rate_bound());
        assert!(b > 0.0 && rb > 0.0);
        let h = 1e-5;
        let mut max_norm = 0.0f64;
        for i in 0..4 {
            for k in 0..20_000 {
                let t = k as f64 * 0.05;
                let n = theta(&d, i, t).norm();
                max_norm = max_norm.max(n);
                assert!(n <= b + 1e-12, "|Θ| = {n} > bound {b} at i={i}, t={t}");
                let fd = (theta(&d, i, t + h) - theta(&d, i, t - h)) / (2.0 * h);
                assert!(fd.norm() <= rb + 1e-6, "|Θ̇| = {} > {rb}", fd.norm());
                assert!((fd - theta_dot(&d, i, t)).norm() < 1e-7);
            }
        }
        // The bound is not absurdly loose for this set (sanity of the test itself).
        assert!(max_norm > 0.5 * b);
    }

    #[test]
    fn no_terms_is_zero() {
        let d = Disturbance { terms: vec![] };
        assert_eq!(theta(&d, 2, 3.0), V3::zeros());
        assert_eq!(theta_dot(&d, 2, 3.0), V3::zeros());
    }
}
