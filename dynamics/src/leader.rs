//! The virtual leader p_0(t) (node 0 of the graph): position, velocity and
//! acceleration in closed form for every [`scenario::Leader`] variant.

use crate::{LeaderState, V3};
use scenario::Leader;

/// Leader state (p_0, ṗ_0, p̈_0) at time `t`.
///
/// - `Helix`: p_0 = [cx + r cos(ωt+φ), cy + r sin(ωt+φ), z0 + c t] (Section 5).
/// - `ConstantVelocity`: p_0 = p + v t, a = 0.
/// - `Waypoints`: segment k from `points[k]` to `points[k+1]` over
///   `[times[k], times[k+1]]`, traversed with the minimum-jerk profile
///   s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = (t − t_k)/T_k. Before `times[0]` the
///   leader sits at the first point, after the last time at the last point
///   (v = a = 0 there). An empty list gives the origin.
pub fn leader_state(leader: &Leader, t: f64) -> LeaderState {
    match leader {
        Leader::Helix {
            center,
            radius,
            omega,
            phase,
            z0,
            climb_rate,
        } => {
            let (s, c) = (omega * t + phase).sin_cos();
            let rw = radius * omega;
            let rw2 = rw * omega;
            LeaderState {
                p: V3::new(
                    center[0] + radius * c,
                    center[1] + radius * s,
                    z0 + climb_rate * t,
                ),
                v: V3::new(-rw * s, rw * c, *climb_rate),
                a: V3::new(-rw2 * c, -rw2 * s, 0.0),
            }
        }
        Leader::ConstantVelocity { p0, velocity } => {
            let v = V3::from(*velocity);
            LeaderState {
                p: V3::from(*p0) + v * t,
                v,
                a: V3::zeros(),
            }
        }
        Leader::Waypoints { points, times } => waypoints_state(points, times, t),
    }
}

/// A bound ρ on ‖p̈_0(t)‖ over all t (Assumption 2; the observer needs k3 > ρ).
///
/// Helix: r ω²; constant velocity: 0; waypoints: max_k (10/√3)·|Δp_k|/T_k²
/// (the peak of |s''(τ)| is 10/√3 at τ = 1/2 ∓ √3/6).
pub fn acceleration_bound(leader: &Leader) -> f64 {
    match leader {
        Leader::Helix { radius, omega, .. } => (radius * omega * omega).abs(),
        Leader::ConstantVelocity { .. } => 0.0,
        Leader::Waypoints { points, times } => {
            let n = points.len().min(times.len());
            let peak = 10.0 / 3f64.sqrt();
            (0..n.saturating_sub(1))
                .map(|k| {
                    let d = (V3::from(points[k + 1]) - V3::from(points[k])).norm();
                    let big_t = times[k + 1] - times[k];
                    if big_t > 0.0 {
                        peak * d / (big_t * big_t)
                    } else {
                        f64::INFINITY
                    }
                })
                .fold(0.0, f64::max)
        }
    }
}

fn waypoints_state(points: &[[f64; 3]], times: &[f64], t: f64) -> LeaderState {
    let n = points.len().min(times.len());
    let hold = |p: [f64; 3]| LeaderState {
        p: V3::from(p),
        v: V3::zeros(),
        a: V3::zeros(),
    };
    if n == 0 {
        return hold([0.0; 3]);
    }
    if n == 1 || t <= times[0] {
        return hold(points[0]);
    }
    if t >= times[n - 1] {
        return hold(points[n - 1]);
    }
    // Largest k with times[k] <= t; here 0 <= k <= n - 2.
    let k = times[..n].partition_point(|&tk| tk <= t) - 1;
    let big_t = times[k + 1] - times[k];
    if big_t <= 0.0 {
        return hold(points[k + 1]);
    }
    let tau = (t - times[k]) / big_t;
    let (tau2, tau3) = (tau * tau, tau * tau * tau);
    let s = tau3 * (10.0 - 15.0 * tau + 6.0 * tau2);
    let ds = 30.0 * tau2 * (1.0 - 2.0 * tau + tau2);
    let dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * tau2);
    let a0 = V3::from(points[k]);
    let delta = V3::from(points[k + 1]) - a0;
    LeaderState {
        p: a0 + delta * s,
        v: delta * (ds / big_t),
        a: delta * (dds / (big_t * big_t)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn paper_helix() -> Leader {
        Leader::Helix {
            center: [60.0, 60.0],
            radius: 25.0,
            omega: -0.06,
            phase: PI,
            z0: 0.0,
            climb_rate: 0.5,
        }
    }

    fn waypoints() -> Leader {
        Leader::Waypoints {
            points: vec![
                [0.0, 0.0, 0.0],
                [10.0, 5.0, 2.0],
                [10.0, 5.0, 12.0],
                [-4.0, 0.0, 0.0],
            ],
            times: vec![0.0, 10.0, 14.0, 30.0],
        }
    }

    /// Compare v and a with central differences of p (and a with those of v).
    fn check_derivatives(l: &Leader, ts: &[f64]) {
        let h = 1e-4;
        for &t in ts {
            let s = leader_state(l, t);
            let (sp, sm) = (leader_state(l, t + h), leader_state(l, t - h));
            let v_fd = (sp.p - sm.p) / (2.0 * h);
            let a_fd = (sp.p - 2.0 * s.p + sm.p) / (h * h);
            let a_fd_v = (sp.v - sm.v) / (2.0 * h);
            let scale = 1.0 + s.v.norm();
            assert!(
                (s.v - v_fd).norm() < 1e-6 * scale,
                "v at t={t}: {} vs {}",
                s.v,
                v_fd
            );
            assert!(
                (s.a - a_fd_v).norm() < 1e-6 * (1.0 + s.a.norm()),
                "a(v) at t={t}"
            );
            assert!(
                (s.a - a_fd).norm() < 1e-3,
                "a(p) at t={t}: {} vs {}",
                s.a,
                a_fd
            );
        }
    }

    #[test]
    fn paper_helix_start_and_derivatives() {
        let l = paper_helix();
        let s0 = leader_state(&l, 0.0);
        assert!((s0.p - V3::new(35.0, 60.0, 0.0)).norm() < 1e-12, "{}", s0.p);
        // ω < 0: the leader starts moving in +y·(-rω cos π ... ) = -1.5 m/s in y.
        assert!((s0.v - V3::new(0.0, 1.5, 0.5)).norm() < 1e-12, "{}", s0.v);
        let ts: Vec<f64> = (0..60).map(|k| k as f64 * 5.3).collect();
        check_derivatives(&l, &ts);
        assert!((acceleration_bound(&l) - 25.0 * 0.0036).abs() < 1e-15);
        for &t in &ts {
            assert!(leader_state(&l, t).a.norm() <= acceleration_bound(&l) + 1e-12);
        }
    }

    #[test]
    fn constant_velocity() {
        let l = Leader::ConstantVelocity {
            p0: [1.0, 2.0, 3.0],
            velocity: [0.5, -1.0, 0.25],
        };
        let s = leader_state(&l, 4.0);
        assert_eq!(s.p, V3::new(3.0, -2.0, 4.0));
        assert_eq!(s.v, V3::new(0.5, -1.0, 0.25));
        assert_eq!(s.a, V3::zeros());
        check_derivatives(&l, &[0.0, 1.0, 100.0]);
        assert_eq!(acceleration_bound(&l), 0.0);
    }

    #[test]
    fn waypoints_hit_points_with_zero_velocity() {
        let l = waypoints();
        let Leader::Waypoints { points, times } = &l else {
            unreachable!()
        };
        for (p, &t) in points.iter().zip(times) {
            let s = leader_state(&l, t);
            assert!((s.p - V3::from(*p)).norm() < 1e-12, "t={t}: {}", s.p);
            assert!(s.v.norm() < 1e-12 && s.a.norm() < 1e-9, "t={t}");
        }
        // Before the start and after the end: hold.
        let before = leader_state(&l, -5.0);
        assert_eq!(before.p, V3::from(points[0]));
        let after = leader_state(&l, 1e6);
        assert_eq!(after.p, V3::from(points[3]));
        assert_eq!((after.v, after.a), (V3::zeros(), V3::zeros()));
        // Midpoint of a minimum-jerk segment: half way, peak speed 1.875 |Δ|/T.
        let mid = leader_state(&l, 5.0);
        assert!((mid.p - V3::new(5.0, 2.5, 1.0)).norm() < 1e-12);
        let d = V3::new(10.0, 5.0, 2.0);
        assert!((mid.v - d * (1.875 / 10.0)).norm() < 1e-12);
        assert!(mid.a.norm() < 1e-12);
        // Derivatives inside segments (away from the joints, where a FD of p
        // straddles two polynomials).
        let ts: Vec<f64> = (1..300)
            .map(|k| k as f64 * 0.1 + 0.05)
            .filter(|t| *t < 29.9)
            .collect();
        check_derivatives(&l, &ts);
        let bound = acceleration_bound(&l);
        for &t in &ts {
            assert!(leader_state(&l, t).a.norm() <= bound + 1e-9);
        }
    }

    #[test]
    fn degenerate_waypoints() {
        let one = Leader::Waypoints {
            points: vec![[1.0, 2.0, 3.0]],
            times: vec![0.0],
        };
        assert_eq!(leader_state(&one, 7.0).p, V3::new(1.0, 2.0, 3.0));
        let none = Leader::Waypoints {
            points: vec![],
            times: vec![],
        };
        assert_eq!(leader_state(&none, 7.0).p, V3::zeros());
    }
}
