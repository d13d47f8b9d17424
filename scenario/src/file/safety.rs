//! `[safety]`: the robust ECBF filter (32)–(43) and the input set U;
//! `[runtime]`: the failsafe and staleness settings of the multi-process run.

use super::ctx::{num, vec_str, Ctx};
use super::defaults::{
    DEFAULT_DELTA2, DEFAULT_FOLLOWER_RADIUS, DEFAULT_LAMBDA, DEFAULT_RUNTIME, DEFAULT_SLACK_WEIGHT,
    DEFAULT_U_MAX,
};
use super::schema::{RuntimeSection, SafetySection};
use crate::model::{Disturbance, Runtime, Safety};
use crate::ScenarioError;

pub(super) fn resolve_safety(
    ctx: &Ctx<'_>,
    s: &SafetySection,
    dist: &Disturbance,
) -> Result<Safety, ScenarioError> {
    let safety = Safety {
        enabled: s.enabled.unwrap_or(true),
        lambda1: s.lambda1.unwrap_or(DEFAULT_LAMBDA),
        lambda2: s.lambda2.unwrap_or(DEFAULT_LAMBDA),
        delta1: s.delta1.unwrap_or_else(|| dist.bound()),
        delta2: s.delta2.unwrap_or(DEFAULT_DELTA2),
        u_max: s.u_max.map_or([DEFAULT_U_MAX; 3], |u| u.0),
        slack_weight: s.slack_weight.unwrap_or(DEFAULT_SLACK_WEIGHT),
        follower_avoidance: s.follower_avoidance.unwrap_or(false),
        follower_radius: s.follower_radius.unwrap_or(DEFAULT_FOLLOWER_RADIUS),
        sensing_radius: s.sensing_radius,
    };
    ctx.positive(
        "safety.lambda1",
        safety.lambda1,
        "ECBF pole λ1 > 0, Theorem 2",
    )?;
    ctx.positive(
        "safety.lambda2",
        safety.lambda2,
        "ECBF pole λ2 > 0, Theorem 2",
    )?;
    ctx.non_negative("safety.delta1", safety.delta1, "δ1 bound on ‖Θ‖ in (41)")?;
    if !(safety.delta2 >= 0.0 && safety.delta2 < 1.0) {
        return Err(ctx.invalid(
            "safety.delta2",
            format!(
                "δ2* must satisfy 0 ≤ δ2* < 1 (so that Ξ2 = 1 - δ2* > 0 in (42)); got {}",
                num(safety.delta2)
            ),
        ));
    }
    if safety.u_max.iter().any(|u| *u <= 0.0) {
        return Err(ctx.invalid(
            "safety.u_max",
            format!(
                "the input box |u_j| ≤ u_max[j] needs u_max > 0 on every axis; got {}",
                vec_str(&safety.u_max)
            ),
        ));
    }
    ctx.positive(
        "safety.slack_weight",
        safety.slack_weight,
        "weight of the slack in the relaxed QP",
    )?;
    if safety.follower_avoidance {
        ctx.positive(
            "safety.follower_radius",
            safety.follower_radius,
            "safety distance between followers when follower_avoidance = true",
        )?;
    } else if safety.follower_radius < 0.0 {
        return Err(ctx.invalid(
            "safety.follower_radius",
            format!("must be ≥ 0; got {}", num(safety.follower_radius)),
        ));
    }
    if let Some(r) = safety.sensing_radius {
        ctx.positive(
            "safety.sensing_radius",
            r,
            "omit the key for unlimited sensing",
        )?;
    }
    Ok(safety)
}

pub(super) fn resolve_runtime(ctx: &Ctx<'_>, r: &RuntimeSection) -> Result<Runtime, ScenarioError> {
    let runtime = Runtime {
        agent_timeout_ticks: r
            .agent_timeout_ticks
            .unwrap_or(DEFAULT_RUNTIME.agent_timeout_ticks),
        neighbour_stale_ticks: r
            .neighbour_stale_ticks
            .unwrap_or(DEFAULT_RUNTIME.neighbour_stale_ticks),
        brake_gain: ctx.positive(
            "runtime.brake_gain",
            r.brake_gain.unwrap_or(DEFAULT_RUNTIME.brake_gain),
            "failsafe braking gain in 1/s",
        )?,
    };
    if runtime.agent_timeout_ticks < 1 {
        return Err(ctx.invalid("runtime.agent_timeout_ticks", "must be ≥ 1; got 0"));
    }
    if runtime.neighbour_stale_ticks < 1 {
        return Err(ctx.invalid("runtime.neighbour_stale_ticks", "must be ≥ 1; got 0"));
    }
    Ok(runtime)
}
