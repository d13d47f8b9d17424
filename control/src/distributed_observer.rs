//! Fixed-time distributed observer (16) and its settling-time bound (17).
//!
//! Follower i holds `chi` (χ_i, its estimate of the leader position p_0) and
//! `zeta` (ς_i, its estimate of the leader velocity v_0):
//!
//! ```text
//! e_χ = Σ_j a_ij (χ_i − χ_j) + a_i0 (χ_i − p_0)
//! e_ς = Σ_j a_ij (ς_i − ς_j) + a_i0 (ς_i − v_0)
//! χ̇_i = −k1 sig(e_χ)^{a1/a2} − k2 sig(e_χ)^{b1/b2} + ς_i
//! ς̇_i = −k1 sig(e_ς)^{a1/a2} − k2 sig(e_ς)^{b1/b2} − k3 sign(e_ς)
//! ```
//!
//! Discretisation: forward Euler at the tick, `χ_{k+1} = χ_k + dt χ̇_k`,
//! `ς_{k+1} = ς_k + dt ς̇_k`. The neighbour estimates an agent receives at tick
//! k are the neighbours' post-update values of tick k−1, i.e. `χ_{j,k}`, and
//! the leader view is `p_0(t_k)`, so one update is the synchronous (Jacobi)
//! Euler step of (16) for the whole network. Sums run over the neighbours in
//! the order given (the caller passes them sorted by id) so every mode gets
//! bit-identical results.

use crate::sig::{sig_v, sign_v};
use nalgebra::{DMatrix, SymmetricEigen};
use scenario::{Graph, ObserverGains};
use state::V3;

/// Result of one observer update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverStep {
    /// χ_k, ς_k: the estimates *before* the update (consistent with p(t_k)).
    pub chi: V3,
    pub zeta: V3,
    /// χ̇_k, ς̇_k of (16) (ς̇ is needed by α̇ in (25)).
    pub chi_dot: V3,
    pub zeta_dot: V3,
    /// Number of neighbour/leader terms that were actually summed.
    pub terms: usize,
}

/// State (χ_i, ς_i) of the distributed observer (16) of one follower.
#[derive(Debug, Clone, PartialEq)]
pub struct DistributedObserver {
    gains: ObserverGains,
    chi: V3,
    zeta: V3,
}

impl DistributedObserver {
    /// Observer with initial estimate (χ_i(0), ς_i(0)).
    pub fn new(gains: ObserverGains, chi0: V3, zeta0: V3) -> Self {
        Self {
            gains,
            chi: chi0,
            zeta: zeta0,
        }
    }

    /// Current (χ_i, ς_i).
    pub fn estimate(&self) -> (V3, V3) {
        (self.chi, self.zeta)
    }

    /// χ̇, ς̇ of (16) for the given neighbour estimates `(χ_j, ς_j)` (a_ij = 1
    /// for each one given) and optional leader state `(p_0, v_0)` (a_i0 = 1
    /// when present), without changing the state.
    pub fn derivative<I>(&self, neighbours: I, leader: Option<(V3, V3)>) -> ObserverStep
    where
        I: IntoIterator<Item = (V3, V3)>,
    {
        let g = &self.gains;
        let mut e_chi = V3::zeros();
        let mut e_zeta = V3::zeros();
        let mut terms = 0usize;
        for (chi_j, zeta_j) in neighbours {
            e_chi += self.chi - chi_j;
            e_zeta += self.zeta - zeta_j;
            terms += 1;
        }
        if let Some((p0, v0)) = leader {
            e_chi += self.chi - p0;
            e_zeta += self.zeta - v0;
            terms += 1;
        }
        let chi_dot = -g.k1 * sig_v(&e_chi, g.a) - g.k2 * sig_v(&e_chi, g.b) + self.zeta;
        let zeta_dot =
            -g.k1 * sig_v(&e_zeta, g.a) - g.k2 * sig_v(&e_zeta, g.b) - g.k3 * sign_v(&e_zeta);
        ObserverStep {
            chi: self.chi,
            zeta: self.zeta,
            chi_dot,
            zeta_dot,
            terms,
        }
    }

    /// One forward-Euler step of (16) of length `dt`. Returns the pre-update
    /// estimates and the derivatives. A step whose result would not be finite
    /// is not applied (the state is kept) and the derivatives returned are zero.
    pub fn step<I>(&mut self, neighbours: I, leader: Option<(V3, V3)>, dt: f64) -> ObserverStep
    where
        I: IntoIterator<Item = (V3, V3)>,
    {
        let mut d = self.derivative(neighbours, leader);
        let chi = self.chi + dt * d.chi_dot;
        let zeta = self.zeta + dt * d.zeta_dot;
        if chi.iter().chain(zeta.iter()).all(|x| x.is_finite())
            && d.chi_dot
                .iter()
                .chain(d.zeta_dot.iter())
                .all(|x| x.is_finite())
        {
            self.chi = chi;
            self.zeta = zeta;
        } else {
            d.chi_dot = V3::zeros();
            d.zeta_dot = V3::zeros();
        }
        d
    }
}

/// H = L_F + B of Lemma 4: the Laplacian of the followers' subgraph plus
/// B = diag(a_10, …, a_N0).
pub fn h_matrix(graph: &Graph, n: usize) -> DMatrix<f64> {
    let mut h = DMatrix::<f64>::zeros(n, n);
    for &(i, j) in &graph.edges {
        if i < n && j < n && i != j {
            h[(i, i)] += 1.0;
            h[(j, j)] += 1.0;
            h[(i, j)] -= 1.0;
            h[(j, i)] -= 1.0;
        }
    }
    for &i in &graph.leader_edges {
        if i < n {
            h[(i, i)] += 1.0;
        }
    }
    h
}

/// λ_min(H) (symmetric eigen-decomposition). Positive iff every follower has a
/// path to the leader (Assumption 1).
pub fn lambda_min_h(graph: &Graph, n: usize) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let eig = SymmetricEigen::new(h_matrix(graph, n));
    eig.eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// Fixed-time bound (17) of the distributed observer, with `a = a1/a2 > 1`,
/// `b = b1/b2 ∈ (0,1)`:
///
/// `T = 2/(k1 N^{(1−a)/2} λmin(H) (a−1)) + 2/(k2 λmin(H) (1−b))`
///
/// (the same as `2a2/(k1 N^{(1−a1/a2)/2} λmin(a1−a2)) + 2b2/(k2 λmin(b2−b1))`).
/// Returns `None` when the bound does not exist (λmin(H) ≤ 0, i.e. some
/// follower has no path to the leader, or exponents out of range).
pub fn fixed_time_bound(gains: &ObserverGains, graph: &Graph, n: usize) -> Option<f64> {
    let lmin = lambda_min_h(graph, n);
    if lmin <= 1e-12 || gains.a <= 1.0 || gains.b <= 0.0 || gains.b >= 1.0 {
        return None;
    }
    let nn = n as f64;
    let t1 = 2.0 / (gains.k1 * nn.powf((1.0 - gains.a) / 2.0) * lmin * (gains.a - 1.0));
    let t2 = 2.0 / (gains.k2 * lmin * (1.0 - gains.b));
    Some(t1 + t2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testsupport::paper_scenario;

    #[test]
    fn h_matrix_of_paper_graph() {
        let sc = paper_scenario();
        let h = h_matrix(&sc.graph, 4);
        let expect = DMatrix::from_row_slice(
            4,
            4,
            &[
                2.0, 0.0, -1.0, 0.0, //
                0.0, 3.0, -1.0, -1.0, //
                -1.0, -1.0, 2.0, 0.0, //
                0.0, -1.0, 0.0, 1.0,
            ],
        );
        assert_eq!(h, expect);
        let lmin = lambda_min_h(&sc.graph, 4);
        // λmin must satisfy det(H − λI) = 0 and be positive (connected to leader).
        let det = (h - DMatrix::identity(4, 4) * lmin).determinant();
        assert!(lmin > 0.0 && det.abs() < 1e-9, "lmin={lmin} det={det}");
    }

    #[test]
    fn bound_absent_without_leader_path() {
        let mut sc = paper_scenario();
        sc.graph.edges = vec![(0, 2), (1, 2)]; // follower 3 isolated
        assert!(fixed_time_bound(&sc.observer, &sc.graph, 4).is_none());
        let sc = paper_scenario();
        let t = fixed_time_bound(&sc.observer, &sc.graph, 4).unwrap();
        assert!(t.is_finite() && t > 0.0);
    }

    #[test]
    fn single_follower_with_leader_moves_towards_it() {
        let sc = paper_scenario();
        let mut obs = DistributedObserver::new(sc.observer, V3::new(10.0, 0.0, 0.0), V3::zeros());
        let s = obs.step(std::iter::empty(), Some((V3::zeros(), V3::zeros())), 1e-3);
        assert!(s.chi_dot.x < 0.0 && s.chi_dot.y == 0.0);
        assert!(obs.estimate().0.x < 10.0);
    }
}
