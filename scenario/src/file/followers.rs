//! `[[followers]]`: the follower UAVs, and the checks of their initial
//! state against the obstacles and each other.

use super::ctx::{num, Ctx};
use super::defaults::{DEFAULT_DAMPING, DEFAULT_MASS};
use super::leader::dist3;
use super::schema::FollowerSection;
use crate::model::{Follower, Obstacle, Safety};
use crate::{ScenarioError, MAX_FOLLOWERS};

pub(super) fn resolve_followers(
    ctx: &Ctx<'_>,
    list: &[FollowerSection],
) -> Result<Vec<Follower>, ScenarioError> {
    if list.is_empty() {
        return Err(ctx.invalid_here("followers", "at least one [[followers]] table is required"));
    }
    if list.len() > MAX_FOLLOWERS {
        return Err(ctx.invalid_here(
            &format!("followers[{MAX_FOLLOWERS}]"),
            format!(
                "at most {MAX_FOLLOWERS} followers are supported (IPC capacity); the file has {}",
                list.len()
            ),
        ));
    }
    list.iter()
        .enumerate()
        .map(|(i, fs)| resolve_follower(ctx, i, fs))
        .collect()
}

/// Follower `i` (0-based position in the file).
fn resolve_follower(
    ctx: &Ctx<'_>,
    i: usize,
    fs: &FollowerSection,
) -> Result<Follower, ScenarioError> {
    let base = format!("followers[{i}]");
    let mass = fs.mass.unwrap_or(DEFAULT_MASS);
    ctx.positive(&format!("{base}.mass"), mass, "mass in kg")?;
    let damping = fs.damping.unwrap_or(DEFAULT_DAMPING);
    for (j, k) in damping.iter().enumerate() {
        if *k < 0.0 {
            return Err(ctx.invalid(
                &format!("{base}.damping"),
                format!(
                    "damping coefficients K must be ≥ 0 (Γ = -diag(K)/m, eq. (3)); K{} = {}",
                    j + 1,
                    num(*k)
                ),
            ));
        }
    }
    Ok(Follower {
        p0: fs.p0,
        v0: fs.v0.unwrap_or([0.0; 3]),
        offset: fs.offset,
        mass,
        damping,
    })
}

/// Initial state inside a safety set: h(x0) < 0 (32), Theorem 2 needs h(x0) ≥ 0.
pub(super) fn check_start_outside_obstacles(
    ctx: &Ctx<'_>,
    followers: &[Follower],
    obstacles: &[Obstacle],
) -> Result<(), ScenarioError> {
    for (i, fo) in followers.iter().enumerate() {
        for (j, ob) in obstacles.iter().enumerate() {
            let c0 = [ob.position[0][0], ob.position[1][0], ob.position[2][0]];
            let dist = dist3(&fo.p0, &c0);
            let h = dist * dist - ob.radius * ob.radius;
            if h < 0.0 {
                return Err(ctx.invalid(
                    &format!("followers[{i}].p0"),
                    format!(
                        "follower {} starts inside obstacle {} (obstacles[{j}]): |p_i(0) - p_ob(0)| = {} < d_ob = {}, \
                         h(x0) = {} < 0 (32); the ECBF needs h(x0) ≥ 0 (Theorem 2)",
                        i + 1,
                        j + 1,
                        num(dist),
                        num(ob.radius),
                        num(h)
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// With `follower_avoidance`, no two followers may start closer than
/// `safety.follower_radius`.
pub(super) fn check_start_apart(
    ctx: &Ctx<'_>,
    followers: &[Follower],
    safety: &Safety,
) -> Result<(), ScenarioError> {
    if !safety.follower_avoidance {
        return Ok(());
    }
    for j in 0..followers.len() {
        for i in 0..j {
            let dist = dist3(&followers[i].p0, &followers[j].p0);
            if dist < safety.follower_radius {
                return Err(ctx.invalid(
                    &format!("followers[{j}].p0"),
                    format!(
                        "followers {} and {} start {} m apart, closer than safety.follower_radius = {} \
                         (h < 0 at t = 0 with follower_avoidance = true)",
                        i + 1,
                        j + 1,
                        num(dist),
                        num(safety.follower_radius)
                    ),
                ));
            }
        }
    }
    Ok(())
}
