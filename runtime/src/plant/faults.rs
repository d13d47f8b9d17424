//! Faults at the plant: the schedule and reports, and the tick-start
//! actions on agents (kills, stalls, deaths, restarts, live commands).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use anyhow::Result;
use iceoryx2::prelude::*;
use ipc_types::{
    link_kind, DeadAgent, LinkFaultMsg, PlantCommand, PlantRequest, RemoteSignal, RunNote,
    SignalRequest,
};
use scenario::{Corruption, FaultKind};
use swarm::faultlog::FaultLog;
use swarm::schedule::{Action, Schedule};

use super::{Event, Rt, TickTrack};
use crate::child::{self, StopCause};
use crate::wait::{self, Backoff, WaitPolicy};

/// The plant's fault machinery: the schedule, the per-fault reports and
/// the run-log lines. Track i is fault i of the schedule and report i of the
/// log.
pub(super) struct Faults {
    schedule: Schedule,
    pub(super) log: FaultLog,
    /// Per track: wall-clock onset (for `detection_ms`).
    onset: Vec<Option<Instant>>,
    pub(super) notes: Vec<RunNote>,
    /// Lockstep: agents to SIGCONT right after the next world is published.
    resume_after_publish: Vec<usize>,
    /// When (CLOCK_MONOTONIC ns) stalled agents' processes were last looked at.
    stalled_checked_ns: u64,
    /// The number of the next [`SignalRequest`] to another host.
    next_signal: u64,
}

/// How long the plant waits for a signal to take effect (a killed process
/// gone, a stalled one stopped), on this host or on another.
const SIGNAL_CONFIRM: Duration = Duration::from_secs(2);

/// How often the processes of stalled agents are looked at.
const STALLED_CHECK_NS: u64 = 10_000_000;

impl Faults {
    pub(super) fn new(sc: &scenario::Scenario) -> Self {
        let log = FaultLog::new(sc);
        Self {
            onset: vec![None; log.len()],
            schedule: Schedule::new(sc),
            log,
            notes: Vec::new(),
            resume_after_publish: Vec::new(),
            stalled_checked_ns: 0,
            next_signal: 0,
        }
    }

    pub(super) fn note(&mut self, k: u64, text: String) {
        tracing::info!("{text}");
        self.notes.push(RunNote {
            tick: k,
            order: 0,
            text,
        });
    }

    /// A live fault from tick `k` (already validated).
    fn add_live(&mut self, kind: FaultKind, k: u64, end: Option<u64>, onset: Instant) -> usize {
        self.log.add(&kind, "live", k, end);
        self.onset.push(Some(onset));
        self.schedule.add(kind, k, end)
    }

    fn set_detection(&mut self, track: usize, since: Instant) {
        self.log
            .set_detection_ms_of(track, since.elapsed().as_secs_f64() * 1e3);
    }

    /// After `FaultLog::observe` of tick `k`: wall-clock latency of the faults
    /// first seen at this tick.
    pub(super) fn detections(&mut self, k: u64) {
        for idx in 0..self.log.len() {
            let seen_now = self
                .log
                .report(idx)
                .is_some_and(|r| r.detected_tick == Some(k) && r.detection_ms.is_none());
            if seen_now {
                if let Some(Some(t)) = self.onset.get(idx).copied() {
                    self.set_detection(idx, t);
                }
            }
        }
    }
}

/// Wait (bounded) until `cond` holds; true if it did.
fn wait_for(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let mut b = Backoff::new(WaitPolicy::SETUP);
    loop {
        if cond() {
            return true;
        }
        if b.elapsed() > limit {
            return false;
        }
        b.idle_sleep();
    }
}

impl Rt<'_> {
    /// Send `sig` to agent `i`'s process, wherever it runs: on this host
    /// to the pid the orchestrator spawned, on another through the bridges
    /// to the daemon that started it ([`ipc_types::PlantEvent::Signal`]).
    /// With `confirm`, wait (bounded) until it has taken effect
    /// ([`child::took_effect`]). True if sent (and, with `confirm`, done).
    pub(super) fn signal_agent(&mut self, i: usize, sig: RemoteSignal, confirm: bool) -> bool {
        let a = &self.agents[i];
        if !a.remote {
            let pid = a.pid;
            let sent = child::send_signal(pid, sig.number());
            return sent && (!confirm || wait_for(SIGNAL_CONFIRM, || child::took_effect(pid, sig)));
        }
        let id = self.faults.next_signal;
        self.faults.next_signal += 1;
        let req = SignalRequest {
            id,
            agent: i,
            signal: sig,
        };
        self.events.send(&Event::Signal(req));
        if !confirm {
            return true;
        }
        let mut answer = None;
        let (events, early) = (&mut *self.events, &mut self.early_lines);
        wait_for(SIGNAL_CONFIRM, || {
            events.pump();
            for line in child::take_commands() {
                match ipc_types::from_line::<PlantRequest>(&line) {
                    Ok(PlantRequest {
                        command: PlantCommand::Signalled(s),
                        ..
                    }) if s.id == id => answer = Some(s),
                    _ => early.push(line),
                }
            }
            answer.is_some()
        });
        match answer {
            Some(s) if s.done => true,
            Some(s) => {
                tracing::warn!("follower {}: {sig:?} on its host: {}", i + 1, s.message);
                false
            }
            None => {
                tracing::warn!(
                    "follower {}: its host did not confirm {sig:?} within {} s",
                    i + 1,
                    SIGNAL_CONFIRM.as_secs()
                );
                false
            }
        }
    }

    /// Declare agent `i` dead at tick `k` (no waiting, failsafe from now on).
    /// `live`: not scripted — a live `kill` fault is added to the report with
    /// its detection latency (from the orchestrator's SIGKILL of this very
    /// process when it sent one, else from the agent's last command).
    pub(super) fn declare_dead(
        &mut self,
        i: usize,
        k: u64,
        reason: String,
        live: bool,
        tracks: &mut VecDeque<TickTrack>,
    ) {
        if self.agents[i].dead {
            return;
        }
        let a = &mut self.agents[i];
        a.dead = true;
        a.stalled = false;
        a.tick_msg = None;
        let last_seen = a.last_seen;
        let killed_at = a
            .kill_notice
            .filter(|&(pid, _)| pid == a.pid)
            .map(|(_, at_ns)| at_ns);
        let d = DeadAgent {
            agent: i,
            tick: k,
            reason: reason.clone(),
        };
        self.events.send(&Event::AgentDead(d.clone()));
        self.stats.dead.push(d);
        if live {
            let track = self
                .faults
                .add_live(FaultKind::Kill { agent: i }, k, None, last_seen);
            let ms = match killed_at {
                Some(at_ns) => wait::monotonic_ns().saturating_sub(at_ns) as f64 / 1e6,
                None => last_seen.elapsed().as_secs_f64() * 1e3,
            };
            self.faults.log.set_detection_ms_of(track, ms);
            let t = self.t_of(k);
            self.faults
                .note(k, format!("t={t:.3} follower {}: lost ({reason})", i + 1));
        } else {
            tracing::info!("agent {i} declared dead at tick {k}: {reason}");
        }
        for tr in tracks.iter_mut() {
            if !tr.got[i] {
                tr.got[i] = true;
                tr.remaining = tr.remaining.saturating_sub(1);
            }
        }
    }

    /// Ask for agent `i` to be started again at tick `k`.
    fn begin_restart(&mut self, i: usize, k: u64) {
        let a = &self.agents[i];
        if !a.dead || a.restarting.is_some() {
            return;
        }
        if a.remote {
            let t = self.t_of(k);
            self.faults.note(
                k,
                format!(
                    "t={t:.3} follower {}: not restarted (it runs on another host); stays dead",
                    i + 1
                ),
            );
            return;
        }
        let old = a.pid;
        // The old process must be gone for its node to count as dead: the
        // restarted agent removes it (`ipc_types::RunIds::iox_config_replacing`).
        wait_for(Duration::from_secs(2), || !child::pid_alive(old));
        tracing::info!("restart of agent {i} at tick {k}");
        self.agents[i].restarting = Some((Instant::now(), old));
        self.agents[i].joined = None;
        self.events.send(&Event::Respawn { agent: i, tick: k });
    }

    /// Readiness of restarting agents (announced by the orchestrator,
    /// command publisher connected); the ones ready join at tick `k`, and
    /// every agent hears of their new estimate publishers before world `k`.
    fn poll_restarts(&mut self, k: u64) {
        let mut any = false;
        for i in 0..self.agents.len() {
            if self.agents[i].restarting.is_none() {
                continue;
            }
            let Some((pid, ports)) = self.agents[i].joined else {
                continue;
            };
            if self.ports.command_svcs[i]
                .dynamic_config()
                .number_of_publishers()
                == 0
            {
                continue;
            }
            let _ = self.ports.commands[i].has_samples();
            let a = &mut self.agents[i];
            a.pid = pid;
            a.ports = ports;
            a.joined = None;
            a.dead = false;
            a.stalled = false;
            a.restarting = None;
            a.latest = None;
            a.tick_msg = None;
            a.last_seen = Instant::now();
            let t = self.t_of(k);
            self.faults
                .note(k, format!("t={t:.3} follower {}: restarted", i + 1));
            any = true;
        }
        if any {
            self.ports.announce_peers(&self.agents);
        }
    }

    /// Lockstep: wait until every restarting agent is ready (bounded; one
    /// that does not come up stays dead).
    fn wait_restarts(
        &mut self,
        k: u64,
        tracks: &mut VecDeque<TickTrack>,
    ) -> Result<Option<StopCause>> {
        let limit = Duration::from_secs(30);
        let mut b = Backoff::new(WaitPolicy::SETUP);
        loop {
            self.take_live_commands(k, tracks);
            self.poll_restarts(k);
            let pending: Vec<usize> = (0..self.agents.len())
                .filter(|&i| self.agents[i].restarting.is_some())
                .collect();
            if pending.is_empty() {
                return Ok(None);
            }
            if let Err(c) = self.live.check() {
                return Ok(Some(c));
            }
            // The restart request itself may still wait for the pipe.
            self.events.pump();
            for &i in &pending {
                let since = self.agents[i].restarting.map(|r| r.0);
                if since.is_some_and(|t| t.elapsed() > limit) {
                    self.agents[i].restarting = None;
                    let t = self.t_of(k);
                    self.faults.note(
                        k,
                        format!(
                            "t={t:.3} follower {}: restart failed (not ready after {} s); stays dead",
                            i + 1,
                            limit.as_secs()
                        ),
                    );
                }
            }
            b.idle_sleep();
        }
    }

    /// Validate a live fault against the scenario.
    fn check_live(&self, kind: &FaultKind) -> Result<(), String> {
        let sc = &self.cfg.scenario;
        let n = sc.n_followers();
        match kind {
            FaultKind::Kill { agent }
            | FaultKind::Stall { agent }
            | FaultKind::Corrupt { agent, .. } => {
                if *agent >= n {
                    return Err(format!("no follower {}", agent + 1));
                }
                if self.agents[*agent].dead {
                    return Err(format!("follower {} is dead (restart it first)", agent + 1));
                }
            }
            FaultKind::Delay { links, .. }
            | FaultKind::Drop { links, .. }
            | FaultKind::Partition { links } => {
                for &(a, b) in links {
                    if a >= n || b >= n || !sc.graph.neighbours(b).contains(&a) {
                        return Err(format!("{} → {} is not a link of the graph", a + 1, b + 1));
                    }
                }
            }
        }
        Ok(())
    }

    /// Live requests from the orchestrator, applied from tick `k`; each is
    /// answered ([`ipc_types::PlantEvent::Answer`]).
    fn take_live_commands(&mut self, k: u64, tracks: &mut VecDeque<TickTrack>) {
        let mut lines = std::mem::take(&mut self.early_lines);
        lines.extend(child::take_commands());
        for line in lines {
            match ipc_types::from_line::<PlantRequest>(&line) {
                Ok(req) => self.answer(req, k, tracks),
                Err(e) => tracing::warn!("unreadable request {line:?}: {e}"),
            }
        }
    }

    /// While a lockstep tick waits for commands: a host's loss
    /// ([`PlantCommand::Lost`]) is applied at once, so that the plant stops
    /// waiting for that host's followers (and they die of the loss, not of
    /// the timeout); every other request keeps its place for the next tick.
    pub(super) fn take_lost(&mut self, k: u64, tracks: &mut VecDeque<TickTrack>) {
        for line in child::take_commands() {
            match ipc_types::from_line::<PlantRequest>(&line) {
                Ok(req) if matches!(req.command, PlantCommand::Lost { .. }) => {
                    self.answer(req, k, tracks);
                }
                _ => self.early_lines.push(line),
            }
        }
    }

    /// Carry out one live request at tick `k` and answer it.
    fn answer(&mut self, req: PlantRequest, k: u64, tracks: &mut VecDeque<TickTrack>) {
        let result = self.live_command(req.command, k, tracks);
        if let Err(e) = &result {
            tracing::warn!("live request {} refused: {e}", req.id);
        }
        let (accepted, message) = match result {
            Ok(m) => (true, m),
            Err(m) => (false, m),
        };
        self.events.send(&Event::Answer {
            id: req.id,
            accepted,
            message,
        });
    }

    /// One live command at tick `k`: what was done, or why it was refused.
    fn live_command(
        &mut self,
        cmd: PlantCommand,
        k: u64,
        tracks: &mut VecDeque<TickTrack>,
    ) -> Result<String, String> {
        match cmd {
            PlantCommand::Fault {
                kind,
                duration_ticks,
            } => {
                self.check_live(&kind)?;
                let end = duration_ticks.map(|d| k.saturating_add(d.max(1)));
                let track = self.faults.add_live(kind.clone(), k, end, Instant::now());
                self.publish_link_fault(&kind, k, end, track);
                Ok(match end {
                    Some(e) => format!("from tick {k} to tick {e}"),
                    None => format!("from tick {k} to the end of the run"),
                })
            }
            PlantCommand::Restart { agent } => self.live_restart(agent, k, tracks),
            PlantCommand::Killed { agent, pid, at_ns } => {
                let a = self
                    .agents
                    .get_mut(agent)
                    .ok_or_else(|| format!("no follower {}", agent + 1))?;
                a.kill_notice = Some((pid, at_ns));
                Ok(format!("kill of pid {pid} noted"))
            }
            PlantCommand::Lost { agent, reason } => {
                if agent >= self.agents.len() {
                    return Err(format!("no follower {}", agent + 1));
                }
                self.declare_dead(agent, k, reason.clone(), true, tracks);
                Ok(format!("follower {} dead: {reason}", agent + 1))
            }
            PlantCommand::Signalled(s) => Ok(format!(
                "follower {}: a late answer to signal request {} ({:?}): ignored",
                s.agent + 1,
                s.id,
                s.signal
            )),
            PlantCommand::Joined { agent, pid, ports } => match self.agents.get_mut(agent) {
                Some(a) if a.restarting.is_some() => {
                    a.joined = Some((pid, ports));
                    Ok(format!("follower {} joined (pid {pid})", agent + 1))
                }
                _ => Err(format!(
                    "follower {} joined while not restarting: ignored",
                    agent + 1
                )),
            },
        }
    }

    /// A live restart of follower `i` at tick `k`: a dead agent (or one
    /// whose process is gone, not yet noticed, e.g. under a stall) starts
    /// again; a live one is refused.
    fn live_restart(
        &mut self,
        i: usize,
        k: u64,
        tracks: &mut VecDeque<TickTrack>,
    ) -> Result<String, String> {
        let a = self
            .agents
            .get(i)
            .ok_or_else(|| format!("no follower {}", i + 1))?;
        if a.restarting.is_some() {
            return Err(format!("follower {} is being restarted already", i + 1));
        }
        if a.remote {
            return Err(format!(
                "follower {} runs on another host: restarts there are not supported yet",
                i + 1
            ));
        }
        if !a.dead {
            if child::pid_alive(a.pid) {
                let how = if a.stalled { "stalled" } else { "running" };
                return Err(format!(
                    "follower {} is not dead: its process (pid {}) is {how}",
                    i + 1,
                    a.pid
                ));
            }
            self.declare_dead(i, k, "process gone".into(), true, tracks);
        }
        self.faults.log.end_latest("kill", i, k);
        self.begin_restart(i, k);
        Ok(format!(
            "restart from tick {k}: the dead node is removed, a fresh process is asked for"
        ))
    }

    /// Stalled agents whose process is gone are dead (looked at every
    /// [`STALLED_CHECK_NS`]; they send nothing, so nothing else notices).
    fn check_stalled(&mut self, k: u64, tracks: &mut VecDeque<TickTrack>) {
        if !self.agents.iter().any(|a| a.stalled && !a.dead) {
            return;
        }
        let now = wait::monotonic_ns();
        if now.saturating_sub(self.faults.stalled_checked_ns) < STALLED_CHECK_NS {
            return;
        }
        self.faults.stalled_checked_ns = now;
        for i in 0..self.agents.len() {
            let a = &self.agents[i];
            if a.stalled && !a.dead && !child::pid_alive(a.pid) {
                self.declare_dead(i, k, "process gone (under a stall)".into(), true, tracks);
            }
        }
    }

    /// A live link fault goes to the agents (before world `k`).
    fn publish_link_fault(&self, kind: &FaultKind, k: u64, end: Option<u64>, track: usize) {
        let (links, code, delay, p, seed) = match kind {
            FaultKind::Delay { links, ticks } => (links, link_kind::DELAY, *ticks as u64, 0.0, 0),
            FaultKind::Drop {
                links,
                probability,
                seed,
            } => (links, link_kind::DROP, 0, *probability, *seed),
            FaultKind::Partition { links } => (links, link_kind::PARTITION, 0, 0.0, 0),
            _ => return,
        };
        for &(from, to) in links {
            let m = LinkFaultMsg {
                kind: code,
                _reserved: track as u32,
                from: from as u32,
                to: to as u32,
                start_tick: k,
                end_tick: end.unwrap_or(u64::MAX),
                delay_ticks: delay,
                probability: p,
                seed,
            };
            match self.ports.faults.send_copy(m) {
                Ok(_) => {
                    let sent = &self.ports.faults_sent;
                    sent.set(sent.get().wrapping_add(1));
                }
                Err(e) => tracing::warn!("live link fault not sent: {e:?}"),
            }
        }
    }

    /// Everything that happens at the start of tick `k`, before world `k`:
    /// live commands, then scripted/live faults that start or end at `k`
    /// (in the reference's order: per fault, its start then its end).
    pub(super) fn begin_tick(
        &mut self,
        k: u64,
        tracks: &mut VecDeque<TickTrack>,
    ) -> Result<Option<StopCause>> {
        crate::log::set_tick(k);
        self.take_live_commands(k, tracks);
        self.check_stalled(k, tracks);
        let lockstep = self.lockstep();
        let t = self.t_of(k);
        let mut restarted = false;
        let transitions: Vec<_> = self.faults.schedule.at(k).collect();
        for tr in transitions {
            let track = tr.track;
            let onset = Instant::now();
            if tr.action.is_start() && self.faults.onset[track].is_none() {
                self.faults.onset[track] = Some(onset);
            }
            match tr.action {
                Action::Kill(agent) if !self.agents[agent].dead => {
                    // Lockstep: it must not see world k; wait until it is gone.
                    self.signal_agent(agent, RemoteSignal::Kill, lockstep);
                    self.faults.set_detection(track, onset);
                    self.faults
                        .note(k, format!("t={t:.3} follower {}: killed", agent + 1));
                    self.declare_dead(agent, k, "killed (fault)".into(), false, tracks);
                }
                Action::Stall(agent) if !self.agents[agent].dead => {
                    self.signal_agent(agent, RemoteSignal::Stop, lockstep);
                    self.faults.set_detection(track, onset);
                    self.agents[agent].stalled = true;
                }
                Action::Corrupt(agent, Corruption::OutOfOrder) if lockstep => {
                    self.agents[agent].ooo = true
                }
                Action::Restart(agent) => {
                    self.begin_restart(agent, k);
                    restarted = true;
                }
                Action::Resume(agent) => {
                    let a = &mut self.agents[agent];
                    if a.stalled {
                        a.stalled = false;
                        a.last_seen = Instant::now();
                        if lockstep {
                            self.faults.resume_after_publish.push(agent);
                        } else {
                            self.signal_agent(agent, RemoteSignal::Cont, false);
                        }
                    }
                }
                Action::Uncorrupt(agent, Corruption::OutOfOrder) => {
                    let a = &mut self.agents[agent];
                    a.ooo = false;
                    a.tick_msg = None;
                }
                _ => {}
            }
        }
        if lockstep {
            if restarted || self.agents.iter().any(|a| a.restarting.is_some()) {
                return self.wait_restarts(k, tracks);
            }
        } else {
            self.poll_restarts(k);
        }
        Ok(None)
    }

    /// Right after world `k` is published (lockstep): resume stalled agents,
    /// whose newest world is now `k`.
    pub(super) fn after_publish(&mut self) {
        for i in std::mem::take(&mut self.faults.resume_after_publish) {
            self.signal_agent(i, RemoteSignal::Cont, false);
        }
    }
}
