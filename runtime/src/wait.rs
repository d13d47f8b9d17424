//! The waiting strategy for this machine class (2 vCPUs, more processes than
//! cores).
//!
//! Measured: pure busy-spinning with more processes than cores collapses to
//! milliseconds per tick, blocking on an iceoryx2 event costs ~80–100 µs per
//! wake-up, `sched_yield` polling ~5 µs per tick for 4 agents. So a waiter
//! first polls with `sched_yield` between polls (it gives the core to a
//! runnable peer, and returns at once when there is none) for a bounded
//! time, then blocks in short naps: a realtime agent on the plant's tick
//! bell ([`ipc_types::bell`]: one futex word, rung after every world; a
//! nap also ends on its timeout, so a lost ring costs at most that), else
//! a plain sleep. An idle process therefore burns at most `spin_for` of CPU
//! per wait.

use std::time::{Duration, Instant};

/// How long to poll before napping, and how long a nap is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaitPolicy {
    /// Yield-poll this long after the wait began.
    pub spin_for: Duration,
    /// Then nap this long between polls.
    pub nap: Duration,
}

impl WaitPolicy {
    /// Lockstep: the next message normally arrives within tens of µs; naps
    /// only when a peer is stalled (or the run is being set up).
    pub const LOCKSTEP: WaitPolicy = WaitPolicy {
        spin_for: Duration::from_millis(5),
        nap: Duration::from_micros(200),
    };
    /// Realtime agents, once woken shortly before the next tick is due
    /// (they sleep until then): poll for a while, then sleep on the tick
    /// bell (the plant rings it after every world).
    pub const REALTIME_AGENT: WaitPolicy = WaitPolicy {
        spin_for: Duration::from_micros(400),
        nap: Duration::from_millis(3),
    };
    /// Set-up phases (connecting, waiting for readiness).
    pub const SETUP: WaitPolicy = WaitPolicy {
        spin_for: Duration::from_micros(200),
        nap: Duration::from_millis(1),
    };
    /// An agent that has announced its ports, waiting for the first world
    /// under the tick loop's (realtime) policy: sleeps on the tick bell
    /// only (the plant rings it after each world), so that a swarm of
    /// them leaves the cores to the agents still setting up and to the
    /// orchestrator that is starting them. A sleep ends at least this
    /// often for the liveness and stop checks.
    pub const ANNOUNCED: WaitPolicy = WaitPolicy {
        spin_for: Duration::ZERO,
        nap: Duration::from_millis(10),
    };
}

/// A realtime agent wakes up this long before the next world is due, then
/// polls ([`WaitPolicy::REALTIME_AGENT`]).
pub const REALTIME_WAKE_AHEAD: Duration = Duration::from_micros(200);

/// Back-off state of one wait. The clock starts at the first empty poll
/// ([`Backoff::idle`]), not at [`Backoff::new`]: a wait whose first poll
/// succeeds (the common case in lockstep) reads no clock at all.
#[derive(Debug, Clone)]
pub struct Backoff {
    start: Option<Instant>,
    policy: WaitPolicy,
    polls: u64,
}

impl Backoff {
    pub fn new(policy: WaitPolicy) -> Self {
        Self {
            start: None,
            policy,
            polls: 0,
        }
    }

    /// Time since the first empty poll (zero before it).
    pub fn elapsed(&self) -> Duration {
        self.start.map_or(Duration::ZERO, |s| s.elapsed())
    }

    /// Number of empty polls so far.
    pub fn polls(&self) -> u64 {
        self.polls
    }

    /// Called after a poll found nothing: yield, or nap with `block(nap)`
    /// (which should block on a listener with that timeout, or sleep).
    #[inline]
    pub fn idle(&mut self, block: impl FnOnce(Duration)) {
        self.polls += 1;
        let waited = match self.start {
            Some(s) => s.elapsed(),
            None => {
                self.start = Some(Instant::now());
                Duration::ZERO
            }
        };
        if waited < self.policy.spin_for {
            yield_now();
        } else {
            block(self.policy.nap);
        }
    }

    /// [`Backoff::idle`] with a plain sleep as the nap.
    #[inline]
    pub fn idle_sleep(&mut self) {
        self.idle(std::thread::sleep)
    }
}

/// Online CPUs of the machine (not this thread's affinity mask, which
/// `available_parallelism` would report: a pinned process sees one).
pub fn online_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n >= 1 {
        n as usize
    } else {
        1
    }
}

/// The CPU this thread runs on now, plus one (0: not known), as carried in
/// [`ipc_types::CommandMsg::cpu`]. `sched_getcpu(3)`: a vDSO read, no syscall.
#[inline]
pub fn current_cpu_tag() -> u32 {
    // SAFETY: sched_getcpu has no preconditions.
    let c = unsafe { libc::sched_getcpu() };
    if c >= 0 {
        c as u32 + 1
    } else {
        0
    }
}

/// Lockstep plant, after a poll that left commands outstanding: true when
/// every agent still computing last ran on another CPU than `mine` (tags as
/// in [`current_cpu_tag`]; an unknown tag counts as this CPU). Yielding
/// would then only hand this core to agents that have answered and can do
/// nothing but poll (a full round of empty turns, ~1 µs each, measured at
/// +11 µs per such tick with 16 agents): the plant spins instead
/// ([`SPIN_BUDGET`]).
#[inline]
pub fn others_only(mine: u32, outstanding: impl IntoIterator<Item = u32>) -> bool {
    mine != 0 && outstanding.into_iter().all(|c| c != 0 && c != mine)
}

/// How long per tick a lockstep plant may spin under [`others_only`]
/// before it yields again (bounds the waste when an agent on another core
/// is slow or stopped).
pub const SPIN_BUDGET: Duration = Duration::from_micros(50);

/// The spinning allowance of one tick's wait: [`SPIN_BUDGET`] from the
/// first time it is asked.
#[derive(Debug, Default)]
pub struct SpinBudget {
    until: Option<Instant>,
}

impl SpinBudget {
    /// Spin once (a CPU pause) if the budget is not used up; returns
    /// whether it did (the caller polls again), else the caller yields.
    #[inline]
    pub fn spin(&mut self) -> bool {
        let until = *self
            .until
            .get_or_insert_with(|| Instant::now() + SPIN_BUDGET);
        if Instant::now() < until {
            std::hint::spin_loop();
            true
        } else {
            false
        }
    }
}

/// CLOCK_MONOTONIC in nanoseconds (the same clock in every process, so
/// timestamps can be compared across processes).
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `sched_yield(2)`.
#[inline]
pub fn yield_now() {
    // SAFETY: no preconditions.
    unsafe {
        libc::sched_yield();
    }
}

/// Sleep until `deadline`: a plain sleep for all but the last `spin` of it,
/// then yield-polling the clock (sleep granularity and timer slack are
/// ~50–100 µs on this machine class).
pub fn sleep_until(deadline: Instant, spin: Duration) {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > spin {
            std::thread::sleep(left - spin);
        } else {
            yield_now();
        }
    }
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (an absolute
/// `clock_nanosleep`, so a late wake-up of one tick does not shift the
/// next). Returns at once for a past deadline.
pub fn sleep_until_monotonic_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
    // EINTR (a signal) just ends the sleep early: the caller polls anyway.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}

/// The plant's realtime schedule as seen by an agent: world k is due at
/// t0 + k·dt (CLOCK_MONOTONIC). Estimated from the worlds' publish stamps
/// as t0 ≈ min_k (published_ns_k − k·dt): a stamp is never earlier than its
/// deadline, so the minimum converges to the plant's schedule plus its
/// smallest lateness, and a late world (or a late wake-up of the agent)
/// does not move the next wake-up.
#[derive(Debug, Clone, Copy)]
pub struct TickSchedule {
    dt_ns: u64,
    t0_ns: Option<u64>,
}

impl TickSchedule {
    pub fn new(dt: Duration) -> Self {
        Self {
            dt_ns: dt.as_nanos().max(1) as u64,
            t0_ns: None,
        }
    }

    /// Take in world `tick`, published at `published_ns`.
    pub fn observe(&mut self, tick: u64, published_ns: u64) {
        let Some(t0) = published_ns.checked_sub(tick.saturating_mul(self.dt_ns)) else {
            return;
        };
        self.t0_ns = Some(self.t0_ns.map_or(t0, |old| old.min(t0)));
    }

    /// When world `tick` is due (None before any observation).
    pub fn due_ns(&self, tick: u64) -> Option<u64> {
        self.t0_ns
            .map(|t0| t0.saturating_add(tick.saturating_mul(self.dt_ns)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_switches_from_yielding_to_napping() {
        let mut b = Backoff::new(WaitPolicy {
            spin_for: Duration::ZERO,
            nap: Duration::from_micros(1),
        });
        let mut naps = 0;
        b.idle(|d| {
            assert_eq!(d, Duration::from_micros(1));
            naps += 1;
        });
        assert_eq!(naps, 1);
        let mut b = Backoff::new(WaitPolicy {
            spin_for: Duration::from_secs(3600),
            nap: Duration::from_micros(1),
        });
        assert_eq!(
            b.elapsed(),
            Duration::ZERO,
            "no clock before the first empty poll"
        );
        b.idle(|_| panic!("must yield, not nap, during the spin phase"));
        assert_eq!(b.polls(), 1);
        std::thread::sleep(Duration::from_millis(2));
        assert!(b.elapsed() >= Duration::from_millis(2));
    }

    #[test]
    fn tick_schedule_keeps_the_earliest_anchor() {
        let mut s = TickSchedule::new(Duration::from_millis(1));
        assert_eq!(s.due_ns(1), None);
        // World 10 late by 300 µs, world 11 late by 50 µs, world 12 late by 900 µs.
        s.observe(10, 10_000_000 + 5_000_000 + 300_000);
        s.observe(11, 11_000_000 + 5_000_000 + 50_000);
        s.observe(12, 12_000_000 + 5_000_000 + 900_000);
        assert_eq!(s.due_ns(13), Some(13_000_000 + 5_000_000 + 50_000));
        // A stamp before k·dt cannot anchor (would underflow).
        s.observe(u64::MAX / 2, 3);
        assert_eq!(s.due_ns(0), Some(5_050_000));
    }

    #[test]
    fn spinning_only_when_every_outstanding_agent_is_elsewhere() {
        assert!(others_only(1, [2, 2]));
        assert!(!others_only(1, [2, 1]), "one shares the plant's core");
        assert!(!others_only(1, [2, 0]), "unknown counts as this core");
        assert!(!others_only(0, [2]), "the plant's own CPU unknown");
        assert!(others_only(3, []), "nothing outstanding");
        let t = current_cpu_tag();
        assert!(t >= 1, "sched_getcpu works here");
        let mut b = SpinBudget::default();
        let t0 = Instant::now();
        let mut spins = 0u64;
        while b.spin() {
            spins += 1;
        }
        assert!(spins > 0 && t0.elapsed() >= SPIN_BUDGET);
        assert!(!b.spin(), "a used-up budget stays used up");
    }

    #[test]
    fn sleep_until_a_past_deadline_returns() {
        sleep_until_monotonic_ns(0);
        sleep_until(Instant::now(), Duration::from_micros(100));
    }
}
