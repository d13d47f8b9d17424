//! A stand-in control law for measuring the runtime alone (`orchestrator
//! bench`): the leader's state if linked, else the mean of the neighbours'
//! estimates, and a plain PD step towards the formation slot,
//! u = −(p − χ − p*) − (v − ς), clamped to U. No observer dynamics, no QP:
//! its cost is a few nanoseconds, so a bench tick is the runtime's own work.

use scenario::Scenario;
use state::{AgentOutput, QpReport, QpStatus, V3};

use crate::{AgentInput, Law};

/// The bench's trivial law for one follower.
#[derive(Debug, Clone)]
pub struct Trivial {
    p_star: V3,
    u_max: V3,
    /// The last estimate (kept when nobody is heard).
    chi: V3,
    zeta: V3,
}

impl Trivial {
    /// The trivial law of follower `index` of `scenario`.
    pub fn new(scenario: &Scenario, index: usize) -> Self {
        Self {
            p_star: scenario
                .followers
                .get(index)
                .map(|f| V3::from(f.offset))
                .unwrap_or_default(),
            u_max: V3::from(scenario.safety.u_max),
            chi: V3::zeros(),
            zeta: V3::zeros(),
        }
    }
}

impl Law for Trivial {
    fn step(&mut self, input: &AgentInput<'_>) -> AgentOutput {
        if let Some(l) = input.leader {
            (self.chi, self.zeta) = (l.p, l.v);
        } else if !input.neighbours.is_empty() {
            let w = 1.0 / input.neighbours.len() as f64;
            self.chi = input.neighbours.iter().map(|e| e.chi * w).sum();
            self.zeta = input.neighbours.iter().map(|e| e.zeta * w).sum();
        }
        let u_n = -(input.p - self.chi - self.p_star) - (input.v - self.zeta);
        let u = V3::from_fn(|j, _| {
            let x = if u_n[j].is_finite() { u_n[j] } else { 0.0 };
            x.clamp(-self.u_max[j], self.u_max[j])
        });
        AgentOutput {
            u,
            u_nominal: u_n,
            chi: self.chi,
            zeta: self.zeta,
            theta_hat: V3::zeros(),
            qp: QpReport {
                status: QpStatus::Disabled,
                solve_us: 0.0,
                active_rows: 0,
                rows: 0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::paper_scenario;
    use crate::NeighbourEstimate;
    use state::LeaderState;

    #[test]
    fn follows_the_leader_or_the_neighbours_inside_u() {
        let sc = paper_scenario();
        let mut t = Trivial::new(&sc, 0);
        let leader = LeaderState {
            p: V3::new(1.0, 2.0, 3.0),
            v: V3::new(0.5, 0.0, 0.0),
            a: V3::zeros(),
        };
        let input = AgentInput {
            tick: 0,
            t: 0.0,
            p: V3::from(sc.followers[0].p0),
            v: V3::zeros(),
            leader: Some(leader),
            neighbours: &[],
            obstacles: &[],
            peers: &[],
        };
        let out = t.step(&input);
        assert_eq!((out.chi, out.zeta), (leader.p, leader.v));
        let u_max = V3::from(sc.safety.u_max);
        assert!(out.u.iter().zip(u_max.iter()).all(|(u, m)| u.abs() <= *m));
        assert_eq!(out.qp.status, QpStatus::Disabled);
        let nbs = [
            NeighbourEstimate {
                id: 1,
                chi: V3::new(2.0, 0.0, 0.0),
                zeta: V3::zeros(),
            },
            NeighbourEstimate {
                id: 2,
                chi: V3::new(4.0, 0.0, 0.0),
                zeta: V3::new(0.0, 2.0, 0.0),
            },
        ];
        let out = t.step(&AgentInput {
            leader: None,
            neighbours: &nbs,
            ..input
        });
        assert_eq!(out.chi, V3::new(3.0, 0.0, 0.0));
        assert_eq!(out.zeta, V3::new(0.0, 1.0, 0.0));
    }
}
