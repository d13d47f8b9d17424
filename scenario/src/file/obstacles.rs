//! `[[obstacles]]`: static or polynomial-in-t spheres with safety distance d_ob.

use super::ctx::Ctx;
use super::schema::ObstacleSection;
use crate::model::Obstacle;
use crate::{ScenarioError, MAX_OBSTACLES};

pub(super) fn resolve_obstacles(
    ctx: &Ctx<'_>,
    obs: &[ObstacleSection],
) -> Result<Vec<Obstacle>, ScenarioError> {
    if obs.len() > MAX_OBSTACLES {
        return Err(ctx.invalid_here(
            &format!("obstacles[{MAX_OBSTACLES}]"),
            format!(
                "at most {MAX_OBSTACLES} obstacles are supported (IPC capacity); the file has {}",
                obs.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(obs.len());
    for (j, o) in obs.iter().enumerate() {
        let base = format!("obstacles[{j}]");
        let position = match (&o.center, &o.position) {
            (Some(c), None) => [vec![c[0]], vec![c[1]], vec![c[2]]],
            (None, Some(p)) => {
                for (axis, coeffs) in p.iter().enumerate() {
                    if coeffs.is_empty() {
                        return Err(ctx.invalid(
                            &format!("{base}.position[{axis}]"),
                            "each axis needs at least one polynomial coefficient (c0 + c1 t + ...)",
                        ));
                    }
                }
                p.clone()
            }
            (Some(_), Some(_)) => {
                return Err(ctx.syntax(
                    &format!("{base}.position"),
                    "give either `center` (static) or `position` (polynomial in t), not both",
                ))
            }
            (None, None) => return Err(ctx.syntax(
                &base,
                "missing key `center` (static obstacle) or `position` (per-axis polynomial in t)",
            )),
        };
        ctx.positive(
            &format!("{base}.radius"),
            o.radius,
            "safety distance d_ob in (32)",
        )?;
        out.push(Obstacle {
            position,
            radius: o.radius,
        });
    }
    Ok(out)
}
