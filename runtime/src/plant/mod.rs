//! The plant process: the tick master of a multi-process run.
//!
//! Started by `orchestrator up` with a [`ipc_types::LaunchConfig`] on stdin.
//! Each tick k it publishes the leader state (`<run>/leader`, read only by
//! followers with a_i0 = 1) and the world (`<run>/world`), collects one
//! command per live agent (`<run>/command/<i>`), records tick k with the same
//! `swarm::record::Recorder` as the in-process reference, and integrates (3)
//! to tick k+1 with the commands held constant.
//!
//! - lockstep: waits for every live agent's tick-k command (bounded
//!   `sched_yield` polling, then short naps), so the run is deterministic;
//! - realtime: ticks on the wall clock at dt; at each deadline it uses the
//!   newest command each agent has sent (zero-order hold) and counts the
//!   commands that were late as missed deadlines.
//!
//! Who is heard: the plant reports its publisher ids first
//! ([`ipc_types::PlantEvent::Ports`]); an agent is ready when the
//! orchestrator announces it on stdin ([`ipc_types::PlantCommand::Joined`]:
//! the pid it spawned, the publishers the agent reported on its own
//! stdout). A command from any other publisher is dropped and reported as
//! an intrusion ([`ipc_types::trust`]); the plant then announces every
//! follower's estimate publisher on `<run>/peers` before world 0 (and again
//! before the first world of a restarted agent).
//!
//! What each UAV gets is decided by `swarm::failsafe::Applied` (the agent's
//! command of this tick when valid, else hold the last valid command for
//! `runtime.agent_timeout_ticks`, then brake to hover), the rule the
//! in-process reference calls too. The plant never blocks forever on an agent:
//! - an agent whose process is gone (a scripted kill, `kill -9` by a user,
//!   `orchestrator kill`, a crash) is declared dead (trajectory status
//!   `dead`) within ~10 ms of wall time; lockstep also gives up on an agent
//!   that sends nothing for max(agent_timeout_ticks ms, 1 s): it is fenced
//!   (SIGKILL, so it cannot come back with stale state) and declared dead;
//!   realtime treats a silent live agent with the failsafe only;
//! - every death that was not scripted is a live `kill` fault in the fault
//!   report, with its detection latency: wall clock from the orchestrator's
//!   SIGKILL for `orchestrator kill` ([`ipc_types::PlantCommand::Killed`]),
//!   else from the agent's last command, to the declaration; a stalled
//!   agent's process is looked at too (every 10 ms), so a death during a
//!   stall is found during the stall.
//!
//! Scripted faults (the scenario's `[[faults]]`) and live ones (lines on
//! stdin, [`ipc_types::PlantRequest`], sent by the orchestrator for
//! `orchestrator stall|delay|... RUN`, each answered with a
//! [`ipc_types::PlantEvent::Answer`]: applied from which tick, or refused
//! and why) act at the start of a tick k, before
//! world k is published, in the order of `swarm::schedule::Schedule`, so a
//! lockstep run is reproducible and equal to the in-process reference:
//! - `kill`: SIGKILL of the agent's pid (as the orchestrator spawned it); the plant waits (bounded) until the
//!   process is gone, then treats it as dead from tick k. At the end of a
//!   kill with a duration (restart) it asks the orchestrator for a fresh
//!   process ([`ipc_types::PlantEvent::Respawn`]; it removes the dead
//!   node's iceoryx2 ports as it starts, `ipc_types::RunIds::iox_config_replacing`)
//!   and (lockstep) waits for its readiness before publishing world k;
//! - `stall`: SIGSTOP (lockstep waits until the process is stopped), no
//!   waiting for it during the stall; at the end, SIGCONT right after world
//!   k is published, so the resumed agent's newest world is k;
//! - `corrupt`: the agent corrupts its own output; with `out_of_order` the
//!   plant takes whatever single message the agent sends for the tick (its
//!   stamp is wrong on purpose), records its diagnostics and applies the
//!   failsafe; invalid commands (non-finite, outside U) are rejected by the
//!   failsafe and counted;
//! - link faults: scripted ones act in the agents' inboxes; live ones are
//!   published on `<run>/faults` before world k.
//!
//! A non-finite state in the world of tick k (`swarm::diverge`) ends the
//! run before world k is published: the tick is recorded with status
//! `diverged`, and [`ipc_types::PlantDone`] says who diverged (`diverged`,
//! stop cause `diverged`).
//!
//! `swarm::faultlog::FaultLog` observes every tick; its reports travel back
//! in [`ipc_types::PlantDone`] (`summary.json` → `faults`).
//!
//! Reports to the orchestrator are JSON lines on stdout
//! ([`ipc_types::PlantEvent`]), written without ever blocking the tick loop
//! (`crate::outbox`: periodic progress and status reports are dropped
//! while the orchestrator does not read, the others wait for the pipe);
//! diagnostics go to stderr.

mod faults;
mod loops;
mod ports;
mod sink;

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use dynamics::Plant;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use ipc_types::{
    control, AgentPorts, CommandMsg, ControlMsg, DeadAgent, Intrusions, LaunchConfig, Percentiles,
    PlantCommand, PlantDone, PlantEvent, PlantRequest, RemoteSignal, Role, ServiceNames,
    MAX_FOLLOWERS, MAX_OBSTACLES, PLANT_NODE,
};
use scenario::Mode;
use swarm::failsafe::Applied;
use swarm::faultlog::FaultReport;
use swarm::record::{Recorder, RunMetrics};

use crate::child::{self, EventWriter, Liveness, StopCause};
use crate::wait::{Backoff, WaitPolicy};
use faults::Faults;
use ports::{open_ports, port_err, wiring, Ports};
use sink::RecordSink;

type Event = PlantEvent<RunMetrics, FaultReport>;

/// The plant process. Exit status: 0 done (completed or stopped), 1 error,
/// 2 no launch configuration.
pub fn main() -> ExitCode {
    let (cfg, mut events) = match child::start() {
        Ok(x) => x,
        Err(e) => {
            tracing::error!("cannot start: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&cfg, &mut events) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let message = format!("{e:#}");
            tracing::error!("{message}");
            events.send(&Event::Error { message });
            ExitCode::from(1)
        }
    }
}

/// Commands outstanding for one published tick.
struct TickTrack {
    tick: u64,
    /// `WorldMsg::published_ns` of this tick (CLOCK_MONOTONIC ns).
    published_ns: u64,
    got: Vec<bool>,
    remaining: usize,
}

/// Per-agent liveness as the plant sees it.
struct AgentState {
    /// The pid the orchestrator spawned ([`PlantCommand::Joined`]).
    pid: u32,
    /// On another host ([`LaunchConfig::bridge`]): `pid` is the bridge that
    /// stands for it here, which is never signalled (it carries the other
    /// remote agents too); signals go to that host ([`Rt::signal_agent`]).
    remote: bool,
    /// Its publishers: commands from any other are dropped.
    ports: AgentPorts,
    /// A restarted process has joined: (pid, publishers), taken at the next tick.
    joined: Option<(u32, AgentPorts)>,
    /// Process gone (or given up on); the failsafe flies its UAV.
    dead: bool,
    /// Under a stall (SIGSTOP): not waited for.
    stalled: bool,
    /// Lockstep under a scripted `out_of_order` corruption: wait for one
    /// message per tick, whatever its stamp.
    ooo: bool,
    /// A restart is under way: (requested at, pid of the dead process).
    restarting: Option<(Instant, u32)>,
    /// Newest command received (any tick).
    latest: Option<CommandMsg>,
    /// `ooo`: the message received for the current tick.
    tick_msg: Option<CommandMsg>,
    /// When (wall) the newest message arrived.
    last_seen: Instant,
    /// [`CommandMsg::cpu`] of the newest message: where it computes.
    cpu: u32,
    /// The orchestrator's SIGKILL of this agent: (pid, CLOCK_MONOTONIC ns),
    /// the onset its loss is measured from.
    kill_notice: Option<(u32, u64)>,
}

impl AgentState {
    /// The plant waits for (lockstep) / expects (realtime) a command of this agent.
    fn expected(&self) -> bool {
        !self.dead && !self.stalled
    }
}

struct Stats {
    latency_ns: Histogram<u64>,
    missed_ticks: u64,
    missed_per_agent: Vec<u64>,
    overruns: u64,
    max_lateness: Duration,
    dead: Vec<DeadAgent>,
    out_of_order: u64,
    /// Commands dropped because of their sender.
    intrusions: Intrusions,
}

fn percentiles_us(h: &Histogram<u64>) -> Percentiles {
    if h.is_empty() {
        return Percentiles::default();
    }
    let us = |ns: u64| ns as f64 / 1000.0;
    Percentiles {
        count: h.len(),
        mean: h.mean() / 1000.0,
        p50: us(h.value_at_quantile(0.5)),
        p90: us(h.value_at_quantile(0.9)),
        p99: us(h.value_at_quantile(0.99)),
        p999: us(h.value_at_quantile(0.999)),
        max: us(h.max()),
    }
}

/// Everything the tick loops share.
struct Rt<'a> {
    cfg: &'a LaunchConfig,
    ports: &'a Ports,
    agents: Vec<AgentState>,
    stats: Stats,
    faults: Faults,
    events: &'a mut EventWriter,
    live: Liveness,
    last_status: Instant,
    /// When the fault reports were last sent ([`PlantEvent::Faults`]).
    last_faults: Instant,
    /// The run ended because a state diverged.
    diverged: Option<state::Divergence>,
    /// Lines from the orchestrator that arrived during set-up (live
    /// faults), applied at tick 0.
    early_lines: Vec<String>,
}

fn run(cfg: &LaunchConfig, events: &mut EventWriter) -> Result<()> {
    check_launch(cfg)?;
    let sc = &cfg.scenario;
    let n = sc.n_followers();
    let mode = cfg.mode;
    let setup_started = Instant::now();

    let iox = cfg.run.iox_config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(PLANT_NODE).map_err(|e| port_err("node name", e))?)
        .config(&iox)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| port_err("node", e))?;
    let names = ServiceNames::for_scenario(&cfg.run.run_id, sc);
    let ports = open_ports(&node, &names, n, mode, &cfg.run.iox_root)?;
    events.send(&Event::Ports(ports.ids()));

    let (mut plant, mut recorder) = open_outputs(cfg)?;
    let mut live = Liveness::new(cfg);
    let setup = wait_for_agents(&ports, sc, &mut live)?;

    let mut rt = Rt {
        cfg,
        ports: &ports,
        agents: new_agents(&setup.joined, cfg),
        stats: Stats::new(n)?,
        faults: Faults::new(sc),
        events,
        live,
        last_status: Instant::now(),
        last_faults: Instant::now(),
        diverged: None,
        early_lines: setup.other_lines,
    };
    rt.ports.connect_all();
    rt.ports.announce_peers(&rt.agents);

    let mut stop_cause = setup.stop;
    let mut ticks_done = 0u64;
    let mut rejected = 0u64;
    let mut loop_started = Instant::now();
    if stop_cause.is_none() {
        rt.events.send(&Event::Ready {
            wiring: wiring(&iox),
            setup_ms: setup_started.elapsed().as_secs_f64() * 1e3,
        });
        child::enter_tick_loop(cfg);
        loop_started = Instant::now();
        let r = match mode {
            Mode::Lockstep => loops::lockstep(&mut rt, &mut plant, &mut recorder)?,
            Mode::Realtime => loops::realtime(&mut rt, &mut plant, &mut recorder)?,
        };
        ticks_done = r.0;
        stop_cause = r.1;
        rejected = r.2;
    }
    let loop_wall_s = loop_started.elapsed().as_secs_f64();

    shut_down(rt, recorder, ticks_done, stop_cause, rejected, loop_wall_s)?;
    drop(ports);
    drop(node);
    Ok(())
}

/// The launch configuration is the plant's and the scenario fits the
/// runtime's fixed-capacity messages.
fn check_launch(cfg: &LaunchConfig) -> Result<()> {
    if cfg.role != Role::Plant {
        bail!("launched as {:?}, expected the plant role", cfg.role);
    }
    let sc = &cfg.scenario;
    let n = sc.n_followers();
    if n == 0 || n > MAX_FOLLOWERS {
        bail!("{n} followers: the runtime supports 1..={MAX_FOLLOWERS}");
    }
    if sc.obstacles.len() > MAX_OBSTACLES {
        bail!(
            "{} obstacles: the runtime supports at most {MAX_OBSTACLES}",
            sc.obstacles.len()
        );
    }
    Ok(())
}

/// The initial plant and where its recorded ticks go (`trajectory.csv` in
/// the output directory).
fn open_outputs(cfg: &LaunchConfig) -> Result<(Plant, RecordSink)> {
    let sc = &cfg.scenario;
    std::fs::create_dir_all(&cfg.out_dir)
        .with_context(|| format!("creating {}", cfg.out_dir.display()))?;
    let csv_path = cfg.out_dir.join("trajectory.csv");
    let csv = swarm::outfile::create(&csv_path)
        .with_context(|| format!("creating {}", csv_path.display()))?;
    let recorder = Recorder::new(sc, csv).context("starting the recorder")?;
    let recorder = match cfg.series {
        true => recorder,
        false => recorder.without_series(),
    };
    let plant = Plant::new(sc);
    let mcap = sink::open_mcap(cfg);
    let recorder = match cfg.mode {
        Mode::Lockstep => RecordSink::inline(recorder, mcap),
        Mode::Realtime => RecordSink::thread(recorder, plant.clone(), mcap)?,
    };
    Ok((plant, recorder))
}

/// What the set-up gathered before tick 0.
struct Setup {
    /// Per agent: the pid and publishers the orchestrator announced.
    joined: Vec<Option<(u32, AgentPorts)>>,
    /// Other lines from the orchestrator, for tick 0.
    other_lines: Vec<String>,
    /// The run was stopped meanwhile.
    stop: Option<StopCause>,
}

/// Wait until every agent is connected: the orchestrator has announced
/// each ([`PlantCommand::Joined`]) and every world, leader and command
/// service is wired.
fn wait_for_agents(ports: &Ports, sc: &scenario::Scenario, live: &mut Liveness) -> Result<Setup> {
    let n = sc.n_followers();
    let leader_subs = (0..n).filter(|&i| sc.graph.has_leader_edge(i)).count();
    let mut ready: Vec<Option<(u32, AgentPorts)>> = vec![None; n];
    let mut other_lines = Vec::new();
    let setup_timeout = Duration::from_secs(30) + Duration::from_millis(250 * n as u64);
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    let early_stop: Option<StopCause> = loop {
        for line in child::take_commands() {
            match ipc_types::from_line::<PlantRequest>(&line) {
                Ok(PlantRequest {
                    command: PlantCommand::Joined { agent, pid, ports },
                    ..
                }) if agent < n => ready[agent] = Some((pid, ports)),
                _ => other_lines.push(line),
            }
        }
        for c in &ports.commands {
            // Connects the subscriber to the agent's publisher (and drops nothing:
            // no command exists before tick 0).
            let _ = c.has_samples();
        }
        // The publishers to the subscribers there are so far, while the
        // rest of the swarm starts (a connection is a shared-memory
        // segment: 64 agents × 5 publishers took ~0.15 s at the end).
        ports.connect_all();
        let agents_ready = ready.iter().all(Option::is_some);
        let wired = ports.world_svc.dynamic_config().number_of_subscribers() >= n
            && ports.leader_svc.dynamic_config().number_of_subscribers() >= leader_subs
            && ports
                .command_svcs
                .iter()
                .all(|s| s.dynamic_config().number_of_publishers() >= 1);
        if agents_ready && wired {
            break None;
        }
        if let Err(c) = live.check() {
            break Some(c);
        }
        if backoff.elapsed() > setup_timeout {
            let missing: Vec<usize> = (0..n).filter(|&i| ready[i].is_none()).collect();
            bail!(
                "agents not connected after {:.0} s (not ready: {missing:?}; world subscribers {}/{n})",
                setup_timeout.as_secs_f64(),
                ports.world_svc.dynamic_config().number_of_subscribers()
            );
        }
        backoff.idle_sleep();
    };
    Ok(Setup {
        joined: ready,
        other_lines,
        stop: early_stop,
    })
}

/// The agents as the orchestrator announced them.
fn new_agents(joined: &[Option<(u32, AgentPorts)>], cfg: &LaunchConfig) -> Vec<AgentState> {
    let remote = |i: usize| {
        cfg.bridge
            .as_ref()
            .is_some_and(|b| !b.deployment.on_plant_host(i))
    };
    joined
        .iter()
        .enumerate()
        .map(|(i, r)| AgentState {
            pid: r.map(|(pid, _)| pid).unwrap_or(0),
            remote: remote(i),
            ports: r.map(|(_, p)| p).unwrap_or_default(),
            joined: None,
            dead: false,
            stalled: false,
            ooo: false,
            restarting: None,
            latest: None,
            tick_msg: None,
            last_seen: Instant::now(),
            cpu: 0,
            kill_notice: None,
        })
        .collect()
}

impl Stats {
    fn new(n: usize) -> Result<Self> {
        Ok(Stats {
            latency_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .map_err(|e| anyhow::anyhow!("histogram: {e}"))?,
            missed_ticks: 0,
            missed_per_agent: vec![0; n],
            overruns: 0,
            max_lateness: Duration::ZERO,
            dead: Vec::new(),
            out_of_order: 0,
            intrusions: Intrusions::default(),
        })
    }
}

/// Shut down: tell the agents, then finish the files and send the final
/// report ([`PlantDone`]).
fn shut_down(
    mut rt: Rt<'_>,
    recorder: RecordSink,
    ticks_done: u64,
    stop_cause: Option<StopCause>,
    rejected: u64,
    loop_wall_s: f64,
) -> Result<()> {
    let total = rt.cfg.scenario.ticks();
    let ports = rt.ports;
    ports::drain_unheard(ports, &rt.agents, &mut rt.stats, ticks_done);
    let stop = ControlMsg {
        kind: control::STOP,
        _reserved: 0,
        tick: ticks_done,
    };
    let _ = ports.control.send_copy(stop);
    ports.ring();
    // A stalled agent must be able to see the stop.
    for i in 0..rt.agents.len() {
        if rt.agents[i].stalled && !rt.agents[i].dead {
            rt.signal_agent(i, RemoteSignal::Cont, false);
        }
    }
    let (metrics, mcap) = recorder.finish()?;
    let Rt {
        stats,
        faults,
        events,
        diverged,
        ..
    } = rt;
    let stop_cause = match (&diverged, stop_cause) {
        (Some(_), _) => "diverged",
        (None, Some(c)) => c.as_str(),
        (None, None) => "completed",
    };
    let fault_reports = faults.log.finish();
    let mcap_error = sink::finish_mcap(mcap, &faults.notes, &fault_reports);
    let dropped_reports = events.dropped();
    events.log_skipped("progress/status");
    events.send(&Event::Progress {
        tick: ticks_done,
        total,
    });
    events.send(&Event::Done(Box::new(PlantDone {
        metrics,
        ticks_done,
        completed: ticks_done == total && stop_cause == "completed",
        stop_cause: stop_cause.to_string(),
        latency_us: percentiles_us(&stats.latency_ns),
        missed_ticks: stats.missed_ticks,
        missed_per_agent: stats.missed_per_agent,
        overruns: stats.overruns,
        max_lateness_us: stats.max_lateness.as_secs_f64() * 1e6,
        dead_agents: stats.dead,
        loop_wall_s,
        faults: fault_reports,
        notes: faults.notes,
        rejected_commands: rejected,
        out_of_order_commands: stats.out_of_order,
        diverged,
        intrusions: stats.intrusions.list().to_vec(),
        dropped_reports,
        mcap_error,
    })));
    Ok(())
}

impl Rt<'_> {
    /// Has world `world` diverged (`swarm::diverge`)? If so, its tick is
    /// recorded as the run's last and the tick loop must end.
    fn diverged(
        &mut self,
        world: &state::World,
        applied: &mut Applied,
        plant: &Plant,
        recorder: &mut RecordSink,
    ) -> Result<bool> {
        let Some(d) = swarm::diverge::check(world) else {
            return Ok(false);
        };
        applied.diverge(&d);
        recorder.record(world, plant, applied)?;
        self.faults.log.observe(world, &applied.status);
        self.faults.note(d.tick, swarm::diverge::note(&d));
        self.diverged = Some(d);
        Ok(true)
    }

    fn lockstep(&self) -> bool {
        self.cfg.mode == Mode::Lockstep
    }

    fn t_of(&self, k: u64) -> f64 {
        k as f64 * self.cfg.scenario.dt
    }
}
