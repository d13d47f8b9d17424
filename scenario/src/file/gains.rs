//! The controller's gain tables: `[control]` (23), (25), `[observer]` (16)
//! with Lemma 4, `[disturbance_observer]` (10) with Lemma 3.

use super::ctx::{num, Ctx};
use super::defaults::{DEFAULT_CONTROL, DEFAULT_DO, DEFAULT_OBSERVER};
use super::leader::rho_explanation;
use super::schema::{ControlSection, DoSection, FileObserverInit, ObserverSection};
use crate::model::{ControlGains, Disturbance, DoGains, Leader, ObserverGains, ObserverInit};
use crate::ScenarioError;

/// `[control]`, (23) and (25).
pub(super) fn resolve_control(
    ctx: &Ctx<'_>,
    c: &ControlSection,
) -> Result<ControlGains, ScenarioError> {
    let control = ControlGains {
        k1: c.k1.unwrap_or(DEFAULT_CONTROL.k1),
        k2: c.k2.unwrap_or(DEFAULT_CONTROL.k2),
        gamma1: c.gamma1.unwrap_or(DEFAULT_CONTROL.gamma1),
        gamma2: c.gamma2.unwrap_or(DEFAULT_CONTROL.gamma2),
        m1: c.m1.unwrap_or(DEFAULT_CONTROL.m1),
        m2: c.m2.unwrap_or(DEFAULT_CONTROL.m2),
        sig_eps: c.sig_eps.unwrap_or(DEFAULT_CONTROL.sig_eps),
    };
    ctx.positive("control.k1", control.k1, "k_{1,i} > 0 in (23)")?;
    ctx.positive("control.k2", control.k2, "k_{2,i} > 0 in (25)")?;
    ctx.positive("control.gamma1", control.gamma1, "γ1 > 0 in (23), (25)")?;
    ctx.positive("control.gamma2", control.gamma2, "γ2 > 0 in (23), (25)")?;
    ctx.positive("control.m1", control.m1, "m2 > m1 > 0 in (23)")?;
    if control.m2 <= control.m1 {
        return Err(ctx.invalid(
            "control.m2",
            format!(
                "must be greater than m1 (m2 > m1 > 0 in (23), so that 0 < m1/m2 < 1); got m1 = {}, m2 = {}",
                num(control.m1),
                num(control.m2)
            ),
        ));
    }
    ctx.positive(
        "control.sig_eps",
        control.sig_eps,
        "regularisation ε of d/dz sig^(m1/m2)(z) ≈ (m1/m2)(z² + ε²)^((m1/m2 - 1)/2)",
    )?;
    Ok(control)
}

/// `[observer]`, (16) and Lemma 4 (k3 > ρ, the leader's acceleration bound).
pub(super) fn resolve_observer(
    ctx: &Ctx<'_>,
    o: &ObserverSection,
    leader: &Leader,
    rho: f64,
) -> Result<ObserverGains, ScenarioError> {
    let observer = ObserverGains {
        k1: o.k1.unwrap_or(DEFAULT_OBSERVER.k1),
        k2: o.k2.unwrap_or(DEFAULT_OBSERVER.k2),
        k3: o.k3.unwrap_or(DEFAULT_OBSERVER.k3),
        a: o.a.unwrap_or(DEFAULT_OBSERVER.a),
        b: o.b.unwrap_or(DEFAULT_OBSERVER.b),
        init: match o.init {
            None => DEFAULT_OBSERVER.init,
            Some(FileObserverInit::OwnPosition) => ObserverInit::OwnPosition,
            Some(FileObserverInit::Zero) => ObserverInit::Zero,
        },
    };
    ctx.positive("observer.k1", observer.k1, "k1 > 0 in (16)")?;
    ctx.positive("observer.k2", observer.k2, "k2 > 0 in (16)")?;
    if observer.k3 <= rho {
        return Err(ctx.invalid(
            "observer.k3",
            format!(
                "must exceed the leader's acceleration bound ρ = {} (Lemma 4 needs k3 > ρ, \
                 Assumption 2: ‖v̇0‖ ≤ ρ; {}); got k3 = {}",
                num(rho),
                rho_explanation(leader),
                num(observer.k3)
            ),
        ));
    }
    if observer.a <= 1.0 {
        return Err(ctx.invalid(
            "observer.a",
            format!(
                "a = a1/a2 must be > 1 (a1 > a2 in (16)); got {}",
                num(observer.a)
            ),
        ));
    }
    if !(observer.b > 0.0 && observer.b < 1.0) {
        return Err(ctx.invalid(
            "observer.b",
            format!(
                "b = b1/b2 must lie in (0, 1) (b1 < b2 in (16)); got {}",
                num(observer.b)
            ),
        ));
    }
    Ok(observer)
}

/// `[disturbance_observer]`, (10) and Lemma 3 (η3 ≥ the bound on ‖Θ̇‖).
pub(super) fn resolve_disturbance_observer(
    ctx: &Ctx<'_>,
    d: &DoSection,
    disturbance: &Disturbance,
) -> Result<DoGains, ScenarioError> {
    let dog = DoGains {
        kappa1: d.kappa1.unwrap_or(DEFAULT_DO.kappa1),
        kappa2: d.kappa2.unwrap_or(DEFAULT_DO.kappa2),
        kappa3: d.kappa3.unwrap_or(DEFAULT_DO.kappa3),
        eta1: d.eta1.unwrap_or(DEFAULT_DO.eta1),
        eta2: d.eta2.unwrap_or(DEFAULT_DO.eta2),
        eta3: d.eta3.unwrap_or(DEFAULT_DO.eta3),
        n1: d.n1.unwrap_or(DEFAULT_DO.n1),
        n2: d.n2.unwrap_or(DEFAULT_DO.n2),
    };
    for (name, v) in [
        ("kappa1", dog.kappa1),
        ("kappa2", dog.kappa2),
        ("kappa3", dog.kappa3),
        ("eta1", dog.eta1),
        ("eta2", dog.eta2),
        ("eta3", dog.eta3),
    ] {
        ctx.positive(
            &format!("disturbance_observer.{name}"),
            v,
            "the gains κ1..3, η1..3 of (10) are positive",
        )?;
    }
    if !(dog.n1 > 0.0 && dog.n1 < 1.0) {
        return Err(ctx.invalid(
            "disturbance_observer.n1",
            format!(
                "must lie in (0, 1) (0 < n1 < 1 in (10)); got {}",
                num(dog.n1)
            ),
        ));
    }
    if dog.n2 <= 1.0 {
        return Err(ctx.invalid(
            "disturbance_observer.n2",
            format!("must be > 1 (n2 > 1 in (10)); got {}", num(dog.n2)),
        ));
    }
    let rate = disturbance.rate_bound();
    if dog.eta3 < rate {
        return Err(ctx.invalid(
            "disturbance_observer.eta3",
            format!(
                "must be ≥ the bound on ‖Θ̇_i‖ of the disturbance, {} (Lemma 3 needs ‖Θ̇_i‖ ≤ η3); got eta3 = {}",
                num(rate),
                num(dog.eta3)
            ),
        ));
    }
    Ok(dog)
}
