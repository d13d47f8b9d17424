//! Spherical obstacles (32) whose centre is a polynomial in t per axis.

use crate::{ObstacleState, V3};
use scenario::Obstacle;

/// Value, first and second derivative of c0 + c1 t + c2 t² + ... at `t`
/// (Horner's scheme; an empty coefficient list is the zero polynomial).
pub fn poly_eval(coeffs: &[f64], t: f64) -> (f64, f64, f64) {
    let (mut p, mut dp, mut ddp) = (0.0, 0.0, 0.0);
    for &c in coeffs.iter().rev() {
        ddp = ddp * t + 2.0 * dp;
        dp = dp * t + p;
        p = p * t + c;
    }
    (p, dp, ddp)
}

/// Centre p_ob(t), its exact velocity and acceleration (from the derivative
/// polynomials), and the safety distance d_ob of one obstacle.
pub fn obstacle_state(ob: &Obstacle, t: f64) -> ObstacleState {
    let mut s = ObstacleState {
        p: V3::zeros(),
        v: V3::zeros(),
        a: V3::zeros(),
        radius: ob.radius,
    };
    for axis in 0..3 {
        let (p, v, a) = poly_eval(&ob.position[axis], t);
        s.p[axis] = p;
        s.v[axis] = v;
        s.a[axis] = a;
    }
    s
}

/// The barrier h = |p − p_ob|² − d_ob² (32) of a point `p` w.r.t. obstacle `ob`.
#[inline]
pub fn barrier(p: &V3, ob: &ObstacleState) -> f64 {
    (p - ob.p).norm_squared() - ob.radius * ob.radius
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_obstacle_5() -> Obstacle {
        Obstacle {
            position: [
                vec![95.0, -0.06],
                vec![15.0, 0.0, 0.001],
                vec![100.0, -0.089],
            ],
            radius: 3.0,
        }
    }

    #[test]
    fn paper_obstacle_5_at_0_and_100() {
        let ob = paper_obstacle_5();
        let s0 = obstacle_state(&ob, 0.0);
        assert_eq!(s0.p, V3::new(95.0, 15.0, 100.0));
        assert_eq!(s0.v, V3::new(-0.06, 0.0, -0.089));
        assert_eq!(s0.a, V3::new(0.0, 0.002, 0.0));
        assert_eq!(s0.radius, 3.0);
        let s = obstacle_state(&ob, 100.0);
        assert!((s.p - V3::new(89.0, 25.0, 91.1)).norm() < 1e-12, "{}", s.p);
        assert!(
            (s.v - V3::new(-0.06, 0.2, -0.089)).norm() < 1e-15,
            "{}",
            s.v
        );
        assert!((s.a - V3::new(0.0, 0.002, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let ob = Obstacle {
            position: [vec![1.0, -2.0, 0.5, 0.1, -0.01], vec![3.0], vec![]],
            radius: 1.0,
        };
        let h = 1e-4;
        for k in 0..50 {
            let t = -3.0 + k as f64 * 0.21;
            let s = obstacle_state(&ob, t);
            let (sp, sm) = (obstacle_state(&ob, t + h), obstacle_state(&ob, t - h));
            let v_fd = (sp.p - sm.p) / (2.0 * h);
            let a_fd = (sp.v - sm.v) / (2.0 * h);
            assert!((s.v - v_fd).norm() < 1e-6, "t={t}: {} vs {}", s.v, v_fd);
            assert!((s.a - a_fd).norm() < 1e-6, "t={t}: {} vs {}", s.a, a_fd);
            // Direct evaluation of the x polynomial.
            let x = 1.0 - 2.0 * t + 0.5 * t * t + 0.1 * t.powi(3) - 0.01 * t.powi(4);
            assert!((s.p.x - x).abs() < 1e-12);
            assert_eq!((s.p.y, s.v.y, s.a.y), (3.0, 0.0, 0.0));
            assert_eq!((s.p.z, s.v.z, s.a.z), (0.0, 0.0, 0.0));
        }
    }

    #[test]
    fn barrier_sign() {
        let s = obstacle_state(&paper_obstacle_5(), 0.0);
        assert_eq!(barrier(&V3::new(95.0, 15.0, 105.0), &s), 25.0 - 9.0);
        assert_eq!(barrier(&V3::new(95.0, 15.0, 100.0), &s), -9.0);
    }
}
