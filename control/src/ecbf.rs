//! Exponential control barrier function for a sphere (32)–(38) and its robust
//! form (40)–(43), written for a possibly moving obstacle.
//!
//! With r = p − p_ob, ṙ = v − v_ob and the nominal drift f̄ = col(v, Γ v)
//! (no disturbance, (40)):
//!
//! ```text
//! h        = rᵀr − d²                               (32)
//! ḣ        = 2 rᵀṙ
//! L_f̄² h   = 2 ṙᵀṙ + 2 rᵀ(Γ v − a_ob)
//! L_g L_f h = 2 rᵀ
//! Π θ      = λ1 λ2 h + (λ1 + λ2) ḣ                  (36)–(38), poles −λ1, −λ2
//! ```
//!
//! For a static obstacle (v_ob = a_ob = 0) this is exactly the paper's (43).
//! For a moving one, ḧ = 2ṙᵀṙ + 2rᵀ(v̇ − a_ob) gives the a_ob term.
//!
//! Robust rows (42): Φ + Ξ_k ξ̄ ≥ 0 with Φ = Πθ − δ1*, Ξ1 = 1 + δ2*,
//! Ξ2 = 1 − δ2*, ξ̄ = L_f̄²h + L_gL_fh u. The disturbance enters ḧ as
//! δ1 = 2 rᵀΘ; over ‖Θ‖₂ ≤ δ̄ (the scenario's `safety.delta1`, a bound on ‖Θ‖)
//! its minimum is −2 |r| δ̄ (Cauchy–Schwarz, attained for Θ = −δ̄ r/|r|), so
//! the min–max bound used is δ1* = 2 |r| δ̄. Each row is linear in u and is
//! returned as `g·u ≥ c` with g = Ξ_k L_gL_fh and c = −Φ − Ξ_k L_f̄²h.
//!
//! Peers (follower–follower avoidance) are moving spheres of radius
//! `follower_radius` with unknown acceleration, taken as a_ob = 0. Both agents
//! of a pair enforce the constraint against each other (reciprocal avoidance);
//! neither knows the other's input, so this is a practical, not a certified,
//! guarantee.

use state::{ObstacleState, V3};

/// Margin added to the poles by the rule of Theorem 2 so that y_i(x0) > 0
/// strictly.
pub const POLE_MARGIN: f64 = 1e-2;

/// One linear constraint `g·u ≥ c` on the input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub g: V3,
    pub c: f64,
}

impl Row {
    /// `g·u − c` (≥ 0 when satisfied).
    #[inline]
    pub fn margin(&self, u: &V3) -> f64 {
        self.g.dot(u) - self.c
    }
    /// Scale of the row used for relative tolerances: `1 + |c| + |g|·|u|`.
    #[inline]
    pub fn scale(&self, u: &V3) -> f64 {
        1.0 + self.c.abs() + self.g.norm() * u.norm()
    }
}

/// ECBF poles λ1, λ2 > 0 (eigenvalues of M − NΠ are −λ1, −λ2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Poles {
    pub lambda1: f64,
    pub lambda2: f64,
}

impl Poles {
    /// Π θ = λ1 λ2 h + (λ1 + λ2) ḣ.
    #[inline]
    pub fn pi_theta(&self, h: f64, h_dot: f64) -> f64 {
        self.lambda1 * self.lambda2 * h + (self.lambda1 + self.lambda2) * h_dot
    }
}

/// h (32).
#[inline]
pub fn h(p: &V3, ob: &ObstacleState) -> f64 {
    let r = p - ob.p;
    r.dot(&r) - ob.radius * ob.radius
}

/// ḣ = L_f h = 2 rᵀṙ.
#[inline]
pub fn h_dot(p: &V3, v: &V3, ob: &ObstacleState) -> f64 {
    2.0 * (p - ob.p).dot(&(v - ob.v))
}

/// L_f̄² h = 2 ṙᵀṙ + 2 rᵀ(Γ v − a_ob) (`gamma` is the diagonal of Γ).
#[inline]
pub fn lf2h(p: &V3, v: &V3, gamma: &V3, ob: &ObstacleState) -> f64 {
    let r = p - ob.p;
    let rd = v - ob.v;
    2.0 * rd.dot(&rd) + 2.0 * r.dot(&(gamma.component_mul(v) - ob.a))
}

/// L_g L_f h = 2 rᵀ.
#[inline]
pub fn lglfh(p: &V3, ob: &ObstacleState) -> V3 {
    2.0 * (p - ob.p)
}

/// Rule of Theorem 2 at the first tick an obstacle is seen (state x0): make
/// y1(x0) = ḣ0 + λ1 h0 > 0 and y2(x0) = ẏ1 + λ2 y1 > 0 by raising the
/// configured poles where needed:
///
/// - if ḣ0 < 0: λ1 = max(λ1_cfg, −ḣ0/h0 + margin);
/// - y1 = ḣ0 + λ1 h0, ẏ1 = ḧ0 + λ1 ḣ0 with ḧ0 = L_f̄²h(x0) evaluated at
///   **u = 0** (no disturbance): the input of the first tick is what the QP is
///   about to choose, so the neutral u = 0 is used; the QP row then enforces
///   y2 ≥ 0 for the chosen u;
/// - if ẏ1 < 0: λ2 = max(λ2_cfg, −ẏ1/y1 + margin).
///
/// When h0 ≤ 0 (already inside the safety distance) no finite pole helps and
/// the configured poles are returned.
pub fn theorem2_poles(p: &V3, v: &V3, gamma: &V3, ob: &ObstacleState, cfg: Poles) -> Poles {
    let h0 = h(p, ob);
    let hd0 = h_dot(p, v, ob);
    if h0.is_nan() || h0 <= 0.0 || !hd0.is_finite() {
        return cfg;
    }
    let mut l1 = cfg.lambda1;
    if hd0 < 0.0 {
        l1 = l1.max(-hd0 / h0 + POLE_MARGIN);
    }
    let y1 = hd0 + l1 * h0;
    let hdd0 = lf2h(p, v, gamma, ob);
    let y1_dot = hdd0 + l1 * hd0;
    let mut l2 = cfg.lambda2;
    if y1 > 0.0 && y1_dot < 0.0 {
        l2 = l2.max(-y1_dot / y1 + POLE_MARGIN);
    }
    if l1.is_finite() && l2.is_finite() {
        Poles {
            lambda1: l1,
            lambda2: l2,
        }
    } else {
        cfg
    }
}

/// δ1* = 2 |r| δ̄: the worst case of the disturbance term 2 rᵀΘ over ‖Θ‖ ≤ δ̄.
#[inline]
pub fn delta1_star(p: &V3, ob: &ObstacleState, delta1: f64) -> f64 {
    2.0 * (p - ob.p).norm() * delta1
}

/// The two robust rows (42) for one sphere, each as `g·u ≥ c`.
pub fn robust_rows(
    p: &V3,
    v: &V3,
    gamma: &V3,
    ob: &ObstacleState,
    poles: Poles,
    delta1: f64,
    delta2: f64,
) -> [Row; 2] {
    let phi = poles.pi_theta(h(p, ob), h_dot(p, v, ob)) - delta1_star(p, ob, delta1);
    min_max_rows(phi, lf2h(p, v, gamma, ob), lglfh(p, ob), delta2)
}

/// The two rows (42) Φ + Ξ_k (L + G·u) ≥ 0, Ξ1 = 1 + δ2*, Ξ2 = 1 − δ2*,
/// written as G_k·u ≥ c_k.
fn min_max_rows(phi: f64, l2: f64, lg: V3, delta2: f64) -> [Row; 2] {
    let xi1 = 1.0 + delta2;
    let xi2 = 1.0 - delta2;
    [
        Row {
            g: xi1 * lg,
            c: -phi - xi1 * l2,
        },
        Row {
            g: xi2 * lg,
            c: -phi - xi2 * l2,
        },
    ]
}

/// Reciprocal robust rows for another follower (follower–follower
/// avoidance). For two followers i, j with r = p_i − p_j,
/// ḧ = 2ṙᵀṙ + 2rᵀ(a_i − a_j): neither knows the other's input, so each takes
/// half of the ECBF budget (the reciprocal split of Wang, Ames & Egerstedt,
/// "Safety barrier certificates for collisions-free multirobot systems",
/// IEEE T-RO 2017):
///
/// ½ (Πθ + 2ṙᵀṙ) + 2rᵀ(Γ_i v_i + u_i) − δ1* ≥ 0   for i, and the mirror row for j.
///
/// Added, the two rows give ḧ + Πθ ≥ 2rᵀ(Θ_i − Θ_j) + 2δ1* − ... ≥ 0 whenever
/// both ‖Θ‖ ≤ `delta1`: the pair keeps h ≥ 0 if both filters run. δ2* is
/// applied to the model part as in (42). `peer.a` is ignored.
pub fn reciprocal_rows(
    p: &V3,
    v: &V3,
    gamma: &V3,
    peer: &ObstacleState,
    poles: Poles,
    delta1: f64,
    delta2: f64,
) -> [Row; 2] {
    let r = p - peer.p;
    let rd = v - peer.v;
    let phi = 0.5 * poles.pi_theta(h(p, peer), h_dot(p, v, peer)) - delta1_star(p, peer, delta1);
    let l2 = rd.dot(&rd) + 2.0 * r.dot(&gamma.component_mul(v));
    min_max_rows(phi, l2, 2.0 * r, delta2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testsupport::Lcg;

    /// Obstacle centre p_ob(t) = c0 + c1 t + c2 t² per axis.
    fn moving(t: f64) -> ObstacleState {
        let c0 = V3::new(5.0, -1.0, 2.0);
        let c1 = V3::new(-0.3, 0.2, 0.1);
        let c2 = V3::new(0.05, -0.02, 0.01);
        ObstacleState {
            p: c0 + c1 * t + c2 * t * t,
            v: c1 + 2.0 * c2 * t,
            a: 2.0 * c2,
            radius: 1.5,
        }
    }

    /// RK4 of p' = v, v' = Γ v + u (+ Θ) with constant u over [0, t].
    fn rk4(p: V3, v: V3, gamma: V3, u: V3, theta: V3, t: f64, steps: usize) -> (V3, V3) {
        let dt = t / steps as f64;
        let f = |v: V3| gamma.component_mul(&v) + u + theta;
        let (mut p, mut v) = (p, v);
        for _ in 0..steps {
            let (k1p, k1v) = (v, f(v));
            let (k2p, k2v) = (v + 0.5 * dt * k1v, f(v + 0.5 * dt * k1v));
            let (k3p, k3v) = (v + 0.5 * dt * k2v, f(v + 0.5 * dt * k2v));
            let (k4p, k4v) = (v + dt * k3v, f(v + dt * k3v));
            p += dt / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
            v += dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
        (p, v)
    }

    #[test]
    fn closed_forms_match_finite_differences_of_h_along_the_dynamics() {
        let gamma = V3::new(-0.3, -0.1, -0.02);
        let mut rng = Lcg::new(7);
        for _ in 0..20 {
            let p = rng.v3(4.0);
            let v = rng.v3(2.0);
            let u = rng.v3(3.0);
            let t0 = 1.3;
            let hs = 1e-3;
            // Integrate forwards from t0 by ±hs (negative time step = backwards).
            let (pp, _) = rk4(p, v, gamma, u, V3::zeros(), hs, 50);
            let (pm, _) = rk4(p, v, gamma, u, V3::zeros(), -hs, 50);
            let h0 = h(&p, &moving(t0));
            let hp = h(&pp, &moving(t0 + hs));
            let hm = h(&pm, &moving(t0 - hs));
            let hd_fd = (hp - hm) / (2.0 * hs);
            let hdd_fd = (hp - 2.0 * h0 + hm) / (hs * hs);
            let ob = moving(t0);
            let hd = h_dot(&p, &v, &ob);
            let hdd = lf2h(&p, &v, &gamma, &ob) + lglfh(&p, &ob).dot(&u);
            assert!(
                (hd - hd_fd).abs() < 1e-5 * (1.0 + hd.abs()),
                "{hd} vs {hd_fd}"
            );
            assert!(
                (hdd - hdd_fd).abs() < 1e-3 * (1.0 + hdd.abs()),
                "{hdd} vs {hdd_fd}"
            );
        }
    }

    #[test]
    fn static_obstacle_matches_paper_43() {
        let gamma = V3::repeat(-0.01);
        let p = V3::new(1.0, 2.0, 3.0);
        let v = V3::new(-0.5, 0.2, 0.1);
        let ob = ObstacleState {
            p: V3::new(4.0, 4.0, 4.0),
            v: V3::zeros(),
            a: V3::zeros(),
            radius: 2.0,
        };
        let r = p - ob.p;
        let paper = 2.0 * v.dot(&v) + 2.0 * r.dot(&gamma.component_mul(&v));
        assert!((lf2h(&p, &v, &gamma, &ob) - paper).abs() < 1e-14);
        assert_eq!(lglfh(&p, &ob), 2.0 * r);
        assert!((h(&p, &ob) - (r.norm_squared() - 4.0)).abs() < 1e-14);
    }

    #[test]
    fn theorem2_makes_y1_y2_positive() {
        let gamma = V3::repeat(-0.01);
        let ob = ObstacleState {
            p: V3::zeros(),
            v: V3::zeros(),
            a: V3::zeros(),
            radius: 1.0,
        };
        let cfg = Poles {
            lambda1: 1.0,
            lambda2: 1.0,
        };
        // Fast approach: ḣ0 strongly negative.
        let p = V3::new(2.0, 0.0, 0.0);
        let v = V3::new(-20.0, 0.0, 0.0);
        let hd0 = h_dot(&p, &v, &ob);
        let h0 = h(&p, &ob);
        assert!(hd0 + cfg.lambda1 * h0 < 0.0, "setup must need the rule");
        let poles = theorem2_poles(&p, &v, &gamma, &ob, cfg);
        let y1 = hd0 + poles.lambda1 * h0;
        let y1d = lf2h(&p, &v, &gamma, &ob) + poles.lambda1 * hd0;
        assert!(y1 > 0.0);
        assert!(y1d + poles.lambda2 * y1 > 0.0);
        assert!(poles.lambda1 >= cfg.lambda1 && poles.lambda2 >= cfg.lambda2);
        // Moving away: configured poles kept.
        let away = theorem2_poles(&p, &(-v), &gamma, &ob, cfg);
        assert_eq!(away, cfg);
    }

    #[test]
    fn robust_rows_hold_for_every_bounded_disturbance() {
        // Any u satisfying both rows gives ξ_true + Πθ ≥ 0 for every ‖Θ‖ ≤ δ̄.
        let gamma = V3::repeat(-0.01);
        let mut rng = Lcg::new(11);
        let poles = Poles {
            lambda1: 1.0,
            lambda2: 1.5,
        };
        let delta1 = 0.4;
        let mut checked = 0;
        for _ in 0..2000 {
            let p = rng.v3(5.0);
            let v = rng.v3(3.0);
            let ob = ObstacleState {
                p: rng.v3(1.0),
                v: rng.v3(0.5),
                a: rng.v3(0.2),
                radius: 0.5,
            };
            let u = rng.v3(10.0);
            let rows = robust_rows(&p, &v, &gamma, &ob, poles, delta1, 0.05);
            if rows.iter().any(|r| r.margin(&u) < 0.0) {
                continue;
            }
            let th = rng.v3(1.0);
            let th = if th.norm() > 0.0 {
                th / th.norm() * delta1 * rng.unit()
            } else {
                th
            };
            let xi_true = lf2h(&p, &v, &gamma, &ob) + lglfh(&p, &ob).dot(&(u + th));
            let pt = poles.pi_theta(h(&p, &ob), h_dot(&p, &v, &ob));
            assert!(xi_true + pt >= -1e-9, "ξ={xi_true} Πθ={pt}");
            checked += 1;
        }
        assert!(checked > 100, "too few feasible samples: {checked}");
    }

    /// Two followers that both satisfy their reciprocal rows give
    /// ḧ + Πθ ≥ 0 for the pair, for every disturbance within the bound.
    #[test]
    fn reciprocal_rows_add_up_to_the_pair_ecbf() {
        let mut rng = Lcg::new(7);
        let poles = Poles {
            lambda1: 1.0,
            lambda2: 1.5,
        };
        let (bound, d2) = (0.4, 0.05);
        let mut checked = 0;
        for _ in 0..500 {
            let mut r3 = || rng.v3(3.0);
            let (pi, vi, pj, vj) = (r3(), r3(), r3(), r3());
            let (ui, uj) = (r3() * 4.0, r3() * 4.0);
            let (ti, tj) = (r3(), r3());
            let (ti, tj) = (ti * (bound / ti.norm()), tj * (bound / tj.norm()));
            let gamma = V3::new(-0.01, -0.02, -0.01);
            let radius = 1.0;
            let peer_of_i = ObstacleState {
                p: pj,
                v: vj,
                a: V3::zeros(),
                radius,
            };
            let peer_of_j = ObstacleState {
                p: pi,
                v: vi,
                a: V3::zeros(),
                radius,
            };
            let rows_i = reciprocal_rows(&pi, &vi, &gamma, &peer_of_i, poles, bound, d2);
            let rows_j = reciprocal_rows(&pj, &vj, &gamma, &peer_of_j, poles, bound, d2);
            let ok = |rows: &[Row; 2], u: &V3| rows.iter().all(|row| row.margin(u) >= 0.0);
            if !(ok(&rows_i, &ui) && ok(&rows_j, &uj)) {
                continue;
            }
            checked += 1;
            let (r, rd) = (pi - pj, vi - vj);
            let ai = gamma.component_mul(&vi) + ui + ti;
            let aj = gamma.component_mul(&vj) + uj + tj;
            let hdd = 2.0 * rd.dot(&rd) + 2.0 * r.dot(&(ai - aj));
            let hh = r.dot(&r) - radius * radius;
            let lhs = hdd + poles.pi_theta(hh, 2.0 * r.dot(&rd));
            assert!(lhs >= -1e-9, "pair ECBF violated: {lhs}");
        }
        assert!(
            checked > 50,
            "too few feasible samples ({checked}) to mean anything"
        );
    }
}
