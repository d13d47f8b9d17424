//! The fault schedule: which faults start and end at tick k, in the one
//! order every runner applies them (per fault, in the order the faults were
//! added: its start, then its end). Link faults (`delay`, `drop`,
//! `partition`) act in the receivers' inboxes: their start is a transition
//! only so that a runner can time it.

use scenario::{Corruption, FaultKind, Scenario};

/// What happens to an agent at the start of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// A `kill` begins: the agent is gone from this tick.
    Kill(usize),
    /// A `kill` with a duration ends: the agent starts afresh at this tick.
    Restart(usize),
    /// A `stall` begins: the agent computes and sends nothing.
    Stall(usize),
    /// A `stall` ends.
    Resume(usize),
    /// A `corrupt` fault begins (the follower corrupts its own output,
    /// [`crate::follower::Follower::step`]).
    Corrupt(usize, Corruption),
    /// A `corrupt` fault ends.
    Uncorrupt(usize, Corruption),
    /// A link fault begins (it acts in the receivers' inboxes).
    LinkFault,
}

impl Action {
    /// The fault begins with this action.
    pub fn is_start(self) -> bool {
        matches!(
            self,
            Action::Kill(_) | Action::Stall(_) | Action::Corrupt(..) | Action::LinkFault
        )
    }
}

/// One transition at a tick: the fault's index in the schedule (its track
/// in the fault log) and what it does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    /// Index of the fault in the schedule (= its report in the fault log).
    pub track: usize,
    /// What happens.
    pub action: Action,
}

#[derive(Debug, Clone)]
struct Entry {
    kind: FaultKind,
    start: u64,
    end: Option<u64>,
}

/// The scripted faults of a scenario plus the live ones added during a run.
#[derive(Debug, Clone, Default)]
pub struct Schedule {
    entries: Vec<Entry>,
}

impl Schedule {
    /// The scenario's scripted faults (track i = `scenario.faults[i]`).
    pub fn new(scenario: &Scenario) -> Self {
        let mut s = Self::default();
        for f in &scenario.faults {
            s.add(f.kind.clone(), f.start_tick, f.end_tick);
        }
        s
    }

    /// Add a fault in effect over [start, end); returns its track.
    pub fn add(&mut self, kind: FaultKind, start: u64, end: Option<u64>) -> usize {
        self.entries.push(Entry { kind, start, end });
        self.entries.len() - 1
    }

    /// Number of faults scheduled.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// No fault scheduled.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The transitions at the start of tick `k`, in order.
    pub fn at(&self, k: u64) -> impl Iterator<Item = Transition> + '_ {
        self.entries.iter().enumerate().flat_map(move |(track, e)| {
            let start = (e.start == k).then(|| start_action(&e.kind)).flatten();
            let end = (e.end == Some(k)).then(|| end_action(&e.kind)).flatten();
            start
                .into_iter()
                .chain(end)
                .map(move |action| Transition { track, action })
        })
    }
}

fn start_action(kind: &FaultKind) -> Option<Action> {
    match *kind {
        FaultKind::Kill { agent } => Some(Action::Kill(agent)),
        FaultKind::Stall { agent } => Some(Action::Stall(agent)),
        FaultKind::Corrupt { agent, how } => Some(Action::Corrupt(agent, how)),
        FaultKind::Delay { .. } | FaultKind::Drop { .. } | FaultKind::Partition { .. } => {
            Some(Action::LinkFault)
        }
    }
}

fn end_action(kind: &FaultKind) -> Option<Action> {
    match *kind {
        FaultKind::Kill { agent } => Some(Action::Restart(agent)),
        FaultKind::Stall { agent } => Some(Action::Resume(agent)),
        FaultKind::Corrupt { agent, how } => Some(Action::Uncorrupt(agent, how)),
        FaultKind::Delay { .. } | FaultKind::Drop { .. } | FaultKind::Partition { .. } => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_before_ends_per_fault_in_order_and_links_have_none() {
        let mut s = Schedule::default();
        let kill = s.add(FaultKind::Kill { agent: 1 }, 10, Some(20));
        let stall = s.add(FaultKind::Stall { agent: 2 }, 20, Some(30));
        let link = s.add(
            FaultKind::Partition {
                links: vec![(0, 1)],
            },
            10,
            Some(20),
        );
        assert_eq!(s.len(), 3);
        let at10: Vec<_> = s.at(10).collect();
        assert_eq!(
            at10,
            [
                Transition {
                    track: kill,
                    action: Action::Kill(1)
                },
                Transition {
                    track: link,
                    action: Action::LinkFault
                }
            ]
        );
        let at20: Vec<_> = s.at(20).collect();
        assert_eq!(
            at20,
            [
                Transition {
                    track: kill,
                    action: Action::Restart(1)
                },
                Transition {
                    track: stall,
                    action: Action::Stall(2)
                }
            ]
        );
        assert!(s.at(15).next().is_none());
        assert!(s
            .at(10)
            .any(|t| t.track == link && t.action == Action::LinkFault));
        assert!(
            s.at(20).all(|t| t.track != link),
            "a link fault's end is no action"
        );
        assert!(s.at(20).all(|t| t.action != Action::LinkFault));
        let one = s.add(FaultKind::Stall { agent: 0 }, 5, Some(5));
        let at5: Vec<_> = s.at(5).map(|t| t.action).collect();
        assert_eq!(at5, [Action::Stall(0), Action::Resume(0)], "track {one}");
    }
}
