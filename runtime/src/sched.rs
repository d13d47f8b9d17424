//! How the processes of a run share the cores: the scheduling policy each
//! process takes at start, chosen from the mode and its seat (plant or
//! agent).
//!
//! Measured on this machine class (2 vCPUs, Linux 6.18, whose fair class is
//! EEVDF), with `examples/wake_floor.rs` (the unavoidable part of a lockstep
//! tick only: 64 agent processes that each wake, work 2 µs and report, and
//! a plant): yield-polling under the normal policy averages 773 µs a tick
//! (p50 111 µs, p99 7.9 ms: EEVDF pushes a yielding task's deadline a slice
//! further on every `sched_yield`, so a waiter that polled long is served
//! last once its message is there), the same under SCHED_RR 126 µs (p99
//! 177 µs: `sched_yield` is then a strict round robin), a futex wake-up
//! chain 188–229 µs, a futex broadcast 281–374 µs. Hence:
//!
//! - **lockstep**: every process SCHED_RR at one priority (default 1, the
//!   lowest realtime priority: above ordinary processes, below any realtime
//!   run). The waiters yield-poll ([`crate::wait`]); each yield hands the
//!   core to the next process of the round, so a tick costs one turn per
//!   process and core. Polling is bounded (a waiter naps after
//!   [`crate::wait::WaitPolicy::LOCKSTEP`]'s `spin_for`), so a stalled peer
//!   cannot hold the cores;
//! - **realtime**: agents SCHED_FIFO at the priority (default 10), the plant
//!   one above them: the tick master preempts any agent the moment its
//!   deadline comes, and it sleeps rather than polls while it waits
//!   ([`above_agents`]), so it never holds a core the agents need;
//! - **a host's bridge** (a run over several hosts) takes the plant's seat:
//!   lockstep SCHED_RR with everyone, realtime SCHED_FIFO one above the
//!   agents, since it sleeps on its bell between passes rather than polls;
//! - where the system refuses a realtime policy (no CAP_SYS_NICE and no
//!   RLIMIT_RTPRIO), the process stays under the normal policy and says so
//!   in its log; the run is correct, only slower.

use std::sync::atomic::{AtomicU8, Ordering};

use scenario::Mode;
use serde::Serialize;

/// Which process of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seat {
    Plant,
    Agent,
    /// A run over several hosts: a host's bridge. It sleeps between
    /// passes in realtime, so it sits with the plant, above the agents.
    Bridge,
}

/// The policy a process asked for, or obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// The normal (fair) class.
    Normal,
    /// SCHED_RR at this priority.
    RoundRobin(i32),
    /// SCHED_FIFO at this priority.
    Fifo(i32),
}

/// The default priority of a mode's processes (lockstep: the lowest
/// realtime priority; realtime: 10, agents; the plant one above).
pub fn default_priority(mode: Mode) -> i32 {
    match mode {
        Mode::Lockstep => 1,
        Mode::Realtime => 10,
    }
}

/// The policy of `seat` in a run of `mode` whose processes run at
/// `priority` (`None`: the normal class for everyone).
pub fn policy_for(mode: Mode, seat: Seat, priority: Option<i32>) -> Policy {
    let Some(p) = priority else {
        return Policy::Normal;
    };
    // The plant sits one above the agents: at most 99.
    let p = p.clamp(1, 98);
    match (mode, seat) {
        (Mode::Lockstep, _) => Policy::RoundRobin(p),
        (Mode::Realtime, Seat::Agent) => Policy::Fifo(p),
        (Mode::Realtime, Seat::Plant | Seat::Bridge) => Policy::Fifo(p + 1),
    }
}

const NORMAL: u8 = 0;
const ROUND_ROBIN: u8 = 1;
const FIFO: u8 = 2;
static OBTAINED: AtomicU8 = AtomicU8::new(NORMAL);

/// Apply `policy` to the calling process (and, realtime, a timer slack of
/// 1 µs so that sleeps end on time). Returns the policy obtained: the
/// normal class when the system refuses, with the reason as `Err`.
pub fn apply(policy: Policy, realtime_slack: bool) -> Result<Policy, (Policy, std::io::Error)> {
    if realtime_slack {
        // SAFETY: prctl with plain integer arguments.
        unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong, 0, 0, 0);
        }
    }
    let (class, p, tag) = match policy {
        Policy::Normal => {
            OBTAINED.store(NORMAL, Ordering::Relaxed);
            return Ok(Policy::Normal);
        }
        Policy::RoundRobin(p) => (libc::SCHED_RR, p, ROUND_ROBIN),
        Policy::Fifo(p) => (libc::SCHED_FIFO, p, FIFO),
    };
    let param = libc::sched_param {
        sched_priority: p.clamp(1, 99),
    };
    // SAFETY: a valid sched_param for the calling process.
    if unsafe { libc::sched_setscheduler(0, class, &param) } != 0 {
        OBTAINED.store(NORMAL, Ordering::Relaxed);
        return Err((Policy::Normal, std::io::Error::last_os_error()));
    }
    OBTAINED.store(tag, Ordering::Relaxed);
    Ok(policy)
}

/// The realtime plant runs above its agents (SCHED_FIFO obtained): it must
/// sleep while it waits, since a `sched_yield` would hand its core to no one.
pub fn above_agents() -> bool {
    OBTAINED.load(Ordering::Relaxed) == FIFO
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_is_one_round_robin_and_the_realtime_plant_sits_above() {
        assert_eq!(
            policy_for(Mode::Lockstep, Seat::Plant, Some(1)),
            policy_for(Mode::Lockstep, Seat::Agent, Some(1))
        );
        assert_eq!(
            policy_for(Mode::Lockstep, Seat::Agent, Some(1)),
            Policy::RoundRobin(1)
        );
        assert_eq!(
            policy_for(Mode::Realtime, Seat::Agent, Some(10)),
            Policy::Fifo(10)
        );
        assert_eq!(
            policy_for(Mode::Realtime, Seat::Plant, Some(10)),
            Policy::Fifo(11)
        );
        assert_eq!(
            policy_for(Mode::Realtime, Seat::Bridge, Some(10)),
            Policy::Fifo(11),
            "a realtime bridge sleeps between passes: above the agents"
        );
        assert_eq!(
            policy_for(Mode::Lockstep, Seat::Bridge, Some(1)),
            Policy::RoundRobin(1)
        );
        assert_eq!(
            policy_for(Mode::Realtime, Seat::Plant, Some(99)),
            Policy::Fifo(99),
            "the plant's priority stays in range"
        );
        assert_eq!(
            policy_for(Mode::Realtime, Seat::Plant, None),
            Policy::Normal
        );
    }

    #[test]
    fn the_normal_class_is_always_obtained() {
        assert!(matches!(apply(Policy::Normal, false), Ok(Policy::Normal)));
        assert!(!above_agents());
    }
}
