//! The one place where the state types of `state` become wire messages and
//! back. Every physical quantity is copied bit for bit, so a multi-process
//! run computes with exactly the values of the in-process reference.

use state::{
    AgentOutput, FollowerState, LeaderState, ObstacleState, QpReport, QpStatus, World,
    MAX_FOLLOWERS, MAX_OBSTACLES, V3,
};

use crate::messages::{BodyState, CommandMsg, LeaderMsg, ObstacleMsg, QpCode, WorldMsg};

impl From<&FollowerState> for BodyState {
    fn from(f: &FollowerState) -> Self {
        Self {
            p: f.p.into(),
            v: f.v.into(),
        }
    }
}

impl From<&BodyState> for FollowerState {
    fn from(b: &BodyState) -> Self {
        Self {
            p: V3::from(b.p),
            v: V3::from(b.v),
        }
    }
}

impl From<&ObstacleState> for ObstacleMsg {
    fn from(o: &ObstacleState) -> Self {
        Self {
            p: o.p.into(),
            v: o.v.into(),
            a: o.a.into(),
            radius: o.radius,
        }
    }
}

impl From<&ObstacleMsg> for ObstacleState {
    fn from(o: &ObstacleMsg) -> Self {
        Self {
            p: V3::from(o.p),
            v: V3::from(o.v),
            a: V3::from(o.a),
            radius: o.radius,
        }
    }
}

impl From<&LeaderMsg> for LeaderState {
    fn from(l: &LeaderMsg) -> Self {
        Self {
            p: V3::from(l.p),
            v: V3::from(l.v),
            a: V3::from(l.a),
        }
    }
}

impl LeaderMsg {
    /// The leader of `world`'s tick.
    pub fn of(world: &World) -> Self {
        Self {
            tick: world.tick,
            t: world.t,
            p: world.leader.p.into(),
            v: world.leader.v.into(),
            a: world.leader.a.into(),
        }
    }
}

impl From<QpStatus> for QpCode {
    fn from(s: QpStatus) -> Self {
        match s {
            QpStatus::Disabled => QpCode::Disabled,
            QpStatus::Skipped => QpCode::Skipped,
            QpStatus::Projected => QpCode::Projected,
            QpStatus::Solved => QpCode::Solved,
            QpStatus::Relaxed => QpCode::Relaxed,
            QpStatus::Failed => QpCode::Failed,
        }
    }
}

impl From<QpCode> for QpStatus {
    fn from(c: QpCode) -> Self {
        match c {
            QpCode::Disabled => QpStatus::Disabled,
            QpCode::Skipped => QpStatus::Skipped,
            QpCode::Projected => QpStatus::Projected,
            QpCode::Solved => QpStatus::Solved,
            QpCode::Relaxed => QpStatus::Relaxed,
            QpCode::Failed => QpStatus::Failed,
        }
    }
}

impl WorldMsg {
    /// Write `world` (without the leader, which has its own service) into
    /// this message; only the used entries of the fixed arrays are written.
    pub fn fill(&mut self, world: &World) {
        self.tick = world.tick;
        self.t = world.t;
        self.n_followers = world.followers.len().min(MAX_FOLLOWERS) as u32;
        self.n_obstacles = world.obstacles.len().min(MAX_OBSTACLES) as u32;
        for (dst, f) in self.followers.iter_mut().zip(&world.followers) {
            *dst = f.into();
        }
        for (dst, o) in self.obstacles.iter_mut().zip(&world.obstacles) {
            *dst = o.into();
        }
    }

    /// The obstacles, into `out` (cleared first).
    pub fn obstacle_states(&self, out: &mut Vec<ObstacleState>) {
        out.clear();
        out.extend(self.obstacles().iter().map(ObstacleState::from));
    }

    /// The followers, into `out` (cleared first).
    pub fn follower_states(&self, out: &mut Vec<FollowerState>) {
        out.clear();
        out.extend(self.followers().iter().map(FollowerState::from));
    }
}

impl CommandMsg {
    /// Follower `agent`'s command of tick `tick` carrying `report` (its `u`
    /// is the command sent); flags, CPU and timing are the sender's to set.
    pub fn carrying(tick: u64, agent: usize, report: &AgentOutput) -> Self {
        Self {
            tick,
            agent: agent as u32,
            qp_status: QpCode::from(report.qp.status) as u32,
            u: report.u.into(),
            u_nominal: report.u_nominal.into(),
            chi: report.chi.into(),
            zeta: report.zeta.into(),
            theta_hat: report.theta_hat.into(),
            solve_us: report.qp.solve_us,
            active_rows: report.qp.active_rows,
            rows: report.qp.rows,
            ..Self::default()
        }
    }

    /// The report this command carries (an unknown QP code reads as
    /// `Failed`).
    pub fn report(&self) -> AgentOutput {
        AgentOutput {
            u: V3::from(self.u),
            u_nominal: V3::from(self.u_nominal),
            chi: V3::from(self.chi),
            zeta: V3::from(self.zeta),
            theta_hat: V3::from(self.theta_hat),
            qp: QpReport {
                status: QpCode::try_from(self.qp_status)
                    .map(QpStatus::from)
                    .unwrap_or(QpStatus::Failed),
                solve_us: self.solve_us,
                active_rows: self.active_rows,
                rows: self.rows,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_round_trips_bit_for_bit() {
        let world = World {
            tick: 7,
            t: 0.007,
            leader: LeaderState {
                p: V3::new(1.0, 2.0, 3.0),
                v: V3::new(0.1, f64::MIN_POSITIVE, -0.0),
                a: V3::zeros(),
            },
            followers: vec![FollowerState {
                p: V3::new(1.0 / 3.0, -2.5, 1e-300),
                v: V3::new(4.0, 5.0, 6.0),
            }],
            obstacles: vec![ObstacleState {
                p: V3::new(9.0, 8.0, 7.0),
                v: V3::new(0.5, 0.0, 0.0),
                a: V3::new(0.0, 0.25, 0.0),
                radius: 5.0,
            }],
        };
        let mut msg = WorldMsg::default();
        msg.fill(&world);
        let (mut f, mut o) = (Vec::new(), Vec::new());
        msg.follower_states(&mut f);
        msg.obstacle_states(&mut o);
        assert_eq!((msg.tick, msg.t), (7, 0.007));
        assert_eq!(f, world.followers);
        assert_eq!(o, world.obstacles);
        let l = LeaderMsg::of(&world);
        assert_eq!(LeaderState::from(&l), world.leader);
    }

    #[test]
    fn command_carries_the_report() {
        let report = AgentOutput {
            u: V3::new(1.0, -2.0, 3.0),
            u_nominal: V3::new(0.5, 0.5, 0.5),
            chi: V3::new(7.0, 8.0, 9.0),
            zeta: V3::new(-1.0, 0.0, 1.0),
            theta_hat: V3::new(0.01, 0.02, 0.03),
            qp: QpReport {
                status: QpStatus::Relaxed,
                solve_us: 12.5,
                active_rows: 2,
                rows: 12,
            },
        };
        let c = CommandMsg::carrying(42, 3, &report);
        assert_eq!((c.tick, c.agent), (42, 3));
        assert_eq!(c.report(), report);
        let unknown = CommandMsg { qp_status: 99, ..c };
        assert_eq!(unknown.report().qp.status, QpStatus::Failed);
        for s in [
            QpStatus::Disabled,
            QpStatus::Skipped,
            QpStatus::Projected,
            QpStatus::Solved,
            QpStatus::Relaxed,
            QpStatus::Failed,
        ] {
            assert_eq!(QpStatus::from(QpCode::from(s)), s);
        }
    }
}
