//! The state types every safeswarm crate shares, defined once: the plant
//! produces them, the controller consumes and produces them, the recorder
//! writes them, and the wire messages of `ipc-types` are `repr(C)` copies of
//! them with `From`/`TryFrom` conversions.
//!
//! Followers are 0-based in code (`i`), 1-based in the paper, in files and
//! in every message a user reads (`i + 1`).

#![warn(missing_docs)]

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A 3-vector of f64 (nalgebra).
pub type V3 = Vector3<f64>;

/// The most followers a run can have (the wire messages hold this many).
pub const MAX_FOLLOWERS: usize = 64;
/// The most obstacles a run can have (the wire messages hold this many).
pub const MAX_OBSTACLES: usize = 64;

/// The virtual leader at time t: p_0, ṗ_0, p̈_0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LeaderState {
    /// p_0(t).
    pub p: V3,
    /// ṗ_0(t).
    pub v: V3,
    /// p̈_0(t).
    pub a: V3,
}

/// One follower's true state, p_i and v_i of (3).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FollowerState {
    /// Position p_i.
    pub p: V3,
    /// Velocity v_i.
    pub v: V3,
}

/// A moving sphere: an obstacle at time t (centre p_ob, its velocity and
/// acceleration, safety distance d_ob of (32)), or a peer follower seen by
/// follower–follower avoidance.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ObstacleState {
    /// Centre p_ob(t).
    pub p: V3,
    /// ṗ_ob(t).
    pub v: V3,
    /// p̈_ob(t).
    pub a: V3,
    /// Safety distance d_ob (32).
    pub radius: f64,
}

/// The whole world at tick k, as the plant sees it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct World {
    /// Tick k.
    pub tick: u64,
    /// t = k dt.
    pub t: f64,
    /// The true leader state at t.
    pub leader: LeaderState,
    /// Every follower's true state, 0-based.
    pub followers: Vec<FollowerState>,
    /// Every obstacle at t, in scenario order (its index is its id).
    pub obstacles: Vec<ObstacleState>,
}

/// Outcome of a follower's safety QP (43) in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum QpStatus {
    /// Filter disabled: u = clamp(u_n, U).
    Disabled,
    /// u_n (clamped to U) already satisfies every row: exact optimum, no solve.
    Skipped,
    /// One row binds: u_n's projection onto its half-space lies in U and
    /// satisfies every row, hence is the exact optimum (closed form, no solve).
    Projected,
    /// Hard QP solved to optimality by clarabel.
    Solved,
    /// Hard QP infeasible; the slack-relaxed QP was solved.
    Relaxed,
    /// Both solves failed; fell back to clamp(u_n, U) (never NaN).
    Failed,
}

impl QpStatus {
    /// The QP was solved or a solve attempted (Projected, Solved, Relaxed or
    /// Failed): some row was violated at u_n.
    pub fn attempted(self) -> bool {
        matches!(
            self,
            QpStatus::Projected | QpStatus::Solved | QpStatus::Relaxed | QpStatus::Failed
        )
    }
    /// The hard QP was infeasible or failed (Relaxed or Failed).
    pub fn infeasible(self) -> bool {
        matches!(self, QpStatus::Relaxed | QpStatus::Failed)
    }
}

/// Per-tick diagnostics of the safety filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QpReport {
    /// What the QP did.
    pub status: QpStatus,
    /// Wall time spent solving (the closed form or clarabel; 0 when
    /// skipped), microseconds.
    pub solve_us: f64,
    /// Number of robust ECBF rows (obstacles + peers) active at the solution.
    pub active_rows: u32,
    /// Total number of robust ECBF rows (two per obstacle/peer) in this tick.
    pub rows: u32,
}

/// What a follower's controller computes at tick k (and what the recorder
/// writes for it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentOutput {
    /// Safe input u* (43), inside U, finite.
    pub u: V3,
    /// Nominal input u_n (25).
    pub u_nominal: V3,
    /// Estimate χ_i of the leader position after this tick's update (16).
    pub chi: V3,
    /// Estimate ς_i of the leader velocity after this tick's update (16).
    pub zeta: V3,
    /// Disturbance estimate Θ̂_i (10).
    pub theta_hat: V3,
    /// What the safety QP did.
    pub qp: QpReport,
}

/// A state the model can still compute with: every component of p and v
/// finite, and so are |p|² and |v|² (h (32) and the control laws square
/// distances and speeds). A follower or leader whose state is not finite
/// has diverged.
pub fn finite(p: &V3, v: &V3) -> bool {
    p.norm_squared().is_finite() && v.norm_squared().is_finite()
}

/// Who diverged at which tick (the rule: `swarm::diverge`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Divergence {
    /// The tick whose world holds the non-finite state.
    pub tick: u64,
    /// Its time (s).
    #[serde(deserialize_with = "json::lenient")]
    pub t: f64,
    /// The leader's state (p, ṗ or p̈) is not finite.
    pub leader: bool,
    /// The followers marked `diverged`, 1-based (every follower when the
    /// leader diverged).
    pub followers: Vec<usize>,
}

impl Divergence {
    /// Follower `i` (0-based) is one of those that diverged.
    pub fn has(&self, i: usize) -> bool {
        self.followers.contains(&(i + 1))
    }
}

/// A follower's status at one tick, as written in `trajectory.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FollowerStatus {
    /// Its controller's command of this tick was applied.
    Ok,
    /// Command applied, but at least one neighbour is silent (its estimate
    /// older than `runtime.neighbour_stale_ticks`) or, for a follower with
    /// no path to the leader left, predicting with its own estimate.
    Stale,
    /// No valid command: the plant holds the last valid one.
    Hold,
    /// No valid command for longer than the timeout: braking to hover.
    Brake,
    /// The agent process is dead (the plant applies hold, then brake).
    Dead,
    /// Its simulated state (or the leader's) is no longer finite: the run
    /// ends at this tick (see [`finite`]).
    Diverged,
}

impl FollowerStatus {
    /// The CSV word: `ok`, `stale`, `hold`, `brake`, `dead`, `diverged`.
    pub fn as_str(self) -> &'static str {
        match self {
            FollowerStatus::Ok => "ok",
            FollowerStatus::Stale => "stale",
            FollowerStatus::Hold => "hold",
            FollowerStatus::Brake => "brake",
            FollowerStatus::Dead => "dead",
            FollowerStatus::Diverged => "diverged",
        }
    }
}

pub mod json;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qp_status_classes() {
        assert!(!QpStatus::Disabled.attempted() && !QpStatus::Skipped.attempted());
        assert!(QpStatus::Solved.attempted() && !QpStatus::Solved.infeasible());
        assert!(QpStatus::Projected.attempted() && !QpStatus::Projected.infeasible());
        assert!(QpStatus::Relaxed.infeasible() && QpStatus::Failed.infeasible());
    }

    #[test]
    fn divergence_rule() {
        let ok = V3::new(1.0, -2.0, 3.0);
        assert!(finite(&ok, &ok));
        for bad in [
            V3::new(f64::NAN, 0.0, 0.0),
            V3::new(0.0, f64::INFINITY, 0.0),
            V3::new(0.0, 0.0, 1e155),
        ] {
            assert!(!finite(&bad, &ok) && !finite(&ok, &bad), "{bad:?}");
        }
    }

    #[test]
    fn status_words() {
        let all = [
            FollowerStatus::Ok,
            FollowerStatus::Stale,
            FollowerStatus::Hold,
            FollowerStatus::Brake,
            FollowerStatus::Dead,
            FollowerStatus::Diverged,
        ];
        let words: Vec<&str> = all.iter().map(|s| s.as_str()).collect();
        assert_eq!(words, ["ok", "stale", "hold", "brake", "dead", "diverged"]);
    }
}
