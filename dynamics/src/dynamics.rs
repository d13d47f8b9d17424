//! Outer-loop dynamics (3) and its integrator.
//!
//! Per follower i: `p' = v`, `v' = Γ_i v + u_i + Θ_i(t)` with
//! `Γ_i = -diag(K1, K2, K3)/m_i` (only its diagonal is stored). One tick of
//! length `dt` is integrated with classical RK4 in `substeps` equal sub-steps;
//! the input `u_i` is held constant over the whole tick (zero-order hold) and
//! Θ_i is evaluated at every RK4 stage time, so the scheme is 4th order in the
//! sub-step for smooth Θ.

use crate::{FollowerState, V3};

/// Right-hand side of (3): returns (ṗ, v̇) = (v, Γ v + u + Θ).
#[inline]
pub fn derivative(s: &FollowerState, gamma: &V3, u: &V3, theta: &V3) -> (V3, V3) {
    (s.v, gamma.component_mul(&s.v) + u + theta)
}

/// One classical RK4 step of (3) from `t0` with step `h`; `u` is constant
/// over the step and `theta(t)` gives Θ_i(t) at the stage times t0, t0+h/2, t0+h.
#[inline]
pub fn rk4_step<F: Fn(f64) -> V3>(
    s: &FollowerState,
    gamma: &V3,
    u: &V3,
    t0: f64,
    h: f64,
    theta: F,
) -> FollowerState {
    let half = 0.5 * h;
    let th0 = theta(t0);
    let th_mid = theta(t0 + half);
    let th1 = theta(t0 + h);

    let (k1p, k1v) = derivative(s, gamma, u, &th0);
    let s2 = FollowerState {
        p: s.p + k1p * half,
        v: s.v + k1v * half,
    };
    let (k2p, k2v) = derivative(&s2, gamma, u, &th_mid);
    let s3 = FollowerState {
        p: s.p + k2p * half,
        v: s.v + k2v * half,
    };
    let (k3p, k3v) = derivative(&s3, gamma, u, &th_mid);
    let s4 = FollowerState {
        p: s.p + k3p * h,
        v: s.v + k3v * h,
    };
    let (k4p, k4v) = derivative(&s4, gamma, u, &th1);

    let w = h / 6.0;
    FollowerState {
        p: s.p + (k1p + 2.0 * k2p + 2.0 * k3p + k4p) * w,
        v: s.v + (k1v + 2.0 * k2v + 2.0 * k3v + k4v) * w,
    }
}

/// Integrate one tick `[t0, t0 + dt]` with `substeps` RK4 sub-steps
/// (`substeps == 0` is treated as 1) and the input held at `u` (zero-order
/// hold). Sub-step start times are `t0 + j·(dt/substeps)`, computed, not
/// accumulated.
pub fn integrate_tick<F: Fn(f64) -> V3>(
    s: &FollowerState,
    gamma: &V3,
    u: &V3,
    t0: f64,
    dt: f64,
    substeps: u32,
    theta: F,
) -> FollowerState {
    let n = substeps.max(1);
    let h = dt / n as f64;
    let mut state = *s;
    for j in 0..n {
        state = rk4_step(&state, gamma, u, t0 + j as f64 * h, h, &theta);
    }
    state
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fs(p: [f64; 3], v: [f64; 3]) -> FollowerState {
        FollowerState {
            p: V3::from(p),
            v: V3::from(v),
        }
    }

    /// Integrate over [0, t_end] with `n` steps of RK4.
    fn run<F: Fn(f64) -> V3>(
        s0: FollowerState,
        gamma: V3,
        u: V3,
        t_end: f64,
        n: u32,
        theta: F,
    ) -> FollowerState {
        integrate_tick(&s0, &gamma, &u, 0.0, t_end, n, theta)
    }

    #[test]
    fn constant_acceleration_is_exact() {
        // Γ = 0, Θ = 0: p(t) = p0 + v0 t + u t²/2 is a quadratic, RK4 is exact.
        let s0 = fs([1.0, -2.0, 3.0], [0.1, -0.15, 0.17]);
        let u = V3::new(0.5, -1.5, 2.0);
        let t_end = 3.7;
        let s = run(s0, V3::zeros(), u, t_end, 7, |_| V3::zeros());
        let p_ex = s0.p + s0.v * t_end + u * (0.5 * t_end * t_end);
        let v_ex = s0.v + u * t_end;
        assert!((s.p - p_ex).norm() < 1e-12, "{} vs {}", s.p, p_ex);
        assert!((s.v - v_ex).norm() < 1e-12);
    }

    /// Closed form for v' = γ v + u (per axis, γ != 0), constant u.
    fn damped_exact(s0: &FollowerState, gamma: &V3, u: &V3, t: f64) -> FollowerState {
        let mut p = V3::zeros();
        let mut v = V3::zeros();
        for k in 0..3 {
            let g = gamma[k];
            let e = (g * t).exp();
            let c = s0.v[k] + u[k] / g;
            v[k] = c * e - u[k] / g;
            p[k] = s0.p[k] + c * (e - 1.0) / g - u[k] / g * t;
        }
        FollowerState { p, v }
    }

    #[test]
    fn damping_matches_closed_form_and_is_fourth_order() {
        let s0 = fs([30.0, 65.0, 3.0], [0.1, -0.15, 0.17]);
        let gamma = V3::new(-0.5, -2.0, -3.0);
        let u = V3::new(1.0, -2.0, 0.5);
        let t_end = 2.0;
        let exact = damped_exact(&s0, &gamma, &u, t_end);
        let err = |n| {
            let s = run(s0, gamma, u, t_end, n, |_| V3::zeros());
            (s.p - exact.p).norm() + (s.v - exact.v).norm()
        };
        let e1 = err(20);
        let e2 = err(40);
        let e3 = err(80);
        assert!(e1 < 1e-4, "coarse error {e1}");
        let (r1, r2) = (e1 / e2, e2 / e3);
        assert!((13.0..19.0).contains(&r1), "ratio {r1}");
        assert!((13.0..19.0).contains(&r2), "ratio {r2}");
        // Fine steps approach the closed form to near round-off.
        assert!(err(2000) < 1e-10);
    }

    #[test]
    fn time_varying_disturbance_is_fourth_order() {
        // If Θ were held at the step start the order would drop to 1.
        let s0 = fs([0.0, 0.0, 0.0], [1.0, 0.0, -1.0]);
        let gamma = V3::new(-1.0, -0.3, 0.0);
        let u = V3::new(0.2, 0.0, -0.1);
        let theta = |t: f64| {
            V3::new(
                0.3 * (2.0 * t + 1.0).sin(),
                0.3 * (1.5 * t).cos(),
                0.2 * t.sin(),
            )
        };
        let t_end = 3.0;
        let reference = run(s0, gamma, u, t_end, 20_000, theta);
        let err = |n| {
            let s = run(s0, gamma, u, t_end, n, theta);
            (s.p - reference.p).norm() + (s.v - reference.v).norm()
        };
        let (e1, e2, e3) = (err(15), err(30), err(60));
        let (r1, r2) = (e1 / e2, e2 / e3);
        assert!((12.0..20.0).contains(&r1), "ratio {r1} ({e1}, {e2})");
        assert!((12.0..20.0).contains(&r2), "ratio {r2} ({e2}, {e3})");
    }

    #[test]
    fn substeps_split_the_tick_consistently() {
        // integrate_tick with n sub-steps == n explicit rk4 steps.
        let s0 = fs([1.0, 2.0, 3.0], [0.5, 0.0, -0.5]);
        let gamma = V3::new(-0.01, -0.01, -0.01);
        let u = V3::new(1.0, 2.0, 3.0);
        let theta = |t: f64| V3::new(t.sin(), t.cos(), 0.0);
        let a = integrate_tick(&s0, &gamma, &u, 5.0, 0.01, 4, theta);
        let mut b = s0;
        for j in 0..4 {
            b = rk4_step(&b, &gamma, &u, 5.0 + j as f64 * 0.0025, 0.0025, theta);
        }
        assert_eq!(a, b);
        // substeps = 0 behaves like 1.
        let c = integrate_tick(&s0, &gamma, &u, 5.0, 0.01, 0, theta);
        let d = rk4_step(&s0, &gamma, &u, 5.0, 0.01, theta);
        assert_eq!(c, d);
    }
}
