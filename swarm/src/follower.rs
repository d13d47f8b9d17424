//! One follower's tick, the same in every runner (the agent process and the
//! in-process reference both call [`Follower::step`]): the control law fed
//! from the [`Inbox`], the scripted corruption of what is sent, and the
//! cut-off rule.
//!
//! At tick k the follower sees its own p, v from the world, the leader of
//! tick k only with a leader edge (a_i0 = 1), the usable neighbour
//! estimates of the inbox (one-tick delay, link faults, staleness rule;
//! sorted by id), every obstacle and, with follower avoidance, every other
//! follower (the controller applies the sensing radius itself).

use control::{AgentInput, Controller, Law};
use scenario::{Corruption, FaultKind, Scenario};
use state::{AgentOutput, FollowerState, LeaderState, ObstacleState, V3};

use crate::inbox::Inbox;

/// What a follower sends at tick k.
#[derive(Debug, Clone, PartialEq)]
pub struct Sent {
    /// The command the plant receives; `None`: the message carries a stale
    /// tick (an `out_of_order` corruption) and the plant discards it.
    pub command: Option<V3>,
    /// The tick stamped on the estimate and the command.
    pub stamp: u64,
    /// The estimate (χ_i, ς_i) published to the graph neighbours (16).
    pub chi: V3,
    /// See [`Sent::chi`].
    pub zeta: V3,
    /// The controller's output with `u` replaced by the command sent: what
    /// the plant records for this follower.
    pub report: AgentOutput,
    /// Fewer usable neighbour estimates than graph neighbours this tick.
    pub stale: bool,
    /// The follower lost (or found again) every path to the leader at this
    /// tick: the line for the run's log.
    pub note: Option<String>,
}

/// One follower: its control law, its inbox and its fault state.
#[derive(Debug, Clone)]
pub struct Follower<L = Controller> {
    index: usize,
    law: L,
    /// The law as it was at the start: a restart begins from it.
    initial: L,
    inbox: Inbox,
    degree: usize,
    leader_edge: bool,
    /// Scripted corruptions of this follower: [start, end) and how.
    corruption: Vec<(u64, u64, Corruption)>,
    u_max: V3,
    /// Cut off from every path to the leader at the previous tick.
    cut_off: bool,
}

impl Follower<Controller> {
    /// Follower `index` (0-based) of `scenario` with the paper's controller.
    pub fn paper(scenario: &Scenario, index: usize) -> Self {
        Follower::new(scenario, index, Controller::new(scenario, index))
    }
}

impl<L: Law + Clone> Follower<L> {
    /// Follower `index` (0-based) of `scenario` running `law`.
    pub fn new(scenario: &Scenario, index: usize, law: L) -> Self {
        let corruption = scenario
            .faults
            .iter()
            .filter_map(|f| match f.kind {
                FaultKind::Corrupt { agent, how } if agent == index => {
                    Some((f.start_tick, f.end_tick.unwrap_or(u64::MAX), how))
                }
                _ => None,
            })
            .collect();
        Self {
            index,
            initial: law.clone(),
            law,
            inbox: Inbox::new(scenario, index),
            degree: scenario.graph.neighbours(index).len(),
            leader_edge: scenario.graph.has_leader_edge(index),
            corruption,
            u_max: V3::from(scenario.safety.u_max),
            cut_off: false,
        }
    }

    /// 0-based follower index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The neighbour estimates received so far (deliver into it with
    /// [`Inbox::receive`], add live link faults with [`Inbox::add_fault`]).
    pub fn inbox(&mut self) -> &mut Inbox {
        &mut self.inbox
    }

    /// The control law.
    pub fn law(&self) -> &L {
        &self.law
    }

    /// Start afresh (a restarted agent): the law as at the start, an empty
    /// inbox (its link faults kept), not cut off.
    pub fn restart(&mut self) {
        self.law = self.initial.clone();
        self.inbox.clear();
        self.cut_off = false;
    }

    /// The scripted corruption in effect at tick `k`, if any.
    pub fn corruption_at(&self, k: u64) -> Option<Corruption> {
        self.corruption
            .iter()
            .find(|(s, e, _)| *s <= k && k < *e)
            .map(|(_, _, how)| *how)
    }

    /// Tick `k` at time `t`: own state `own`, the leader (used only with a
    /// leader edge), every obstacle, and every follower for avoidance
    /// (empty when avoidance is off).
    pub fn step(
        &mut self,
        k: u64,
        t: f64,
        own: FollowerState,
        leader: Option<LeaderState>,
        obstacles: &[ObstacleState],
        peers: &[FollowerState],
    ) -> Sent {
        let neighbours = self.inbox.current(k);
        let stale = neighbours.len() < self.degree;
        // At tick 0 nobody has published yet: not a loss.
        let lost = k > 0 && !self.leader_edge && neighbours.is_empty() && self.degree > 0;
        let note = (lost != self.cut_off).then(|| cut_off_note(lost, t, self.index));
        self.cut_off = lost;
        let input = AgentInput {
            tick: k,
            t,
            p: own.p,
            v: own.v,
            leader: leader.filter(|_| self.leader_edge),
            neighbours,
            obstacles,
            peers,
        };
        let out = self.law.step(&input);
        let (command, stamp, chi, zeta) = match self.corruption_at(k) {
            Some(how) => corrupt_output(how, k, &out, &self.u_max),
            None => (Some(out.u), k, out.chi, out.zeta),
        };
        let mut report = out;
        if let Some(u) = command {
            report.u = u;
        }
        Sent {
            command,
            stamp,
            chi,
            zeta,
            report,
            stale,
            note,
        }
    }
}

/// The run-log line of a follower that lost (`lost`) or found again every
/// path to the leader at time `t`.
fn cut_off_note(lost: bool, t: f64, index: usize) -> String {
    if lost {
        format!(
            "t={t:.3} follower {}: no path to the leader (every neighbour silent); predicting with its own estimate",
            index + 1
        )
    } else {
        format!("t={t:.3} follower {}: hears a neighbour again", index + 1)
    }
}

/// What a corrupt agent (the `corrupt` fault) sends instead of its real
/// output at tick `k`: (command the plant receives, tick stamped on the
/// estimate, χ, ς). `None` command: the command carries a stale tick and the
/// plant discards it.
pub fn corrupt_output(
    how: Corruption,
    k: u64,
    out: &AgentOutput,
    u_max: &V3,
) -> (Option<V3>, u64, V3, V3) {
    match how {
        Corruption::NonFinite => {
            let nan = V3::repeat(f64::NAN);
            (Some(nan), k, nan, nan)
        }
        Corruption::OutOfBounds => (Some(u_max * 10.0), k, out.chi, out.zeta),
        // A replay from the start of the run: older than anything accepted,
        // so every receiver rejects it for as long as the fault lasts.
        Corruption::OutOfOrder => (None, 0, out.chi, out.zeta),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::fixtures::paper_scenario;
    use scenario::Fault;

    fn world_of(sc: &Scenario) -> (Vec<FollowerState>, Vec<ObstacleState>) {
        let plant = dynamics::Plant::new(sc);
        let w = plant.world();
        (w.followers, w.obstacles)
    }

    #[test]
    fn a_follower_without_neighbours_or_leader_is_cut_off_once() {
        let sc = paper_scenario();
        // Follower 4 (index 3) has no leader edge in the paper's graph.
        assert!(!sc.graph.has_leader_edge(3));
        let (followers, obstacles) = world_of(&sc);
        let mut f = Follower::paper(&sc, 3);
        let s0 = f.step(0, 0.0, followers[3], None, &obstacles, &[]);
        assert!(s0.stale, "nothing received yet");
        assert_eq!(s0.note, None, "tick 0 is not a loss");
        let s1 = f.step(1, 0.001, followers[3], None, &obstacles, &[]);
        let note = s1.note.expect("cut off at tick 1");
        assert!(note.contains("follower 4: no path to the leader"), "{note}");
        let s2 = f.step(2, 0.002, followers[3], None, &obstacles, &[]);
        assert_eq!(s2.note, None, "said once");
        let nb = sc.graph.neighbours(3)[0];
        f.inbox()
            .receive(nb, 2, V3::new(1.0, 2.0, 3.0), V3::zeros());
        let s3 = f.step(3, 0.003, followers[3], None, &obstacles, &[]);
        assert!(s3
            .note
            .expect("found again")
            .contains("hears a neighbour again"));
    }

    #[test]
    fn corruption_replaces_what_is_sent_within_its_interval() {
        let mut sc = paper_scenario();
        sc.faults.push(Fault {
            kind: FaultKind::Corrupt {
                agent: 0,
                how: Corruption::OutOfBounds,
            },
            start_tick: 5,
            end_tick: Some(7),
        });
        let (followers, obstacles) = world_of(&sc);
        let leader = dynamics::Plant::new(&sc).world().leader;
        let mut f = Follower::paper(&sc, 0);
        let u_max = V3::from(sc.safety.u_max);
        for k in 0..9 {
            let s = f.step(
                k,
                k as f64 * sc.dt,
                followers[0],
                Some(leader),
                &obstacles,
                &[],
            );
            let corrupt = (5..7).contains(&k);
            assert_eq!(f.corruption_at(k).is_some(), corrupt, "tick {k}");
            if corrupt {
                assert_eq!(s.command, Some(u_max * 10.0));
                assert_eq!(s.report.u, u_max * 10.0, "the report shows what was sent");
            } else {
                assert_eq!(s.command, Some(s.report.u));
            }
            assert_eq!(s.stamp, k);
        }
    }

    #[test]
    fn out_of_order_sends_no_usable_command_and_restart_starts_afresh() {
        let sc = paper_scenario();
        let (followers, obstacles) = world_of(&sc);
        let leader = dynamics::Plant::new(&sc).world().leader;
        let out = Follower::paper(&sc, 0)
            .step(0, 0.0, followers[0], Some(leader), &obstacles, &[])
            .report;
        let (cmd, stamp, _, _) = corrupt_output(Corruption::OutOfOrder, 9, &out, &V3::zeros());
        assert_eq!((cmd, stamp), (None, 0));

        let mut a = Follower::paper(&sc, 0);
        let first = a.step(0, 0.0, followers[0], Some(leader), &obstacles, &[]);
        for k in 1..20 {
            a.step(
                k,
                k as f64 * sc.dt,
                followers[0],
                Some(leader),
                &obstacles,
                &[],
            );
        }
        a.restart();
        let again = a.step(0, 0.0, followers[0], Some(leader), &obstacles, &[]);
        assert_eq!(first, again, "a restarted follower computes as a new one");
    }
}
