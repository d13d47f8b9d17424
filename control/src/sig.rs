//! The paper's power functions: `sig(x)^a = |x|^a sign(x)` (Section 3.1, below
//! (10)), the signum function, and the derivative of `sig^a` needed by the
//! time derivative α̇ of the virtual control (23) inside the nominal law (25).
//!
//! # Why a regularised derivative
//!
//! α (23) contains `γ2 sig^{m1/m2}(z1)` with `0 < m1/m2 < 1`. Its exact
//! derivative `d/dz sig^a(z) = a |z|^{a-1}` is unbounded as `z → 0` (for
//! a = 1/2 it behaves like `1/(2 sqrt|z|)`), so α̇, and with it u_n, would blow
//! up exactly when the tracking error z1 converges. For `a < 1` we therefore use
//! `a (z² + ε²)^{(a-1)/2}`: equal to the exact derivative up to O(ε²/z²) for
//! |z| ≫ ε, bounded by `a ε^{a-1}` at z = 0, smooth, and always positive (the
//! sign structure of the law is kept). ε is `control.sig_eps` of the scenario.
//! For `a ≥ 1` the derivative is continuous and the exact `a |z|^{a-1}` is used.

use crate::V3;

/// Signum with `sign(0) = 0` (the paper's `sign(•)`).
#[inline]
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `x^a` for `x ≥ 0`. Every shipped scenario's fixed-time exponents are 1/2
/// and 3/2 (with −1/4 in the regularised derivative, and 1/2 as the
/// derivative's exponent of 3/2): those are computed with `sqrt`, which is
/// correctly rounded and needs no tables (glibc's `pow` reads ~4 KB of them,
/// cold in an agent process after its core ran 31 others: `pow` was 12 % of
/// a 64-agent realtime agent's CPU). `x·sqrt(x)` and `1/sqrt(sqrt(x))` are
/// within a few ulp of `powf` (tested); any other exponent goes to `powf`.
#[inline]
pub fn pow_nonneg(x: f64, a: f64) -> f64 {
    if a == 0.5 {
        x.sqrt()
    } else if a == 1.5 {
        x * x.sqrt()
    } else if a == -0.25 {
        1.0 / x.sqrt().sqrt()
    } else if a == 1.0 {
        x
    } else {
        x.powf(a)
    }
}

/// `sig(x)^a = |x|^a sign(x)`.
#[inline]
pub fn sig(x: f64, a: f64) -> f64 {
    if x == 0.0 {
        0.0
    } else {
        pow_nonneg(x.abs(), a) * sign(x)
    }
}

/// Elementwise `sig(v)^a`.
#[inline]
pub fn sig_v(v: &V3, a: f64) -> V3 {
    V3::new(sig(v.x, a), sig(v.y, a), sig(v.z, a))
}

/// Elementwise `sign(v)`.
#[inline]
pub fn sign_v(v: &V3) -> V3 {
    V3::new(sign(v.x), sign(v.y), sign(v.z))
}

/// d/dz sig^a(z): exact `a |z|^{a-1}` for `a ≥ 1`, regularised
/// `a (z² + ε²)^{(a-1)/2}` for `a < 1` (see the module documentation).
#[inline]
pub fn dsig(z: f64, a: f64, eps: f64) -> f64 {
    if a >= 1.0 {
        if a == 1.0 {
            1.0
        } else {
            a * pow_nonneg(z.abs(), a - 1.0)
        }
    } else {
        a * pow_nonneg(z * z + eps * eps, 0.5 * (a - 1.0))
    }
}

/// Elementwise d/dz sig^a(z) (the diagonal of the Jacobian of `sig_v`).
#[inline]
pub fn dsig_v(z: &V3, a: f64, eps: f64) -> V3 {
    V3::new(dsig(z.x, a, eps), dsig(z.y, a, eps), dsig(z.z, a, eps))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite positives.
    fn ulps(a: f64, b: f64) -> u64 {
        a.to_bits().abs_diff(b.to_bits())
    }

    #[test]
    fn the_sqrt_exponents_agree_with_powf_to_a_few_ulp() {
        // Magnitudes the observers and the law meet, 1e-12 to 1e6, and a
        // dense sweep around 1.
        let xs = (0..4000)
            .map(|i| 10f64.powf(-12.0 + 18.0 * i as f64 / 3999.0))
            .chain((1..2000).map(|i| i as f64 / 1000.0));
        for x in xs {
            for a in [0.5, 1.5, -0.25] {
                let (fast, pow) = (pow_nonneg(x, a), x.powf(a));
                assert!(ulps(fast, pow) <= 2, "{x}^{a}: {fast} against powf {pow}");
            }
            assert_eq!(pow_nonneg(x, 1.0), x);
            // Other exponents are powf itself.
            assert_eq!(pow_nonneg(x, 0.7).to_bits(), x.powf(0.7).to_bits());
        }
        assert_eq!(pow_nonneg(0.0, 0.5), 0.0);
        assert_eq!(pow_nonneg(0.0, 1.5), 0.0);
        assert_eq!(pow_nonneg(0.0, -0.25), f64::INFINITY);
        assert_eq!(pow_nonneg(f64::INFINITY, 1.5), f64::INFINITY);
        assert!(pow_nonneg(f64::NAN, 0.5).is_nan());
    }

    #[test]
    fn sig_values() {
        assert_eq!(sig(4.0, 0.5), 2.0);
        assert_eq!(sig(-4.0, 0.5), -2.0);
        assert_eq!(sig(0.0, 0.5), 0.0);
        assert_eq!(sig(-2.0, 2.0), -4.0);
        assert_eq!(sign(0.0), 0.0);
        assert_eq!(sign(-3.0), -1.0);
        let v = sig_v(&V3::new(9.0, -1.0, 0.0), 1.5);
        assert_eq!(v, V3::new(27.0, -1.0, 0.0));
    }

    #[test]
    fn derivative_matches_finite_difference_away_from_zero() {
        for &a in &[0.5, 1.5, 2.0, 0.75] {
            for &z in &[-3.0, -0.7, 0.2, 1.3, 5.0] {
                let h = 1e-6;
                let fd = (sig(z + h, a) - sig(z - h, a)) / (2.0 * h);
                let d = dsig(z, a, 1e-6);
                assert!(
                    (fd - d).abs() < 1e-5 * (1.0 + fd.abs()),
                    "a={a} z={z} fd={fd} d={d}"
                );
            }
        }
    }

    #[test]
    fn regularised_derivative_is_bounded_at_zero() {
        let eps = 1e-3;
        let d0 = dsig(0.0, 0.5, eps);
        assert!(d0.is_finite());
        assert!((d0 - 0.5 * eps.powf(-0.5)).abs() < 1e-9);
        // Monotone decreasing in |z| and below the bound everywhere.
        let mut prev = d0;
        for k in 1..100 {
            let z = k as f64 * 1e-3;
            let d = dsig(z, 0.5, eps);
            assert!(d <= prev && d <= d0);
            prev = d;
        }
    }
}
