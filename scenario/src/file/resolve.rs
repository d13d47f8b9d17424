//! Pass 4: resolution of the deserialised file into [`Scenario`], section by
//! section, in the order the errors are reported.

use super::ctx::{num, Ctx};
use super::disturbance::resolve_disturbance;
use super::followers::{check_start_apart, check_start_outside_obstacles, resolve_followers};
use super::gains::{resolve_control, resolve_disturbance_observer, resolve_observer};
use super::graph::resolve_graph;
use super::leader::{leader_accel_bound, resolve_leader};
use super::obstacles::resolve_obstacles;
use super::safety::{resolve_runtime, resolve_safety};
use super::schema::{FileMode, FileScenario, ScenarioSection};
use crate::model::{Mode, Scenario};
use crate::ScenarioError;

pub(super) fn resolve(ctx: &Ctx<'_>, f: FileScenario) -> Result<Scenario, ScenarioError> {
    let timing = resolve_timing(ctx, &f.scenario)?;
    let leader = resolve_leader(ctx, &f.leader)?;
    let rho = leader_accel_bound(&leader);
    let followers = resolve_followers(ctx, &f.followers)?;
    let n = followers.len();
    let graph = resolve_graph(ctx, &f.graph, n)?;
    let obstacles = resolve_obstacles(ctx, &f.obstacles)?;
    let disturbance = resolve_disturbance(ctx, f.disturbance.as_ref(), timing.seed)?;
    let control = resolve_control(ctx, &f.control)?;
    let observer = resolve_observer(ctx, &f.observer, &leader, rho)?;
    let dog = resolve_disturbance_observer(ctx, &f.disturbance_observer, &disturbance)?;
    let safety = resolve_safety(ctx, &f.safety, &disturbance)?;
    let runtime = resolve_runtime(ctx, &f.runtime)?;
    let faults = crate::faults::resolve(ctx, &f.faults, &graph, n, timing.dt, timing.duration)?;
    check_start_outside_obstacles(ctx, &followers, &obstacles)?;
    check_start_apart(ctx, &followers, &safety)?;

    Ok(Scenario {
        name: f.scenario.name,
        dt: timing.dt,
        duration: timing.duration,
        mode: timing.mode,
        decimation: timing.decimation,
        substeps: timing.substeps,
        leader,
        followers,
        graph,
        obstacles,
        disturbance,
        control,
        observer,
        disturbance_observer: dog,
        safety,
        runtime,
        faults,
    })
}

/// The checked values of `[scenario]` (the name is checked, not copied).
struct Timing {
    dt: f64,
    duration: f64,
    mode: Mode,
    decimation: u32,
    substeps: u32,
    seed: u64,
}

/// `[scenario]`: name, tick length, duration, recording, integration, mode, seed.
fn resolve_timing(ctx: &Ctx<'_>, s: &ScenarioSection) -> Result<Timing, ScenarioError> {
    if s.name.is_empty()
        || s.name.starts_with('.')
        || !s
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
    {
        return Err(ctx.invalid(
            "scenario.name",
            format!(
                "must be a non-empty name of letters, digits, '_', '-', '.' (not starting with '.'), \
                 usable as a directory name; got {:?}",
                s.name
            ),
        ));
    }
    let dt = ctx.positive("scenario.dt", s.dt, "tick length in seconds")?;
    let duration = ctx.positive("scenario.duration", s.duration, "simulated time in seconds")?;
    if duration < dt {
        return Err(ctx.invalid(
            "scenario.duration",
            format!(
                "must be at least one tick (duration ≥ dt); got duration = {}, dt = {}",
                num(duration),
                num(dt)
            ),
        ));
    }
    let decimation = s.decimation.unwrap_or(1);
    if decimation < 1 {
        return Err(ctx.invalid(
            "scenario.decimation",
            "must be ≥ 1 (1 = record every tick); got 0",
        ));
    }
    let substeps = s.substeps.unwrap_or(1);
    if substeps < 1 {
        return Err(ctx.invalid(
            "scenario.substeps",
            "must be ≥ 1 (RK4 steps per tick); got 0",
        ));
    }
    let mode = match s.mode.unwrap_or(FileMode::Lockstep) {
        FileMode::Lockstep => Mode::Lockstep,
        FileMode::Realtime => Mode::Realtime,
    };
    Ok(Timing {
        dt,
        duration,
        mode,
        decimation,
        substeps,
        seed: s.seed.unwrap_or(0),
    })
}
