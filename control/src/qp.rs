//! The safety filter: the quadratic program (39)/(43)
//!
//! `u* = argmin_{u ∈ U} |u − u_n|²  s.t.  g_k·u ≥ c_k  for every robust row (42)`
//!
//! with U the box |u_j| ≤ u_max_j, solved with clarabel.
//!
//! 1. Fast path: û = clamp(u_n, U). If û satisfies every row (tolerance 0) it
//!    is the exact optimum (it is the projection of u_n onto U, and it is
//!    feasible for the smaller set): status [`QpStatus::Skipped`], no solve.
//! 2. Rows implied by the box (satisfied by every u ∈ U) are dropped (exact:
//!    the feasible set is unchanged), and of parallel rows the strongest kept.
//! 3. One row binds, in closed form: for a row g·u ≥ c violated at u_n, the
//!    projection p = u_n + (c − g·u_n)/|g|² g onto its half-space. If p lies
//!    in U and satisfies every row (to [`PROJECTION_TOL`] relative: p sits on
//!    its own row up to rounding), it is the optimum: 2(p − u_n) = 2λg with
//!    λ ≥ 0 and that row active is the KKT system with every other
//!    multiplier zero, sufficient for this convex QP, whose optimum is
//!    unique: status [`QpStatus::Projected`], no solve. (The common case: a
//!    UAV near one obstacle; clarabel's solve costs ~25 µs, this ~0.1 µs.)
//! 4. Hard QP with clarabel: P = 2I, q = −2u_n; each row as `−g·u + s = −c`,
//!    the box as `±u_j + s = u_max_j`, s in the nonnegative cone. Accepted when
//!    clarabel reports Solved/AlmostSolved, the result is finite and no row is
//!    violated by more than 1e-6 relative ([`Row::scale`]): [`QpStatus::Solved`].
//! 5. Otherwise (typically rows contradicting the box, or two barriers
//!    contradicting each other) the slack-relaxed QP over (u, σ):
//!    `min |u − u_n|² + w σ²  s.t.  g_k·u + σ ≥ c_k,  σ ≥ 0,  u ∈ U` (box hard,
//!    w = `safety.slack_weight`): [`QpStatus::Relaxed`].
//! 6. If that fails too: clamp(u_n, U), [`QpStatus::Failed`].
//!
//! The output is always finite and inside U. Rows with non-finite data are
//! ignored (they cannot be enforced); the caller sanitises its inputs.

use crate::ecbf::Row;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus,
    SupportedConeT::NonnegativeConeT,
};
use state::{QpReport, QpStatus, V3};
use std::time::Instant;

/// Relative tolerance for "row satisfied" after a solve and for "row active".
pub const ROW_TOL: f64 = 1e-6;

/// Relative tolerance for "row satisfied" by a one-row projection (step 3
/// of the module documentation): rounding only, far below [`ROW_TOL`].
pub const PROJECTION_TOL: f64 = 1e-12;

/// Result of one filter evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterResult {
    pub u: V3,
    pub report: QpReport,
}

/// Clamp to the box, mapping NaN to 0 (so the result is always finite).
pub fn clamp_box(u: &V3, u_max: &V3) -> V3 {
    V3::from_fn(|j, _| {
        let x = u[j];
        let m = u_max[j].abs();
        if x.is_nan() {
            0.0
        } else {
            x.clamp(-m, m)
        }
    })
}

/// Reusable safety-filter QP (settings and work buffers).
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    u_max: V3,
    slack_weight: f64,
    /// For the hard QP (kept solvers) and the relaxed QP; see [`settings`].
    settings: DefaultSettings<f64>,
    relaxed_settings: DefaultSettings<f64>,
    rows: Vec<Row>,
    /// The rows passed to clarabel (those not implied by the box).
    solve_rows: Vec<Row>,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
    b: Vec<f64>,
    q: Vec<f64>,
    /// 1/|g| of each row of `solve_rows` (the row normalisation).
    inv_norms: Vec<f64>,
    solvers: Solvers,
}

/// clarabel settings: quiet, tight tolerances, bounded iterations.
///
/// `equilibrate`: clarabel's data scaling. Off for the hard QP, whose
/// solvers are kept between calls ([`Solvers`]: a kept solver must not
/// remember the scaling of the first problem it saw); its rows are
/// normalised instead ([`SafetyFilter::solve`]). On for the relaxed QP
/// (set up afresh each time: it is the rare path), where the slack's weight
/// w ≫ 1 needs it: without it clarabel ran out of iterations on two
/// contradicting rows (`infeasible_against_the_box_goes_relaxed`).
fn settings(equilibrate: bool) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .tol_ktratio(1e-8)
        // Iterative refinement costs ~5 µs of ~25 µs per solve on these 3–4
        // variable problems; termination is still certified by clarabel's
        // residual tests, and every result is re-checked against the rows.
        .iterative_refinement_enable(false)
        // Data updates need no presolve and no dropped zeros (and no chordal
        // decomposition, which needs clarabel's `sdp` feature, not enabled).
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .equilibrate_enable(equilibrate)
        .build()
        .unwrap_or_default()
}

/// Keep, of rows whose gradients point the same way, only the strongest.
/// Row g·u ≥ c is the half-space ĝ·u ≥ c/|g| (ĝ = g/|g|); for equal ĝ the
/// larger c/|g| implies the other, so the feasible set is unchanged. The two
/// robust rows (42) of one obstacle (Ξ1, Ξ2 scale the same 2rᵀ) always merge
/// into one: only one of them can bind.
fn merge_parallel(rows: &mut Vec<Row>) {
    let mut k = 0;
    while k < rows.len() {
        let gk = rows[k].g.norm();
        let mut j = k + 1;
        while j < rows.len() {
            let gj = rows[j].g.norm();
            let parallel =
                gk > 0.0 && gj > 0.0 && (rows[k].g / gk - rows[j].g / gj).norm() <= 1e-12;
            if parallel {
                if rows[j].c / gj > rows[k].c / gk {
                    rows[k] = rows[j];
                }
                rows.swap_remove(j);
            } else {
                j += 1;
            }
        }
        k += 1;
    }
}

impl SafetyFilter {
    /// Filter for the input box |u_j| ≤ u_max_j and slack weight w.
    pub fn new(u_max: V3, slack_weight: f64) -> Self {
        Self {
            u_max: u_max.abs(),
            slack_weight: if slack_weight.is_finite() && slack_weight > 0.0 {
                slack_weight
            } else {
                1e4
            },
            settings: settings(false),
            relaxed_settings: settings(true),
            rows: Vec::with_capacity(16),
            solve_rows: Vec::with_capacity(16),
            colptr: Vec::with_capacity(8),
            rowval: Vec::with_capacity(64),
            nzval: Vec::with_capacity(64),
            b: Vec::with_capacity(32),
            q: Vec::with_capacity(4),
            inv_norms: Vec::with_capacity(16),
            solvers: Solvers::default(),
        }
    }

    pub fn u_max(&self) -> V3 {
        self.u_max
    }

    /// The filter (see the module documentation).
    pub fn filter(&mut self, u_n: &V3, rows: &[Row]) -> FilterResult {
        self.rows.clear();
        self.rows.extend(
            rows.iter()
                .filter(|r| r.c.is_finite() && r.g.iter().all(|x| x.is_finite())),
        );
        let n_rows = rows.len() as u32;
        let clamped = clamp_box(u_n, &self.u_max);
        if self.rows.iter().all(|r| r.margin(&clamped) >= 0.0) {
            return FilterResult {
                u: clamped,
                report: QpReport {
                    status: QpStatus::Skipped,
                    solve_us: 0.0,
                    active_rows: self.count_active(&clamped),
                    rows: n_rows,
                },
            };
        }
        let un = if u_n.iter().all(|x| x.is_finite()) {
            *u_n
        } else {
            clamped
        };

        // Rows implied by the box (g·u ≥ c for every u ∈ U, i.e.
        // −Σ_j |g_j| u_max_j ≥ c) can never be active: dropping them leaves the
        // feasible set, hence the optimum, unchanged and shrinks the KKT system.
        self.solve_rows.clear();
        let umax = self.u_max;
        self.solve_rows
            .extend(self.rows.iter().filter(|r| -r.g.abs().dot(&umax) < r.c));
        merge_parallel(&mut self.solve_rows);

        let t0 = Instant::now();
        let (u, status) = if let Some(p) = self.one_row_optimum(&un) {
            (p, QpStatus::Projected)
        } else {
            match self.solve(&un, false) {
                Some(u) if self.max_violation(&u) <= ROW_TOL => (u, QpStatus::Solved),
                _ => match self.solve(&un, true) {
                    Some(u) => (u, QpStatus::Relaxed),
                    None => (clamped, QpStatus::Failed),
                },
            }
        };
        let solve_us = t0.elapsed().as_secs_f64() * 1e6;
        FilterResult {
            u,
            report: QpReport {
                status,
                solve_us,
                active_rows: self.count_active(&u),
                rows: n_rows,
            },
        }
    }

    /// Step 3 of the module documentation: the optimum when one row binds,
    /// in closed form (`None`: no single row's projection is the optimum).
    fn one_row_optimum(&self, u_n: &V3) -> Option<V3> {
        self.solve_rows.iter().find_map(|r| {
            let (m, g2) = (r.margin(u_n), r.g.norm_squared());
            if m >= 0.0 || g2 <= 0.0 {
                return None; // not violated at u_n, or no direction
            }
            let p = u_n - m / g2 * r.g;
            let in_box = (0..3).all(|j| p[j].abs() <= self.u_max[j]);
            let feasible = self
                .rows
                .iter()
                .all(|s| s.margin(&p) >= -PROJECTION_TOL * s.scale(&p));
            (in_box && feasible).then_some(p)
        })
    }

    fn count_active(&self, u: &V3) -> u32 {
        self.rows
            .iter()
            .filter(|r| r.margin(u) < ROW_TOL * r.scale(u))
            .count() as u32
    }

    /// Largest relative row violation `(c − g·u)/scale` (≤ 0 when feasible).
    fn max_violation(&self, u: &V3) -> f64 {
        self.rows
            .iter()
            .map(|r| -r.margin(u) / r.scale(u))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// One clarabel solve; `relaxed` adds the slack σ. Returns the (box-clamped)
    /// u when clarabel reports Solved/AlmostSolved with a finite result.
    ///
    /// Each robust row is divided by |g| (the whole row, σ's coefficient
    /// included, so the problem is unchanged): the rows reach clarabel with
    /// unit normals, like the box rows, in place of clarabel's equilibration
    /// (which is off, see [`Solvers`]).
    fn solve(&mut self, u_n: &V3, relaxed: bool) -> Option<V3> {
        let nr = self.solve_rows.len();
        let n = if relaxed { 4 } else { 3 };
        let nb = 6;
        // Constraint rows: [robust rows (nr)] [box: +u_j, −u_j for j=0..3] [σ ≥ 0]
        let m = nr + nb + usize::from(relaxed);
        // 1/|g| of each row, once.
        self.inv_norms.clear();
        self.inv_norms.extend(self.solve_rows.iter().map(|r| {
            let g = r.g.norm();
            if g > 0.0 {
                1.0 / g
            } else {
                1.0
            }
        }));
        self.colptr.clear();
        self.rowval.clear();
        self.nzval.clear();
        self.b.clear();
        self.colptr.push(0);
        for j in 0..3 {
            for (k, (r, s)) in self.solve_rows.iter().zip(&self.inv_norms).enumerate() {
                self.rowval.push(k);
                self.nzval.push(-r.g[j] * s);
            }
            self.rowval.push(nr + 2 * j);
            self.nzval.push(1.0);
            self.rowval.push(nr + 2 * j + 1);
            self.nzval.push(-1.0);
            self.colptr.push(self.rowval.len());
        }
        if relaxed {
            for (k, s) in self.inv_norms.iter().enumerate() {
                self.rowval.push(k);
                self.nzval.push(-s);
            }
            self.rowval.push(nr + nb);
            self.nzval.push(-1.0);
            self.colptr.push(self.rowval.len());
        }
        for (r, s) in self.solve_rows.iter().zip(&self.inv_norms) {
            self.b.push(-r.c * s);
        }
        for j in 0..3 {
            self.b.push(self.u_max[j]);
            self.b.push(self.u_max[j]);
        }
        if relaxed {
            self.b.push(0.0);
        }
        self.q.clear();
        self.q
            .extend([-2.0 * u_n.x, -2.0 * u_n.y, -2.0 * u_n.z, 0.0]);
        self.q.truncate(n);

        let mut fresh = None;
        let slot = if relaxed {
            &mut fresh
        } else {
            self.solvers.slot(nr)
        };
        // A kept solver takes the new values in place (same sparsity: the
        // pattern depends only on nr); a new row count, or an update clarabel
        // refuses, sets one up.
        let updated = slot.as_mut().is_some_and(|s| {
            s.update_A(&self.nzval).is_ok()
                && s.update_b(&self.b).is_ok()
                && s.update_q(&self.q).is_ok()
        });
        if !updated {
            let a = CscMatrix::new(
                m,
                n,
                std::mem::take(&mut self.colptr),
                std::mem::take(&mut self.rowval),
                std::mem::take(&mut self.nzval),
            );
            let (p, settings) = if relaxed {
                (
                    CscMatrix::new(
                        4,
                        4,
                        vec![0, 1, 2, 3, 4],
                        vec![0, 1, 2, 3],
                        vec![2.0, 2.0, 2.0, 2.0 * self.slack_weight],
                    ),
                    &self.relaxed_settings,
                )
            } else {
                (
                    CscMatrix::new(3, 3, vec![0, 1, 2, 3], vec![0, 1, 2], vec![2.0, 2.0, 2.0]),
                    &self.settings,
                )
            };
            let cones = [NonnegativeConeT(m)];
            let solver = DefaultSolver::new(&p, &self.q, &a, &self.b, &cones, settings.clone());
            // Give the buffers back (clarabel keeps its own copy).
            self.colptr = a.colptr;
            self.rowval = a.rowval;
            self.nzval = a.nzval;
            *slot = solver.ok();
        }
        let solver = slot.as_mut()?;
        solver.solve();
        let sol = &solver.solution;
        if !matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            return None;
        }
        let u = V3::new(*sol.x.first()?, *sol.x.get(1)?, *sol.x.get(2)?);
        if u.iter().all(|x| x.is_finite()) {
            // Interior-point iterates sit a hair inside/outside the bounds.
            Some(clamp_box(&u, &self.u_max))
        } else {
            None
        }
    }
}

/// The clarabel solvers a [`SafetyFilter`] keeps between calls for the
/// hard QP, one per number of rows passed to clarabel: a repeat solve only
/// overwrites the data (`update_A`/`update_b`/`update_q`), which saves
/// clarabel's setup (allocation, symbolic factorisation) on every tick a
/// barrier is active.
///
/// With clarabel's equilibration off (see [`settings`]) a kept solver has
/// no memory of earlier problems: its result is bit for bit that of a
/// freshly set-up one (checked by `kept_solvers_match_fresh_ones`). So the
/// control law stays a function of its inputs, a restarted agent computes
/// what an uninterrupted one would, and a clone may start empty.
#[derive(Default)]
struct Solvers {
    by_rows: Vec<Option<DefaultSolver<f64>>>,
}

impl Solvers {
    fn slot(&mut self, rows: usize) -> &mut Option<DefaultSolver<f64>> {
        if self.by_rows.len() <= rows {
            self.by_rows.resize_with(rows + 1, || None);
        }
        &mut self.by_rows[rows]
    }
    fn kept(&self) -> usize {
        self.by_rows.iter().filter(|s| s.is_some()).count()
    }
}

impl Clone for Solvers {
    /// Empty: a kept solver is only a cache (see the type's documentation).
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for Solvers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Solvers")
            .field("kept", &self.kept())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testsupport::Lcg;

    fn filter() -> SafetyFilter {
        SafetyFilter::new(V3::repeat(15.0), 1e4)
    }

    /// The row g·u ≥ c.
    fn row(g: [f64; 3], c: f64) -> Row {
        Row { g: V3::from(g), c }
    }

    #[test]
    fn skipped_when_nominal_is_feasible() {
        let mut f = filter();
        let un = V3::new(1.0, -2.0, 3.0);
        let rows = [Row {
            g: V3::new(1.0, 0.0, 0.0),
            c: 0.0,
        }];
        let r = f.filter(&un, &rows);
        assert_eq!(r.report.status, QpStatus::Skipped);
        assert_eq!(r.u, un);
        assert_eq!(r.report.solve_us, 0.0);
        assert_eq!(r.report.active_rows, 0);
        assert_eq!(r.report.rows, 1);
        // Outside the box: clamped, still skipped.
        let r = f.filter(&V3::new(20.0, 0.0, 0.0), &rows);
        assert_eq!(r.u, V3::new(15.0, 0.0, 0.0));
        assert_eq!(r.report.status, QpStatus::Skipped);
    }

    #[test]
    fn single_row_is_a_projection() {
        let mut f = filter();
        let un = V3::new(-3.0, 1.0, 0.0);
        let g = V3::new(1.0, 1.0, 0.0);
        let rows = [Row { g, c: 2.0 }];
        let r = f.filter(&un, &rows);
        assert_eq!(r.report.status, QpStatus::Projected);
        // Projection onto the halfspace g·u ≥ 2: u = un + (2 − g·un)/|g|² g
        let expect = un + (2.0 - g.dot(&un)) / g.norm_squared() * g;
        assert!((r.u - expect).norm() < 1e-12, "{:?} vs {expect:?}", r.u);
        assert_eq!(r.report.active_rows, 1);
        assert!(r.report.solve_us >= 0.0);
    }

    /// The closed form stands aside where one row's projection is not the
    /// optimum: it leaves the box, or breaks another row.
    #[test]
    fn a_projection_outside_the_box_or_another_row_goes_to_clarabel() {
        let mut f = filter();
        // u_x + u_y ≥ 28 from u_n = 0: the projection (14, 14) is inside
        // |u| ≤ 15; with u_x + 0.1 u_y ≥ 16 it is not.
        let un = V3::zeros();
        let inside = [row([1.0, 1.0, 0.0], 28.0)];
        assert_eq!(f.filter(&un, &inside).report.status, QpStatus::Projected);
        let outside = [row([1.0, 0.1, 0.0], 16.0)];
        let r = f.filter(&un, &outside);
        assert_eq!(r.report.status, QpStatus::Solved);
        assert!(
            (r.u.x - 15.0).abs() < 1e-6 && (r.u.y - 10.0).abs() < 1e-5,
            "{:?}",
            r.u
        );
        // Two rows that both bind: u_x ≥ 1 and u_y ≥ 1 from u_n = 0; each
        // projection breaks the other row; the optimum is (1, 1, 0).
        let two = [row([1.0, 0.0, 0.0], 1.0), row([0.0, 1.0, 0.0], 1.0)];
        let r = f.filter(&un, &two);
        assert_eq!(r.report.status, QpStatus::Solved);
        assert!((r.u - V3::new(1.0, 1.0, 0.0)).norm() < 1e-6, "{:?}", r.u);
    }

    #[test]
    fn infeasible_against_the_box_goes_relaxed() {
        let mut f = filter();
        let un = V3::zeros();
        // u_x ≥ 20 contradicts |u_x| ≤ 15.
        let rows = [Row {
            g: V3::new(1.0, 0.0, 0.0),
            c: 20.0,
        }];
        let r = f.filter(&un, &rows);
        assert_eq!(r.report.status, QpStatus::Relaxed);
        assert!(r.u.iter().all(|x| x.is_finite()));
        assert!((r.u.x - 15.0).abs() < 1e-5, "{:?}", r.u);
        assert!(r.u.y.abs() < 1e-6 && r.u.z.abs() < 1e-6);
        // Contradicting rows.
        let rows = [
            Row {
                g: V3::new(1.0, 0.0, 0.0),
                c: 1.0,
            },
            Row {
                g: V3::new(-1.0, 0.0, 0.0),
                c: 1.0,
            },
        ];
        let r = f.filter(&V3::new(0.0, 2.0, 0.0), &rows);
        assert_eq!(r.report.status, QpStatus::Relaxed);
        assert!(
            r.u.x.abs() < 1e-5 && (r.u.y - 2.0).abs() < 1e-5,
            "{:?}",
            r.u
        );
    }

    #[test]
    fn never_nan() {
        let mut f = filter();
        let rows = [Row {
            g: V3::new(1.0, 0.0, 0.0),
            c: 1.0,
        }];
        let r = f.filter(&V3::new(f64::NAN, 1.0, f64::INFINITY), &rows);
        assert!(r.u.iter().all(|x| x.is_finite()), "{:?}", r.u);
        let bad = [Row {
            g: V3::new(f64::NAN, 0.0, 0.0),
            c: 1.0,
        }];
        let r = f.filter(&V3::new(0.0, 1.0, 0.0), &bad);
        assert!(r.u.iter().all(|x| x.is_finite()));
    }

    /// Check KKT of min |u−u_n|² s.t. rows and box at `u`: primal feasibility and
    /// that u_n − u lies in the cone of active constraint normals (solved by
    /// projected gradient on the multipliers, i.e. NNLS).
    fn kkt_residual(u: &V3, un: &V3, rows: &[Row], umax: f64) -> (f64, f64) {
        let mut normals: Vec<V3> = Vec::new();
        let mut viol: f64 = 0.0;
        for r in rows {
            let m = r.margin(u);
            viol = viol.max(-m / r.scale(u));
            if m < 1e-5 * r.scale(u) {
                normals.push(r.g);
            }
        }
        for j in 0..3 {
            viol = viol.max((u[j].abs() - umax) / umax);
            let mut e = V3::zeros();
            if u[j] > umax - 1e-6 {
                e[j] = -1.0;
                normals.push(e);
            } else if u[j] < -umax + 1e-6 {
                e[j] = 1.0;
                normals.push(e);
            }
        }
        // Stationarity: 2(u − u_n) = Σ μ_k n_k, μ ≥ 0. NNLS by projected gradient.
        let target = 2.0 * (u - un);
        let mut mu = vec![0.0; normals.len()];
        let lip: f64 = normals
            .iter()
            .map(|n| n.norm_squared())
            .sum::<f64>()
            .max(1e-12);
        for _ in 0..20000 {
            let mut res = -target;
            for (k, n) in normals.iter().enumerate() {
                res += mu[k] * n;
            }
            for (k, n) in normals.iter().enumerate() {
                mu[k] = (mu[k] - n.dot(&res) / lip).max(0.0);
            }
        }
        let mut res = -target;
        for (k, n) in normals.iter().enumerate() {
            res += mu[k] * n;
        }
        (viol, res.norm() / (1.0 + target.norm()))
    }

    #[test]
    fn random_battery_satisfies_kkt() {
        let mut rng = Lcg::new(2024);
        let mut f = SafetyFilter::new(V3::repeat(5.0), 1e4);
        let (mut solved, mut projected) = (0, 0);
        for case in 0..200 {
            let un = rng.v3(8.0);
            let nrows = 1 + (rng.unit() * 4.0) as usize;
            // Rows built to be feasible at a random interior point u0.
            let u0 = rng.v3(4.0);
            let rows: Vec<Row> = (0..nrows)
                .map(|_| {
                    let g = rng.v3(3.0);
                    let c = g.dot(&u0) - rng.unit();
                    Row { g, c }
                })
                .collect();
            let r = f.filter(&un, &rows);
            assert!(
                matches!(
                    r.report.status,
                    QpStatus::Skipped | QpStatus::Projected | QpStatus::Solved
                ),
                "case {case}: {:?}",
                r.report
            );
            let (viol, stat) = kkt_residual(&r.u, &un, &rows, 5.0);
            assert!(viol <= 1e-6, "case {case}: violation {viol}");
            assert!(stat < 1e-4, "case {case}: stationarity {stat} u={:?}", r.u);
            // No feasible point on a coarse grid is closer to u_n.
            let d = (r.u - un).norm_squared();
            for i in 0..11 {
                for j in 0..11 {
                    for k in 0..11 {
                        let w = V3::new(i as f64, j as f64, k as f64) - V3::repeat(5.0);
                        if rows.iter().all(|r| r.margin(&w) >= 0.0) {
                            assert!((w - un).norm_squared() >= d - 1e-6, "case {case}");
                        }
                    }
                }
            }
            match r.report.status {
                QpStatus::Solved => solved += 1,
                QpStatus::Projected => projected += 1,
                _ => {}
            }
        }
        assert!(
            solved > 30 && projected > 30,
            "battery exercised clarabel {solved} and the closed form {projected} times"
        );
    }

    /// A filter that kept its solvers over a long mixed history (hard and
    /// relaxed, every row count) answers bit for bit as a fresh filter.
    #[test]
    fn kept_solvers_match_fresh_ones() {
        let mut rng = Lcg::new(77);
        let mut kept = SafetyFilter::new(V3::repeat(5.0), 1e4);
        let mut reused = 0;
        for case in 0..300 {
            let un = rng.v3(8.0);
            let nrows = 1 + (rng.unit() * 4.0) as usize;
            let rows: Vec<Row> = (0..nrows)
                .map(|_| Row {
                    g: rng.v3(30.0),
                    // Mostly feasible, some contradicting the box (relaxed).
                    c: rng.unit() * 60.0 - 20.0,
                })
                .collect();
            let before = kept.solvers.kept();
            let a = kept.filter(&un, &rows);
            let b = SafetyFilter::new(V3::repeat(5.0), 1e4).filter(&un, &rows);
            assert_eq!(a.report.status, b.report.status, "case {case}");
            assert_eq!(a.u, b.u, "case {case}: {:?}", a.report);
            let clarabel = !matches!(a.report.status, QpStatus::Skipped | QpStatus::Projected);
            if clarabel && before == kept.solvers.kept() {
                reused += 1;
            }
        }
        assert!(reused > 100, "only {reused} solves reused a kept solver");
        // A clone starts with no solvers and answers the same.
        let mut c = kept.clone();
        assert!(kept.solvers.kept() > 0);
        assert_eq!(c.solvers.kept(), 0);
        let rows = [Row {
            g: V3::new(1.0, 2.0, 0.5),
            c: 3.0,
        }];
        let un = V3::new(-1.0, 0.0, 0.0);
        assert_eq!(c.filter(&un, &rows).u, kept.filter(&un, &rows).u);
    }

    #[test]
    fn merging_parallel_rows_keeps_the_feasible_set() {
        let mut rng = crate::testsupport::Lcg::new(11);
        for _ in 0..200 {
            let g = rng.v3(2.0);
            let other = rng.v3(2.0);
            let rows = vec![
                Row {
                    g,
                    c: rng.unit() - 0.5,
                },
                Row {
                    g: 3.0 * g,
                    c: 3.0 * (rng.unit() - 0.5),
                },
                Row {
                    g: other,
                    c: rng.unit() - 0.5,
                },
                Row {
                    g: -g,
                    c: rng.unit() - 2.0,
                },
            ];
            let mut merged = rows.clone();
            merge_parallel(&mut merged);
            assert_eq!(merged.len(), 3, "g and 3g merge, -g and other stay");
            for _ in 0..50 {
                let u = rng.v3(3.0);
                let all = |rs: &[Row]| rs.iter().all(|r| r.margin(&u) >= 0.0);
                assert_eq!(all(&rows), all(&merged));
            }
        }
    }
}
