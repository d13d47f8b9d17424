//! One agent's tick: take in the leader, live link faults and neighbour
//! estimates, step the follower (the shared rule), publish the estimate and
//! the command; then wait for the next world.

use std::time::{Duration, Instant};

use ::control::Law;
use anyhow::{bail, Result};
use ipc_types::{
    command_flags, AgentEvent, CommandMsg, EstimateMsg, InboxCounts, LaunchConfig, LeaderMsg,
    LinkAge, PortId, RunNote, WorldMsg,
};
use scenario::Mode;
use state::{FollowerState, LeaderState, ObstacleState, V3};
use swarm::follower::Follower;

use super::ports::{newest_world, stop_received, take_link_faults, Ports, WorldSample};
use super::{exit_of, percentiles_us, port_err, Exit};
use crate::child::{EventWriter, Liveness};
use crate::wait::{self, Backoff, TickSchedule, WaitPolicy, REALTIME_WAKE_AHEAD};

/// One agent's tick loop: its ports, its follower (the shared rule) and its
/// diagnostics.
pub(super) struct TickLoop<L> {
    i: usize,
    mode: Mode,
    ports: Ports,
    live: Liveness,
    follower: Follower<L>,
    avoidance: bool,
    neighbour_stale: u64,
    obstacles: Vec<ObstacleState>,
    peers: Vec<FollowerState>,
    leader_latest: Option<LeaderMsg>,
    leader_reader: ipc_types::LeaderReader,
    /// `WorldMsg::faults_sent` when the faults queue was last read (a
    /// restarted agent reads whatever is queued at its first world).
    faults_seen: u32,
    last_tick: Option<u64>,
    schedule: TickSchedule,
    tick_len: Duration,
    estimate_errors: u64,
    last_status: Instant,
    ticks: u64,
    delay_ns: Vec<u64>,
    step_ns: Vec<u64>,
    link_ns: Vec<u64>,
}

impl<L: Law + Clone> TickLoop<L> {
    pub(super) fn new(cfg: &LaunchConfig, i: usize, law: L, ports: Ports, live: Liveness) -> Self {
        let sc = &cfg.scenario;
        let samples = sc.ticks().min(4_000_000) as usize;
        Self {
            i,
            mode: cfg.mode,
            ports,
            live,
            follower: Follower::new(sc, i, law),
            avoidance: sc.safety.follower_avoidance,
            neighbour_stale: u64::from(sc.runtime.neighbour_stale_ticks),
            obstacles: Vec::with_capacity(ipc_types::MAX_OBSTACLES),
            peers: Vec::with_capacity(sc.n_followers()),
            leader_latest: None,
            leader_reader: ipc_types::LeaderReader::default(),
            faults_seen: u32::MAX,
            last_tick: None,
            schedule: TickSchedule::new(Duration::from_secs_f64(sc.dt)),
            tick_len: Duration::from_secs_f64(sc.dt),
            estimate_errors: 0,
            last_status: Instant::now(),
            ticks: 0,
            delay_ns: Vec::with_capacity(samples),
            step_ns: Vec::with_capacity(samples),
            link_ns: Vec::with_capacity(samples.saturating_mul(2)),
        }
    }

    /// World tick k: take in the leader, live link faults and neighbour
    /// estimates, step the follower, publish its estimate, then its command.
    pub(super) fn tick(&mut self, world: &WorldMsg, events: &mut EventWriter) -> Result<()> {
        let k = world.tick;
        if self.last_tick.is_some_and(|l| k <= l) {
            bail!("world tick {k} after tick {:?}", self.last_tick);
        }
        self.last_tick = Some(k);
        crate::log::set_tick(k);
        self.ports.gate.tick.set(k);
        // One clock read for the inputs (world delay, link ends, step
        // start), one for the estimate's send stamp (step end).
        let t0 = wait::monotonic_ns();
        if self.delay_ns.len() < self.delay_ns.capacity() {
            self.delay_ns.push(t0.saturating_sub(world.published_ns));
        }
        let leader = self.read_leader(k)?;
        // Live link faults first (the plant sent them before this world;
        // the world counts them, so the queue is read only when one came).
        if world.faults_sent != self.faults_seen {
            self.faults_seen = world.faults_sent;
            take_link_faults(&self.ports, self.follower.inbox())?;
        }
        // Estimate publishers announced (a neighbour restarted) before this world.
        self.ports.take_peers(world.peers_sent)?;
        self.read_estimates(k, t0)?;
        let Some(own) = world.followers().get(self.i).map(FollowerState::from) else {
            bail!("world of tick {k} has {} followers", world.n_followers);
        };
        world.obstacle_states(&mut self.obstacles);
        if self.avoidance {
            world.follower_states(&mut self.peers);
        }
        let sent = self
            .follower
            .step(k, world.t, own, leader, &self.obstacles, &self.peers);
        if let Some(text) = sent.note.clone() {
            events.send(&AgentEvent::Note {
                agent: self.i,
                note: RunNote {
                    tick: k,
                    order: self.i + 1,
                    text,
                },
            });
        }
        // Estimate first, then the command (the plant's tick k+1 then
        // implies this estimate is delivered).
        let t1 = wait::monotonic_ns();
        let mut estimate = EstimateMsg {
            tick: sent.stamp,
            agent: self.i as u32,
            chi: sent.chi.into(),
            zeta: sent.zeta.into(),
            sent_ns: t1,
            ..EstimateMsg::default()
        };
        estimate.set_world_tick(k);
        self.ports
            .estimate
            .send_copy(estimate)
            .map_err(|e| port_err("estimate send", e))?;
        let elapsed = t1.saturating_sub(t0);
        let command = CommandMsg {
            flags: if sent.stale { command_flags::STALE } else { 0 },
            cpu: wait::current_cpu_tag(),
            step_ns: elapsed,
            sent_ns: t1,
            ..CommandMsg::carrying(sent.stamp, self.i, &sent.report)
        };
        self.ports
            .command
            .send_copy(command)
            .map_err(|e| port_err("command send", e))?;
        if self.mode == Mode::Realtime {
            // A realtime bridge on this host sleeps until something is
            // there to carry (two atomics when none waits).
            self.ports.bell.bridge().ring();
        }
        if self.step_ns.len() < self.step_ns.capacity() {
            self.step_ns.push(elapsed);
        }
        // The inbox is as the step left it: link ages of this tick.
        if k > 0 {
            self.count_link_ages(k);
        }
        self.ticks += 1;
        for intrusion in self.ports.gate.new_intrusions() {
            events.send(&AgentEvent::Intrusion {
                agent: self.i,
                intrusion,
            });
        }
        if self.ticks.is_multiple_of(32) && self.last_status.elapsed() >= Duration::from_millis(100)
        {
            self.last_status = Instant::now();
            self.send_status(k, events);
        }
        Ok(())
    }

    /// The leader of tick k (published before the world), only with a
    /// leader edge: up to tick k, no further (`ipc_types::LeaderReader`).
    fn read_leader(&mut self, k: u64) -> Result<Option<LeaderState>> {
        if self.ports.leader.is_none() {
            return Ok(None);
        }
        let latest = &mut self.leader_latest;
        let ports = &self.ports;
        self.leader_reader
            .read(k, || ports.next_leader(), |l| *latest = Some(l))?;
        Ok(self.leader_latest.as_ref().map(LeaderState::from))
    }

    /// Everything that arrived from the neighbours goes into the inbox.
    /// Only estimates sent for an older world count (one-tick delay, as in
    /// the reference), whatever tick they claim; later ones are held back.
    /// A neighbour that died (or is being cleaned up) can make a receive
    /// fail: that link is silent, not this agent's failure. Each estimate
    /// taken in ends its link at `t0` (this tick's start). An estimate
    /// from a publisher not announced for that neighbour ends that link's
    /// reading for this tick and is judged after it ([`Ports::recheck`]).
    fn read_estimates(&mut self, k: u64, t0: u64) -> Result<()> {
        let inbox = self.follower.inbox();
        let mut unannounced = Vec::new();
        let link_ns = &mut self.link_ns;
        let mut took = |e: &EstimateMsg| {
            if link_ns.len() < link_ns.capacity() {
                link_ns.push(t0.saturating_sub(e.sent_ns));
            }
        };
        for (idx, nb) in self.ports.neighbours.iter_mut().enumerate() {
            while nb.held.front().is_some_and(|e| e.answers_before(k)) {
                if let Some(e) = nb.held.pop_front() {
                    took(&e);
                    inbox.receive(nb.id, e.tick, V3::from(e.chi), V3::from(e.zeta));
                }
            }
            loop {
                match nb.sub.receive() {
                    Ok(Some(s)) => {
                        let from = PortId::of(s.origin());
                        if Some(from) != nb.accepted {
                            unannounced.push((idx, *s, from));
                            break;
                        }
                        if s.agent as usize != nb.id {
                            continue;
                        }
                        if nb.held.is_empty() && s.answers_before(k) {
                            took(&s);
                            inbox.receive(nb.id, s.tick, V3::from(s.chi), V3::from(s.zeta));
                        } else {
                            nb.held.push_back(*s);
                        }
                        // Nothing behind an estimate of world k − 1 (or later)
                        // answers before k: stop without an empty receive.
                        if s.sent_at_or_after(k.saturating_sub(1)) {
                            break;
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        self.estimate_errors += 1;
                        if self.estimate_errors.is_power_of_two() {
                            tracing::warn!("estimate/{} receive: {e:?}", nb.id);
                        }
                        break;
                    }
                }
            }
        }
        if !unannounced.is_empty() {
            self.ports.recheck(unannounced)?;
        }
        Ok(())
    }

    /// Per link: ticks with an old estimate, ticks without a usable one,
    /// the largest age.
    fn count_link_ages(&mut self, k: u64) {
        let ages = self.follower.inbox().ages(k);
        for (nb, age) in self.ports.neighbours.iter_mut().zip(ages) {
            match age {
                Some(a) if a <= self.neighbour_stale => {
                    if a > 1 {
                        nb.link.stale_ticks += 1;
                    }
                    nb.link.max_age_ticks = nb.link.max_age_ticks.max(a - 1);
                }
                Some(a) => {
                    nb.link.missing_ticks += 1;
                    nb.link.max_age_ticks = nb.link.max_age_ticks.max(a - 1);
                }
                None => nb.link.missing_ticks += 1,
            }
        }
    }

    fn send_status(&mut self, k: u64, events: &mut EventWriter) {
        let ages = self.follower.inbox().ages(k);
        let links = self
            .ports
            .neighbours
            .iter()
            .zip(ages)
            .map(|(nb, age)| LinkAge {
                from: nb.id,
                to: self.i,
                age_ticks: age,
                silent: age.is_none_or(|a| a > self.neighbour_stale),
            })
            .collect();
        // Periodic: dropped if the orchestrator is not reading.
        events.offer(&AgentEvent::Status {
            agent: self.i,
            tick: k,
            links,
        });
    }

    /// Wait for the world after tick `k` into `held`; `Some`: the run is over.
    /// Lockstep: yield-poll, then nap ([`WaitPolicy::LOCKSTEP`]). Realtime:
    /// sleep until shortly before world k+1 is due (keyed to the plant's
    /// schedule, world k+1 due at t0 + (k+1)·dt estimated from the publish
    /// stamps, not to when this agent happened to get world k), poll
    /// ([`WaitPolicy::REALTIME_AGENT`]), then sleep on the plant's tick bell,
    /// which rings after each world and the stop ([`ipc_types::bell`]).
    pub(super) fn wait_next(
        &mut self,
        held: &mut Option<WorldSample>,
        k: u64,
        published_ns: u64,
    ) -> Result<Option<Exit>> {
        let realtime = self.mode == Mode::Realtime;
        if realtime {
            self.schedule.observe(k, published_ns);
            let wake_ns = self
                .schedule
                .due_ns(k + 1)
                .map(|d| d.saturating_sub(REALTIME_WAKE_AHEAD.as_nanos() as u64));
            if let Some(w) = wake_ns {
                // Never sleep past a full tick from now (a bad stamp must
                // not make the agent miss ticks).
                let cap = wait::monotonic_ns() + self.tick_len.as_nanos() as u64;
                wait::sleep_until_monotonic_ns(w.min(cap));
            }
        }
        let (next, policy) = if realtime {
            (None, WaitPolicy::REALTIME_AGENT)
        } else {
            // Lockstep: world k+1 needs this command first, so a poll now
            // finds nothing; hand the core to a peer before the first poll
            // (returns at once when no other process wants this core).
            wait::yield_now();
            (Some(k + 1), WaitPolicy::LOCKSTEP)
        };
        let mut backoff = Backoff::new(policy);
        loop {
            // Read before the poll: a ring after it moves the word, and the
            // sleep below then returns at once.
            let seen = self.ports.bell.tick().current();
            if newest_world(&self.ports, held, next)? {
                return Ok(None);
            }
            if backoff.polls() % 16 == 15 && stop_received(&self.ports)? {
                return Ok(Some(Exit::Clean));
            }
            if let Err(c) = self.live.check() {
                // The plant's stop may be waiting: a clean end, not a loss.
                if stop_received(&self.ports)? {
                    return Ok(Some(Exit::Clean));
                }
                return Ok(Some(exit_of(c)));
            }
            let bell = &self.ports.bell;
            backoff.idle(|nap| bell.tick().wait(seen, nap));
        }
    }

    /// The agent's final report.
    pub(super) fn done(&mut self, events: &mut EventWriter) {
        events.log_skipped("status");
        let st = self.follower.inbox().stats();
        events.send(&AgentEvent::Done {
            agent: self.i,
            ticks: self.ticks,
            links: self.ports.neighbours.iter().map(|n| n.link).collect(),
            step_us: percentiles_us(std::mem::take(&mut self.step_ns)),
            world_delay_us: percentiles_us(std::mem::take(&mut self.delay_ns)),
            link_us: percentiles_us(std::mem::take(&mut self.link_ns)),
            inbox: InboxCounts {
                received: st.received,
                dropped_by_fault: st.dropped_by_fault,
                delayed_by_fault: st.delayed_by_fault,
                rejected: st.rejected,
            },
            intrusions: self.ports.gate.intrusions(),
        });
    }
}
