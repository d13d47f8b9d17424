//! `[leader]`: the virtual leader's trajectory and its acceleration bound ρ.

use super::ctx::{kind_fields_check, num, require, Ctx};
use super::schema::{LeaderKind, LeaderSection};
use crate::model::{Leader, Vec3};
use crate::ScenarioError;

pub(super) fn resolve_leader(ctx: &Ctx<'_>, l: &LeaderSection) -> Result<Leader, ScenarioError> {
    let present = [
        ("center", l.center.is_some()),
        ("radius", l.radius.is_some()),
        ("omega", l.omega.is_some()),
        ("phase", l.phase.is_some()),
        ("z0", l.z0.is_some()),
        ("climb_rate", l.climb_rate.is_some()),
        ("p0", l.p0.is_some()),
        ("velocity", l.velocity.is_some()),
        ("points", l.points.is_some()),
        ("times", l.times.is_some()),
    ];
    match l.kind {
        LeaderKind::Helix => resolve_helix(ctx, l, &present),
        LeaderKind::ConstantVelocity => resolve_constant_velocity(ctx, l, &present),
        LeaderKind::Waypoints => resolve_waypoints(ctx, l, &present),
    }
}

fn resolve_helix(
    ctx: &Ctx<'_>,
    l: &LeaderSection,
    present: &[(&str, bool)],
) -> Result<Leader, ScenarioError> {
    let k = "helix";
    kind_fields_check(
        ctx,
        "leader",
        k,
        &["center", "radius", "omega", "phase", "z0", "climb_rate"],
        present,
    )?;
    let center = require(ctx, "leader", "center", k, &l.center)?;
    let radius = require(ctx, "leader", "radius", k, &l.radius)?;
    let omega = require(ctx, "leader", "omega", k, &l.omega)?;
    ctx.non_negative("leader.radius", radius, "helix radius")?;
    Ok(Leader::Helix {
        center,
        radius,
        omega,
        phase: l.phase.unwrap_or(0.0),
        z0: l.z0.unwrap_or(0.0),
        climb_rate: l.climb_rate.unwrap_or(0.0),
    })
}

fn resolve_constant_velocity(
    ctx: &Ctx<'_>,
    l: &LeaderSection,
    present: &[(&str, bool)],
) -> Result<Leader, ScenarioError> {
    let k = "constant_velocity";
    kind_fields_check(ctx, "leader", k, &["p0", "velocity"], present)?;
    let velocity = require(ctx, "leader", "velocity", k, &l.velocity)?;
    Ok(Leader::ConstantVelocity {
        p0: l.p0.unwrap_or([0.0; 3]),
        velocity,
    })
}

fn resolve_waypoints(
    ctx: &Ctx<'_>,
    l: &LeaderSection,
    present: &[(&str, bool)],
) -> Result<Leader, ScenarioError> {
    let k = "waypoints";
    kind_fields_check(ctx, "leader", k, &["points", "times"], present)?;
    let points = require(ctx, "leader", "points", k, &l.points)?;
    let times = require(ctx, "leader", "times", k, &l.times)?;
    if points.len() < 2 {
        return Err(ctx.invalid(
            "leader.points",
            format!(
                "a waypoint path needs at least 2 points; got {}",
                points.len()
            ),
        ));
    }
    if times.len() != points.len() {
        return Err(ctx.invalid(
            "leader.times",
            format!(
                "needs one time per point: {} points but {} times",
                points.len(),
                times.len()
            ),
        ));
    }
    if times[0] != 0.0 {
        return Err(ctx.invalid(
            "leader.times[0]",
            format!("the first waypoint time must be 0; got {}", num(times[0])),
        ));
    }
    for w in 1..times.len() {
        if times[w] <= times[w - 1] {
            return Err(ctx.invalid(
                &format!("leader.times[{w}]"),
                format!(
                    "waypoint times must be strictly increasing; times[{}] = {} ≤ times[{}] = {}",
                    w,
                    num(times[w]),
                    w - 1,
                    num(times[w - 1])
                ),
            ));
        }
    }
    Ok(Leader::Waypoints { points, times })
}

/// The leader's acceleration bound ρ of Assumption 2 (‖v̇0‖ ≤ ρ).
///
/// * helix: ‖p̈0‖ = r ω² (the climb is at constant rate);
/// * constant velocity: 0;
/// * waypoints, quintic profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ per segment: max
///   |s''| = 10/√3 at τ = (3 ∓ √3)/6, so max ‖p̈0‖ = (10/√3) |Δp| / T² per
///   segment; ρ is the largest over the segments.
pub fn leader_accel_bound(leader: &Leader) -> f64 {
    match leader {
        Leader::Helix { radius, omega, .. } => radius.abs() * omega * omega,
        Leader::ConstantVelocity { .. } => 0.0,
        Leader::Waypoints { points, times } => {
            let mut rho = 0.0f64;
            for w in 1..points.len().min(times.len()) {
                let dp = dist3(&points[w], &points[w - 1]);
                let t = times[w] - times[w - 1];
                if t > 0.0 {
                    rho = rho.max(10.0 / 3f64.sqrt() * dp / (t * t));
                }
            }
            rho
        }
    }
}

pub(super) fn rho_explanation(leader: &Leader) -> String {
    match leader {
        Leader::Helix { radius, omega, .. } => format!(
            "helix: ρ = radius·omega² = {}·({})²",
            num(*radius),
            num(*omega)
        ),
        Leader::ConstantVelocity { .. } => "constant velocity: ρ = 0".to_string(),
        Leader::Waypoints { .. } => {
            "waypoints with quintic segments: ρ = max over segments of (10/√3)·|Δp|/T²".to_string()
        }
    }
}

pub(super) fn dist3(a: &Vec3, b: &Vec3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}
