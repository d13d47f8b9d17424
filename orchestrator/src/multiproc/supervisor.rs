//! The supervisor of a multi-process run (step 4 of [`super::run`]): it
//! starts the plant and the agents, handles their reports, live requests and
//! exits, starts the agents the plant asks to restart, and shuts the run
//! down in order (the plant's stop request, then SIGTERM, then SIGKILL).

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use crossbeam_channel::{Receiver, Sender};
use ipc_types::{
    AgentExit, AgentPorts, LinkStaleness, PlantCommand, PlantDone, PlantRequest, RunIds, RunNote,
    SignalAnswer,
};
use scenario::Scenario;
use swarm::faultlog::FaultReport;
use swarm::record::RunMetrics;

use super::children::{ChildProc, Exit, Line};
use super::collect::{BridgeLine, Collected};
use super::control::{plant_reply, LiveRun, Reply};
use super::launcher::{await_bridge_ports, BridgeSlot, Launcher};
use super::{MultiOptions, MultiOutcome, ProcessUsage, StopReason};
use crate::live::{self, ControlServer};

/// Run the plant and one agent per follower until every child is reaped.
#[allow(clippy::too_many_arguments)]
pub(super) fn supervise(
    scenario: &Scenario,
    opts: &mut MultiOptions,
    run_ids: &RunIds,
    plant_exe: &Path,
    agent_exe: &Path,
    bridge_exe: Option<&Path>,
    log_dir: &Path,
    interrupted: &AtomicBool,
    n: usize,
) -> Result<MultiOutcome> {
    let started = Instant::now();
    let (tx, rx) = crossbeam_channel::unbounded::<Line>();
    let mut launcher = Launcher::new(scenario, opts, run_ids, agent_exe, log_dir, tx);
    let plant = launcher.spawn_plant(plant_exe)?;
    let mut early = launcher.await_plant_ports(&rx);
    let mut procs = vec![plant];
    let mut slot_agent = vec![None];
    let mut bridge = None;
    if let (Some(exe), Some(hosts)) = (bridge_exe, &opts.hosts) {
        procs.push(launcher.bridge(exe, hosts, procs.len())?);
        slot_agent.push(None);
        let slot = procs.len() - 1;
        let (ports, lines) = await_bridge_ports(&rx, slot);
        early.extend(lines);
        bridge = Some(BridgeSlot { slot, ports });
    }
    launcher.spawn_agents(&mut procs, &mut slot_agent, n)?;
    // Per follower; 0 for one on another host.
    let agent_pids: Vec<u32> = (0..n)
        .map(|i| {
            slot_agent
                .iter()
                .position(|s| *s == Some(i))
                .map_or(0, |slot| procs[slot].pid)
        })
        .collect();
    let control = match ControlServer::start(&opts.out_dir) {
        Ok(c) => Some(c),
        Err(e) => {
            eprintln!("warning: no live control for this run: {e:#}");
            None
        }
    };
    let mut sup = Supervisor {
        procs,
        slot_agent,
        bridge,
        rx,
        launcher,
        control,
        scenario,
        opts,
        interrupted,
        n,
        col: Collected::new(n),
        shutdown: Shutdown::default(),
        agent_exits: Vec::new(),
        undecided: Vec::new(),
        restarts: Vec::new(),
        started,
        run_ids,
        first_wiring: FirstWiring::default(),
        next_request: 1,
        awaiting: Vec::new(),
    };
    for line in early {
        if let Line::Text(slot, text) = line {
            sup.handle_line(slot, &text);
        }
    }
    sup.run();
    Ok(sup.finish(run_ids, agent_pids))
}

/// Why and since when the run stops, and how far the escalation went.
#[derive(Default)]
struct Shutdown {
    /// Why the run stops (`None`: it goes on).
    stop: Option<StopReason>,
    /// When the plant was asked to stop.
    stop_sent: Option<Instant>,
    /// When the plant process was reaped.
    plant_exited_at: Option<Instant>,
    termed: bool,
    killed: bool,
}

impl Shutdown {
    /// Escalation: the plant has ~5 s to finish its files after a stop
    /// request; agents ~3 s after the plant is gone.
    fn escalate(&mut self, procs: &[ChildProc]) {
        let since_stop = self.stop_sent.map(|t| t.elapsed());
        let since_plant = self.plant_exited_at.map(|t| t.elapsed());
        let term_due = since_stop.is_some_and(|d| d > Duration::from_secs(5))
            || since_plant.is_some_and(|d| d > Duration::from_secs(3));
        if term_due && !self.termed {
            self.termed = true;
            for p in procs {
                p.signal(libc::SIGCONT);
                p.signal(libc::SIGTERM);
            }
        }
        let kill_due = since_stop.is_some_and(|d| d > Duration::from_secs(8))
            || since_plant.is_some_and(|d| d > Duration::from_secs(5));
        if kill_due && !self.killed {
            self.killed = true;
            for p in procs {
                p.signal(libc::SIGKILL);
            }
        }
    }
}

struct Supervisor<'a> {
    /// Slot 0: the plant; then the agents, restarts appended.
    procs: Vec<ChildProc>,
    /// Which follower each slot of `procs` runs (None: the plant, the bridge).
    slot_agent: Vec<Option<usize>>,
    /// A run over several hosts: the plant host's bridge, whose other lines
    /// are the remote agents' reports.
    bridge: Option<BridgeSlot>,
    rx: Receiver<Line>,
    launcher: Launcher<'a>,
    control: Option<ControlServer>,
    scenario: &'a Scenario,
    opts: &'a mut MultiOptions,
    interrupted: &'a AtomicBool,
    n: usize,
    col: Collected,
    shutdown: Shutdown,
    agent_exits: Vec<AgentExit>,
    /// Agents that died before the plant's tick 0 was read, and when they
    /// were reaped ([`Supervisor::reap_children`]).
    undecided: Vec<(usize, Instant)>,
    /// (follower 0-based, pid, plant tick).
    restarts: Vec<(usize, u32, u64)>,
    started: Instant,
    run_ids: &'a RunIds,
    first_wiring: FirstWiring,
    /// The id of the next live request to the plant.
    next_request: u64,
    /// Live requests whose reply waits for the plant's answer.
    awaiting: Vec<Awaiting>,
}

/// A live request sent to the plant, its client waiting for the answer.
struct Awaiting {
    id: u64,
    what: String,
    reply: Sender<serde_json::Value>,
    sent: Instant,
}

/// How long a live request waits for the plant's answer (it answers at the
/// start of its next tick).
const PLANT_ANSWER_WITHIN: Duration = Duration::from_secs(5);

/// The `connections.json` written when tick 0 starts (the final one is
/// written at the end of the run).
#[derive(Default)]
struct FirstWiring {
    /// When the plant reported tick 0 started.
    ready_at: Option<Instant>,
    written: bool,
}

/// How long after tick 0 the first `connections.json` waits for agents'
/// reports still in their pipes.
const FIRST_WIRING_WAIT: Duration = Duration::from_secs(1);

/// How long the death of an agent reaped before the plant's tick-0 report
/// was read waits for that report. The plant writes it before any tick,
/// so before any scripted kill, but its reader thread may deliver it after
/// the killed agent is reaped (a fast lockstep run reaches tick 300 in
/// ~40 ms).
const UNDECIDED_WAIT: Duration = Duration::from_millis(500);

impl Supervisor<'_> {
    /// Until every child is reaped (and no restart is pending).
    fn run(&mut self) {
        loop {
            self.receive_lines();
            self.write_first_wiring();
            self.respawn_agents();
            self.serve_live_requests();
            self.forward_plant_answers();
            self.reap_children();
            let all_reaped = self.procs.iter().all(|p| p.reaped.is_some());
            if all_reaped && self.col.respawn.is_empty() {
                break;
            }
            self.check_stop_requests();
            self.shutdown.escalate(&self.procs);
        }
    }

    /// Wait up to 20 ms for a report line, then take every waiting one.
    fn receive_lines(&mut self) {
        if let Ok(Line::Text(slot, line)) = self.rx.recv_timeout(Duration::from_millis(20)) {
            self.handle_line(slot, &line);
        }
        self.drain_lines();
    }

    /// Every report line waiting.
    fn drain_lines(&mut self) {
        while let Ok(l) = self.rx.try_recv() {
            if let Line::Text(slot, line) = l {
                self.handle_line(slot, &line);
            }
        }
    }

    /// A report line of the child in `slot`. An agent's report of its
    /// publishers goes to the plant with the pid this orchestrator spawned
    /// (the plant trusts nothing an agent says of itself over iceoryx2).
    ///
    /// A remote agent's report comes from the plant host's bridge; the
    /// plant then gets the bridge's publishers for it and the bridge's pid.
    fn handle_line(&mut self, slot: usize, line: &str) {
        if self.bridge.as_ref().is_some_and(|b| b.slot == slot) {
            let hosts = self.opts.hosts.as_ref();
            let remote = |i: usize| hosts.is_some_and(|h| !h.deployment.on_plant_host(i));
            match self.col.bridge_line(line, self.n, remote) {
                BridgeLine::Ports(p) => {
                    if let Some(b) = self.bridge.as_mut() {
                        b.ports = p;
                    }
                }
                BridgeLine::Joined(i) => {
                    let ports = self
                        .bridge
                        .as_ref()
                        .and_then(|b| b.ports.iter().find(|p| p.agent == i))
                        .map(|p| p.ports);
                    match ports {
                        Some(ports) => self.joined(i, slot, ports),
                        None => self.col.errors.push(format!(
                            "follower {}: the bridge reported no publishers for it",
                            i + 1
                        )),
                    }
                }
                BridgeLine::HostLost(host) => self.host_lost(&host),
                BridgeLine::Signalled(a) => {
                    let agent = a.agent;
                    self.tell_plant(PlantCommand::Signalled(a), agent);
                }
                BridgeLine::Other => {}
            }
            return;
        }
        let agent = self.slot_agent[slot];
        let joined = self
            .col
            .handle_line(agent, line, &mut self.opts.progress, self.n);
        if let (Some(ports), Some(agent)) = (joined, agent) {
            self.joined(agent, slot, ports);
        }
        self.forward_signals();
    }

    /// The plant's requests to signal followers on other hosts go to the
    /// plant host's bridge at once (the plant may be waiting for the
    /// answer); without a bridge the plant is told so.
    fn forward_signals(&mut self) {
        for req in std::mem::take(&mut self.col.signals) {
            let sent = match &self.bridge {
                Some(b) => self.procs[b.slot].send_line(&ipc_types::to_line(&req)),
                None => false,
            };
            if !sent {
                let answer = SignalAnswer {
                    id: req.id,
                    agent: req.agent,
                    signal: req.signal,
                    done: false,
                    message: "no bridge to the follower's host".into(),
                };
                self.tell_plant(PlantCommand::Signalled(answer), req.agent);
            }
        }
    }

    /// Host `host` left the run: the plant declares its followers dead.
    fn host_lost(&mut self, host: &str) {
        let Some(h) = self.opts.hosts.as_ref() else {
            return;
        };
        let lost: Vec<usize> = (0..self.n)
            .filter(|&i| h.deployment.host_of(i) == host)
            .collect();
        for agent in lost {
            let reason = format!("host `{host}` left the run");
            self.tell_plant(PlantCommand::Lost { agent, reason }, agent);
        }
    }

    /// Tell the plant that follower `agent` joined, with the pid of the
    /// process in `slot` and the publishers it accepts for it.
    fn joined(&mut self, agent: usize, slot: usize, ports: AgentPorts) {
        let pid = self.procs[slot].pid;
        self.tell_plant(PlantCommand::Joined { agent, pid, ports }, agent);
    }

    /// A request about follower `agent` like any other: its answer is
    /// awaited by no one.
    fn tell_plant(&mut self, command: PlantCommand, agent: usize) {
        let req = PlantRequest {
            id: self.next_request,
            command,
        };
        self.next_request += 1;
        if !self.procs[0].send_line(&ipc_types::to_line(&req)) {
            self.col.errors.push(format!(
                "follower {}: cannot tell the plant {:?}",
                agent + 1,
                req.command
            ));
        }
    }

    /// Once tick 0 has started: `connections.json` with every agent's report
    /// (or what arrived within [`FIRST_WIRING_WAIT`]), for observers and
    /// users of the running run.
    fn write_first_wiring(&mut self) {
        let fw = &mut self.first_wiring;
        if fw.written || !self.col.ready {
            return;
        }
        let ready_at = *fw.ready_at.get_or_insert_with(Instant::now);
        let all = self.col.connections.iter().all(Option::is_some);
        if !all && ready_at.elapsed() < FIRST_WIRING_WAIT {
            return;
        }
        fw.written = true;
        let connections: Vec<_> = self.col.connections.iter().flatten().cloned().collect();
        if let Err(e) = super::write_connections(
            &self.opts.out_dir,
            &connections,
            &self.col.wiring,
            self.run_ids,
            &super::bridged_links(
                self.scenario,
                self.opts.hosts.as_ref(),
                self.bridge.as_ref().map_or(&[], |b| &b.ports),
            ),
        ) {
            eprintln!("warning: {e:#}");
        }
    }

    /// Restarts the plant asked for: a fresh agent process each.
    fn respawn_agents(&mut self) {
        for (i, tick) in std::mem::take(&mut self.col.respawn) {
            if self.shutdown.stop.is_some() || i >= self.n {
                continue;
            }
            let slot = self.procs.len();
            let name = format!(
                "{}-r{}",
                ipc_types::agent_node_name(i),
                self.restarts.len() + 1
            );
            match self.launcher.agent(&name, i, true, slot) {
                Ok(p) => {
                    self.restarts.push((i, p.pid, tick));
                    self.procs.push(p);
                    self.slot_agent.push(Some(i));
                }
                Err(e) => self
                    .col
                    .errors
                    .push(format!("restart of follower {}: {e:#}", i + 1)),
            }
        }
    }

    /// Live commands from other terminals.
    fn serve_live_requests(&mut self) {
        let Some(c) = &self.control else {
            return;
        };
        while let Some(p) = c.try_recv() {
            let reply = match p.request {
                Ok(req) => LiveRun {
                    sc: self.scenario,
                    mode: self.opts.mode,
                    procs: &mut self.procs,
                    slot_agent: &self.slot_agent,
                    hosts: self.opts.hosts.as_ref(),
                    col: &self.col,
                    next_id: &mut self.next_request,
                }
                .request(req),
                Err(e) => Reply::Now(live::error_reply(&format!("bad request: {e}"))),
            };
            match reply {
                Reply::Now(v) => {
                    let _ = p.reply.send(v);
                }
                Reply::Plant { id, what } => self.awaiting.push(Awaiting {
                    id,
                    what,
                    reply: p.reply,
                    sent: Instant::now(),
                }),
            }
        }
    }

    /// The plant's answers to the live requests waiting for them; a request
    /// it has not answered in [`PLANT_ANSWER_WITHIN`] is reported as such.
    fn forward_plant_answers(&mut self) {
        for (id, accepted, message) in std::mem::take(&mut self.col.answers) {
            if let Some(k) = self.awaiting.iter().position(|a| a.id == id) {
                let a = self.awaiting.swap_remove(k);
                let _ = a.reply.send(plant_reply(&a.what, accepted, &message));
            }
        }
        let ending = self.procs[0].reaped.is_some();
        self.awaiting.retain(|a| {
            let late = a.sent.elapsed() > PLANT_ANSWER_WITHIN;
            if late || ending {
                let why = if ending {
                    "the plant ended before answering".to_string()
                } else {
                    format!(
                        "the plant has not answered within {} s (it may still apply it)",
                        PLANT_ANSWER_WITHIN.as_secs()
                    )
                };
                let _ = a
                    .reply
                    .send(live::error_reply(&format!("{}: {why}", a.what)));
            }
            !(late || ending)
        });
    }

    /// Reap and classify exits. An agent that died (not exit 0) before the
    /// plant's tick 0 was read is judged once it is read, the plant is
    /// gone, or [`UNDECIDED_WAIT`] has passed: a scripted kill comes after
    /// tick 0, a death in set-up fails the run.
    fn reap_children(&mut self) {
        for slot in 0..self.procs.len() {
            let was = self.procs[slot].reaped.is_some();
            if self.procs[slot].try_reap() && !was {
                // Read everything the child wrote before judging its exit.
                self.procs[slot].join_reader();
                self.drain_lines();
                let r = self.procs[slot].reaped.map(|r| r.exit);
                let early_death = slot != 0 && !self.col.ready && r != Some(Exit::Code(0));
                if early_death && self.procs[0].reaped.is_none() {
                    self.undecided.push((slot, Instant::now()));
                } else {
                    self.judge_exit(slot);
                }
            }
        }
        let plant_gone = self.procs[0].reaped.is_some();
        let ready = self.col.ready;
        let (due, wait): (Vec<_>, Vec<_>) = std::mem::take(&mut self.undecided)
            .into_iter()
            .partition(|(_, at)| ready || plant_gone || at.elapsed() > UNDECIDED_WAIT);
        self.undecided = wait;
        for (slot, _) in due {
            self.judge_exit(slot);
        }
    }

    /// The child in `slot` was just reaped: record an agent's death, note
    /// when the plant ended, and stop the run on an exit nobody expected.
    fn judge_exit(&mut self, slot: usize) {
        let r = self.procs[slot].reaped.map(|r| r.exit);
        let p = &self.procs[slot];
        // After tick 0 an agent's death is a fault (the plant copes);
        // before it, the run cannot start.
        if let (Some(i), true) = (self.slot_agent[slot], self.col.ready) {
            // Agents exit 0 only when the plant told them to stop.
            if r != Some(Exit::Code(0)) {
                self.agent_exits.push(AgentExit {
                    agent: i,
                    pid: p.pid,
                    exit: r.map(|e| e.to_string()).unwrap_or_default(),
                    near_tick: self.col.tick,
                });
            }
        }
        let ok = self.exit_expected(slot, r);
        if slot == 0 {
            self.shutdown.plant_exited_at = Some(Instant::now());
        }
        if !ok && self.shutdown.stop.is_none() {
            // A plant gone without its final report died: its results are
            // then what this side knows (`finish`).
            self.shutdown.stop = Some(if slot == 0 && self.col.done.is_none() {
                StopReason::PlantDied(failure(p, r))
            } else {
                StopReason::ChildFailed(failure(p, r))
            });
        }
    }

    /// Whether the exit `r` of the child in `slot` belongs to a normal run.
    fn exit_expected(&self, slot: usize, r: Option<Exit>) -> bool {
        match (slot, r) {
            (0, Some(Exit::Code(0))) => self.col.done.is_some() || self.shutdown.stop.is_some(),
            (0, _) => false,
            _ if self.col.ready => true,
            (_, Some(Exit::Code(0))) => true,
            // An agent that exits because the plant is gone is a
            // consequence, not a cause.
            (_, Some(Exit::Code(3))) => self.procs[0].reaped.is_some(),
            _ => false,
        }
    }

    /// Stop requests: SIGINT/SIGTERM or the caller's flag stop the run; a
    /// stopping run asks the plant to stop, once.
    fn check_stop_requests(&mut self) {
        let ext = self
            .opts
            .stop
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Relaxed));
        let sd = &mut self.shutdown;
        if sd.stop.is_none() && (self.interrupted.load(Ordering::Relaxed) || ext) {
            sd.stop = Some(StopReason::Interrupted);
        }
        if sd.stop.is_some() && sd.stop_sent.is_none() {
            self.procs[0].request_stop();
            sd.stop_sent = Some(Instant::now());
        }
    }

    /// Every child is reaped: read the rest of their reports and put the
    /// outcome together.
    fn finish(mut self, run_ids: &RunIds, agent_pids: Vec<u32>) -> MultiOutcome {
        drop(self.control.take());
        for p in &mut self.procs {
            p.join_reader();
        }
        self.drain_lines();
        self.forward_plant_answers();
        let wall_s = self.started.elapsed().as_secs_f64();
        let processes = process_usage(&self.procs, wall_s);
        let col = self.col;
        let mut done = col.done;
        let stop = self
            .shutdown
            .stop
            .unwrap_or_else(|| stop_from_plant(done.as_ref(), &col.errors));
        let mut link_staleness: Vec<LinkStaleness> = col.links.into_iter().flatten().collect();
        link_staleness.sort_by_key(|l| (l.to, l.from));
        let events = run_events(col.notes, done.as_mut());
        let d = done.as_ref();
        // Without the plant's final report: what its last reports and
        // `trajectory.csv` say.
        let ticks_done = match d {
            Some(d) => d.ticks_done,
            None => ticks_known(col.tick, &self.opts.out_dir),
        };
        let status_missed = col.plant_status.as_ref().map_or(0, |s| s.missed_ticks);
        MultiOutcome {
            bridge_ports: self.bridge.take().map(|b| b.ports).unwrap_or_default(),
            metrics: d.map(|d| d.metrics.clone()),
            plant_pid: self.launcher.plant_pid,
            agent_pids,
            ticks_done,
            stop,
            latency_us: d.map(|d| d.latency_us).unwrap_or_default(),
            missed_ticks: d.map_or(status_missed, |d| d.missed_ticks),
            missed_per_agent: d.map(|d| d.missed_per_agent.clone()).unwrap_or_default(),
            overruns: d.map(|d| d.overruns).unwrap_or(0),
            max_lateness_us: d.map(|d| d.max_lateness_us).unwrap_or(0.0),
            placement: self.launcher.placement,
            rt_priority: self.launcher.base.rt_priority,
            link_staleness,
            connections: col.connections.into_iter().flatten().collect(),
            wiring: col.wiring,
            dead_agents: d.map_or(col.dead_agents, |d| d.dead_agents.clone()),
            agent_step_us: col.step_us,
            agent_link_us: col.link_us,
            agent_world_delay_us: col.world_delay_us,
            processes,
            setup_ms: col.setup_ms,
            loop_wall_s: d.map(|d| d.loop_wall_s).unwrap_or(0.0),
            wall_s,
            run: run_ids.clone(),
            swept_stale_runs: Vec::new(),
            leftovers: Vec::new(),
            // The error names the file (its path).
            output_errors: d.and_then(|d| d.mcap_error.clone()).into_iter().collect(),
            faults: super::intrusion::with_intrusions(
                d.map_or(col.faults, |d| d.faults.clone()),
                d.map(|d| d.intrusions.as_slice()).unwrap_or_default(),
                &col.intrusions,
                self.scenario.dt,
            ),
            events,
            rejected_commands: d.map(|d| d.rejected_commands).unwrap_or(0),
            diverged: d.and_then(|d| d.diverged.clone()),
            out_of_order_commands: d.map(|d| d.out_of_order_commands).unwrap_or(0),
            agent_exits: self.agent_exits,
            restarts: self.restarts,
            inbox: col.inbox,
            dropped_reports: d.map_or(0, |d| d.dropped_reports),
        }
    }
}

/// Ticks done by a plant that died: the newest of its last reported tick
/// and the last row of `trajectory.csv` in `out_dir`, once a row its death
/// tore is cut off (the plant is reaped: nothing writes the file any more).
fn ticks_known(reported: u64, out_dir: &Path) -> u64 {
    let csv = out_dir.join("trajectory.csv");
    match swarm::record::cut_torn_row(&csv) {
        Ok(0) => {}
        Ok(n) => eprintln!(
            "note: {}: the plant died while writing it; its torn last row ({n} bytes) was cut off",
            csv.display()
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => eprintln!(
            "warning: {}: a torn last row could not be cut off: {e}",
            csv.display()
        ),
    }
    let recorded = swarm::record::last_recorded_tick(&csv)
        .ok()
        .flatten()
        .map_or(0, |k| k + 1);
    reported.max(recorded)
}

/// Why a child's exit stopped the run: who, how, and its last log lines.
fn failure(p: &ChildProc, r: Option<Exit>) -> String {
    let tail = p.log_tail(6);
    format!(
        "{} (pid {}) {}{}",
        p.name,
        p.pid,
        r.map(|e| e.to_string()).unwrap_or_default(),
        if tail.is_empty() {
            String::new()
        } else {
            format!("; last log lines:\n{tail}")
        }
    )
}

/// Why the run ended when the supervisor did not stop it: the plant's final
/// report, or its absence.
fn stop_from_plant(
    done: Option<&PlantDone<RunMetrics, FaultReport>>,
    errors: &[String],
) -> StopReason {
    match done {
        Some(d) if d.diverged.is_some() => StopReason::Diverged,
        Some(d) if d.completed => StopReason::Completed,
        Some(d) => StopReason::ChildFailed(format!("the plant stopped early: {}", d.stop_cause)),
        None => StopReason::PlantDied(format!(
            "the plant exited without reporting{}",
            errors.first().map(|e| format!(": {e}")).unwrap_or_default()
        )),
    }
}

/// The run's log in the reference's order: by tick, the plant's lines
/// first, then each follower's.
fn run_events(
    mut notes: Vec<RunNote>,
    done: Option<&mut PlantDone<RunMetrics, FaultReport>>,
) -> Vec<String> {
    if let Some(d) = done {
        notes.append(&mut d.notes);
    }
    notes.sort_by_key(|x| (x.tick, x.order));
    notes.into_iter().map(|x| x.text).collect()
}

/// CPU use of every child over the run's `wall_s`.
fn process_usage(procs: &[ChildProc], wall_s: f64) -> Vec<ProcessUsage> {
    procs
        .iter()
        .map(|p| {
            let r = p.reaped;
            let (u, s) = r.map(|r| (r.user_s, r.sys_s)).unwrap_or((0.0, 0.0));
            ProcessUsage {
                name: p.name.clone(),
                pid: p.pid,
                user_s: u,
                sys_s: s,
                cpu_percent: if wall_s > 0.0 {
                    100.0 * (u + s) / wall_s
                } else {
                    0.0
                },
                max_rss_kb: r.map(|r| r.max_rss_kb).unwrap_or(0),
                exit: r
                    .map(|r| r.exit.to_string())
                    .unwrap_or_else(|| "unknown".into()),
            }
        })
        .collect()
}
