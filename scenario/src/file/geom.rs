//! Small vector helpers for the geometric checks.

use crate::model::Vec3;

/// Euclidean distance |a − b|.
pub(super) fn dist3(a: &Vec3, b: &Vec3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Sum of the absolute values (a bound on the Euclidean norm that cannot
/// overflow where the norm does not).
pub(super) fn l1(v: &[f64]) -> f64 {
    v.iter().map(|x| x.abs()).sum()
}

/// Squared Euclidean norm |v|².
pub(super) fn norm_sq(v: &Vec3) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// A bound on |c0 + c1 t + c2 t² + ...| for 0 ≤ t ≤ `t_end`:
/// Σ |c_k| t_end^k (each term as exp(ln|c_k| + k ln t_end), so a small
/// coefficient of a high power does not overflow on its way).
pub(super) fn poly_reach(coeffs: &[f64], t_end: f64) -> f64 {
    coeffs
        .iter()
        .enumerate()
        .filter(|(_, c)| **c != 0.0)
        .map(|(k, c)| (c.abs().ln() + k as f64 * t_end.ln()).exp())
        .sum()
}
