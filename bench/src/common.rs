//! Bookkeeping shared by every transport: the plant's open ticks (round trip
//! and missed deadlines) and the agent's per-tick work (take in the
//! neighbours' estimates, run the trivial controller, time it).

use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use ipc_types::{CommandMsg, EstimateMsg, LeaderMsg, WorldMsg};
use runtime::wait;

use super::proto::{self, now_ns, HistData, NodeReport};

/// One published tick whose commands are not all in yet.
#[derive(Debug, Clone)]
struct Open {
    tick: u64,
    published_ns: u64,
    got: Vec<bool>,
    remaining: usize,
}

/// The plant's view of the ticks in flight (realtime: a command may arrive
/// after the next tick was published; up to 4 ticks are kept open).
pub struct Tracks {
    n: usize,
    warmup: u64,
    open: std::collections::VecDeque<Open>,
    pub round_trip: Histogram<u64>,
    /// Newest command tick per agent.
    pub latest: Vec<Option<u64>>,
    pub missed: u64,
    pub overruns: u64,
}

impl Tracks {
    pub fn new(n: usize, warmup: u64) -> Self {
        Self {
            n,
            warmup,
            open: std::collections::VecDeque::with_capacity(5),
            round_trip: proto::histogram(),
            latest: vec![None; n],
            missed: 0,
            overruns: 0,
        }
    }

    /// Realtime: sleep until tick `k` is due at `deadline`; a tick started
    /// more than `period` late (after warm-up) is an overrun.
    pub fn start_realtime_tick(&mut self, k: u64, deadline: Instant, period: Duration) {
        wait::sleep_until(deadline, Duration::from_micros(80));
        if Instant::now().saturating_duration_since(deadline) > period && k >= self.warmup {
            self.overruns += 1;
        }
    }

    /// Tick `tick` was published at `published_ns`.
    pub fn publish(&mut self, tick: u64, published_ns: u64) {
        // Reuse the oldest track's buffer: no allocation per tick.
        let mut got = if self.open.len() >= 4 {
            self.open.pop_front().map(|o| o.got).unwrap_or_default()
        } else {
            Vec::with_capacity(self.n)
        };
        while self.open.len() >= 4 {
            self.open.pop_front();
        }
        got.clear();
        got.resize(self.n, false);
        self.open.push_back(Open {
            tick,
            published_ns,
            got,
            remaining: self.n,
        });
    }

    /// A command arrived; `now` (CLOCK_MONOTONIC ns) is read only if it
    /// completes its tick (one clock read per tick, not per command).
    pub fn command(&mut self, c: &CommandMsg, now: impl FnOnce() -> u64) {
        let i = c.agent as usize;
        if i >= self.n {
            return;
        }
        if self.latest[i].is_none_or(|l| c.tick > l) {
            self.latest[i] = Some(c.tick);
        }
        if let Some(o) = self.open.iter_mut().find(|o| o.tick == c.tick) {
            if !o.got[i] {
                o.got[i] = true;
                o.remaining -= 1;
                if o.remaining == 0 && o.tick >= self.warmup {
                    let _ = self
                        .round_trip
                        .record(now().saturating_sub(o.published_ns).max(1));
                }
            }
        }
    }

    /// Commands of `tick` still outstanding.
    pub fn outstanding(&self, tick: u64) -> usize {
        self.open
            .iter()
            .find(|o| o.tick == tick)
            .map(|o| o.remaining)
            .unwrap_or(0)
    }

    /// Realtime, at the deadline after tick `k`: count a missed tick if some
    /// agent's tick-k command is not in.
    pub fn deadline(&mut self, k: u64) {
        if k >= self.warmup && self.latest.iter().any(|l| l.is_none_or(|t| t < k)) {
            self.missed += 1;
        }
    }

    pub fn report(&self, ticks: u64, loop_s: f64) -> NodeReport {
        NodeReport {
            ticks,
            round_trip: HistData::of(&self.round_trip),
            missed: self.missed,
            overruns: self.overruns,
            loop_s,
            ..Default::default()
        }
    }
}

/// One agent's per-tick work, identical for every transport.
pub struct AgentCore {
    pub i: usize,
    warmup: u64,
    pub leader: Option<LeaderMsg>,
    /// Newest estimate per neighbour (by position in the neighbour list).
    nb: Vec<Option<EstimateMsg>>,
    /// Estimates received since the last tick began (not yet timed).
    fresh: Vec<EstimateMsg>,
    nb_buf: Vec<EstimateMsg>,
    /// (tick, inputs in, compute end) of the step not yet recorded.
    pending: Option<(u64, u64, u64)>,
    link: Histogram<u64>,
    compute: Histogram<u64>,
    pub ticks: u64,
}

impl AgentCore {
    pub fn new(i: usize, degree: usize, warmup: u64) -> Self {
        Self {
            i,
            warmup,
            leader: None,
            nb: vec![None; degree],
            fresh: Vec::with_capacity(4 * degree.max(1)),
            nb_buf: Vec::with_capacity(degree),
            pending: None,
            link: proto::histogram(),
            compute: proto::histogram(),
            ticks: 0,
        }
    }

    /// An estimate from the neighbour at position `slot` was taken in.
    #[inline]
    pub fn estimate(&mut self, slot: usize, e: EstimateMsg) {
        if let Some(s) = self.nb.get_mut(slot) {
            if s.is_none_or(|o| e.tick > o.tick) {
                *s = Some(e);
            }
            self.fresh.push(e);
        }
    }

    /// The leader's state of this tick arrived.
    #[inline]
    pub fn leader(&mut self, l: LeaderMsg) {
        if self.leader.is_none_or(|o| l.tick >= o.tick) {
            self.leader = Some(l);
        }
    }

    /// Tick `world.tick`: run the controller on the inputs taken in.
    /// Returns the estimate to publish, stamped (`sent_ns`) when the
    /// compute ended, and the command: the caller sends both at once, then
    /// calls [`AgentCore::after_send`]. Two clock reads per tick: inputs in
    /// (the end of each fresh estimate's link, the start of the compute)
    /// and compute end (the start of this estimate's link).
    #[inline]
    pub fn step(&mut self, world: &WorldMsg) -> (EstimateMsg, CommandMsg) {
        self.nb_buf.clear();
        self.nb_buf.extend(self.nb.iter().flatten().copied());
        // As runtime::agent: where this agent computes, for the plant's wait.
        let cpu = runtime::wait::current_cpu_tag();
        let c0 = now_ns();
        let leader = if proto::has_leader_edge(self.i) {
            self.leader.as_ref()
        } else {
            None
        };
        let (est, mut cmd) = proto::trivial_agent(self.i, world, leader, &self.nb_buf);
        let c1 = now_ns();
        cmd.step_ns = c1.saturating_sub(c0);
        cmd.cpu = cpu;
        self.pending = Some((world.tick, c0, c1));
        (EstimateMsg { sent_ns: c1, ..est }, cmd)
    }

    /// After the sends of a [`AgentCore::step`]: record its link and
    /// compute times (kept off the path from compute end to send).
    #[inline]
    pub fn after_send(&mut self) {
        let Some((k, c0, c1)) = self.pending.take() else {
            return;
        };
        for e in self.fresh.drain(..) {
            if e.tick >= self.warmup {
                let _ = self.link.record(c0.saturating_sub(e.sent_ns).max(1));
            }
        }
        if k >= self.warmup {
            let _ = self.compute.record(c1.saturating_sub(c0).max(1));
        }
        self.ticks += 1;
    }

    pub fn report(&self) -> NodeReport {
        NodeReport {
            ticks: self.ticks,
            link: HistData::of(&self.link),
            compute: HistData::of(&self.compute),
            ..Default::default()
        }
    }
}

/// True if process `pid` is alive (not a zombie).
pub fn alive(pid: u32) -> bool {
    runtime::child::pid_alive(pid)
}

/// The parent (the orchestrator) and, for agents, the plant are still there.
pub struct Watch {
    orchestrator: u32,
    plant: u32,
    last: u64,
}

impl Watch {
    pub fn new(orchestrator: u32, plant: u32) -> Self {
        Self {
            orchestrator,
            plant,
            last: now_ns(),
        }
    }
    /// Checks at most every 10 ms; Err when a peer is gone.
    pub fn check(&mut self) -> anyhow::Result<()> {
        let now = now_ns();
        if now.saturating_sub(self.last) < 10_000_000 {
            return Ok(());
        }
        self.last = now;
        // SAFETY: no preconditions.
        let ppid = unsafe { libc::getppid() } as u32;
        if ppid != self.orchestrator {
            anyhow::bail!("the orchestrator is gone");
        }
        if self.plant != 0 && !alive(self.plant) {
            anyhow::bail!("the plant is gone");
        }
        Ok(())
    }
}
