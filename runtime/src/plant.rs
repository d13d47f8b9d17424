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
//!   report, with its detection latency (wall clock from the agent's last
//!   command to the declaration).
//!
//! Scripted faults (the scenario's `[[faults]]`) and live ones (lines on
//! stdin, [`ipc_types::PlantCommand`], sent by the orchestrator for
//! `orchestrator stall|delay|... RUN`) act at the start of a tick k, before
//! world k is published, in the order of `swarm::schedule::Schedule`, so a
//! lockstep run is reproducible and equal to the in-process reference:
//! - `kill`: SIGKILL of the agent's pid; the plant waits (bounded) until the
//!   process is gone, then treats it as dead from tick k. At the end of a
//!   kill with a duration (restart) it removes the dead node's iceoryx2
//!   resources (`Node::list` → `NodeState::Dead` → `remove_stale_resources`),
//!   asks the orchestrator for a fresh process ([`ipc_types::PlantEvent::Respawn`])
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
//! `swarm::faultlog::FaultLog` observes every tick; its reports travel back
//! in [`ipc_types::PlantDone`] (`summary.json` → `faults`).
//!
//! Reports to the orchestrator are JSON lines on stdout
//! ([`ipc_types::PlantEvent`]); diagnostics go to stderr.

use std::collections::VecDeque;
use std::fs::File;
use std::io::BufWriter;
use std::process::ExitCode;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use dynamics::Plant;
use hdrhistogram::Histogram;
use iceoryx2::node::{NodeState as IoxNodeState, NodeView};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::{
    command_flags, control, link_kind, services, status, AgentLive, CommandMsg, ControlMsg,
    DeadAgent, LaunchConfig, LeaderMsg, LinkFaultMsg, Percentiles, PlantCommand, PlantDone,
    PlantEvent, PlantStatus, Role, RunNote, ServiceNames, ServiceWiring, StatusMsg, WorldMsg,
    MAX_FOLLOWERS, MAX_OBSTACLES, PLANT_NODE,
};
use scenario::{Corruption, FaultKind, Mode};
use state::{World, V3};
use swarm::failsafe::{Applied, Delivered};
use swarm::faultlog::{FaultLog, FaultReport};
use swarm::record::{Recorder, RunMetrics};
use swarm::schedule::{Action, Schedule};

use crate::child::{self, EventWriter, Liveness, StopCause};
use crate::wait::{self, Backoff, WaitPolicy};

type Event = PlantEvent<RunMetrics, FaultReport>;

/// The plant process. Exit status: 0 done (completed or stopped), 1 error,
/// 2 no launch configuration.
pub fn main() -> ExitCode {
    let (cfg, mut events) = match child::start() {
        Ok(x) => x,
        Err(e) => {
            child::log("plant", &format!("cannot start: {e}"));
            return ExitCode::from(2);
        }
    };
    match run(&cfg, &mut events) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let message = format!("{e:#}");
            child::log("plant", &message);
            events.send(&Event::Error { message });
            ExitCode::from(1)
        }
    }
}

/// Everything the plant holds open over iceoryx2.
struct Ports {
    world_svc: services::PubSub<WorldMsg>,
    leader_svc: services::PubSub<LeaderMsg>,
    command_svcs: Vec<services::PubSub<CommandMsg>>,
    world: services::WorldPublisher,
    leader: Publisher<ipc::Service, LeaderMsg, ()>,
    control: Publisher<ipc::Service, ControlMsg, ()>,
    faults: Publisher<ipc::Service, LinkFaultMsg, ()>,
    /// Live link-fault messages sent so far (`WorldMsg::faults_sent`).
    faults_sent: std::cell::Cell<u32>,
    status: Subscriber<ipc::Service, StatusMsg, ()>,
    commands: Vec<Subscriber<ipc::Service, CommandMsg, ()>>,
    wake: Option<iceoryx2::port::notifier::Notifier<ipc::Service>>,
}

fn port_err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2 {what}: {e:?}")
}

fn open_ports(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    n: usize,
    mode: Mode,
) -> Result<Ports> {
    let port = PortName::new(PLANT_NODE).map_err(|e| port_err("port name", e))?;
    let world_svc = services::world(node, names)?;
    let leader_svc = services::leader(node, names)?;
    let control_svc = services::control(node, names)?;
    let faults_svc = services::faults(node, names)?;
    let status_svc = services::status(node, names)?;
    let mut command_svcs = Vec::with_capacity(n);
    let mut commands = Vec::with_capacity(n);
    for i in 0..n {
        let svc = services::command(node, names, i)?;
        commands.push(
            svc.subscriber_builder()
                .name(&port)
                .create()
                .map_err(|e| port_err(&names.command(i), e))?,
        );
        command_svcs.push(svc);
    }
    let wake = if mode == Mode::Realtime {
        let svc = services::wake(node, names)?;
        Some(
            svc.notifier_builder()
                .create()
                .map_err(|e| port_err(&names.wake(), e))?,
        )
    } else {
        None
    };
    Ok(Ports {
        world: services::WorldPublisher::new(
            world_svc
                .publisher_builder()
                .name(&port)
                .create()
                .map_err(|e| port_err(&names.world(), e))?,
        ),
        leader: leader_svc
            .publisher_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.leader(), e))?,
        control: control_svc
            .publisher_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.control(), e))?,
        faults: faults_svc
            .publisher_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.faults(), e))?,
        faults_sent: std::cell::Cell::new(0),
        status: status_svc
            .subscriber_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.status(), e))?,
        world_svc,
        leader_svc,
        command_svcs,
        commands,
        wake,
    })
}

/// iceoryx2's own listing of this run's services and the nodes that have
/// them open.
fn wiring(cfg: &iceoryx2::config::Config) -> Vec<ServiceWiring> {
    let mut out = Vec::new();
    let _ = ipc::Service::list(cfg, |d| {
        let mut nodes: Vec<String> = d
            .dynamic_details
            .as_ref()
            .map(|dd| {
                dd.nodes
                    .iter()
                    .filter_map(|ns| match ns {
                        NodeState::Alive(v) => {
                            v.details().as_ref().map(|x| x.name().as_str().to_string())
                        }
                        NodeState::Dead(v) => v
                            .details()
                            .as_ref()
                            .map(|x| format!("{} (dead)", x.name().as_str())),
                        _ => None,
                    })
                    .collect()
            })
            .unwrap_or_default();
        nodes.sort();
        out.push(ServiceWiring {
            service: d.static_details.name().as_str().to_string(),
            nodes,
        });
        CallbackProgression::Continue
    });
    out.sort_by(|a, b| a.service.cmp(&b.service));
    out
}

/// One recorded tick for the recorder thread: world, reports, applied inputs, statuses.
type Tick = (
    World,
    Vec<Option<state::AgentOutput>>,
    Vec<V3>,
    Vec<state::FollowerStatus>,
);

/// Decide tick `k` from what the agents delivered: a live agent's command
/// counts only if it is of tick `k`. An agent under a scripted
/// `out_of_order` corruption (lockstep) sent one message for this tick with
/// a wrong stamp: its diagnostics are recorded, its command is not used (as
/// in the reference).
fn decide(applied: &mut Applied, k: u64, world: &World, agents: &mut [AgentState]) {
    for (i, a) in agents.iter_mut().enumerate() {
        let fresh = match (a.dead || a.stalled || a.ooo, a.latest) {
            (false, Some(c)) if c.tick == k => Some(c),
            _ => None,
        };
        let msg = if a.ooo { a.tick_msg.take() } else { fresh };
        let got = Delivered {
            command: fresh.map(|c| V3::from(c.u)),
            report: if a.dead || a.stalled {
                None
            } else {
                msg.as_ref().map(CommandMsg::report)
            },
            stale: fresh.is_some_and(|c| c.flags & command_flags::STALE != 0),
            dead: a.dead,
        };
        applied.decide(i, k, world, got);
    }
}

/// Where recorded ticks go. Lockstep records inline (deterministic, no extra
/// thread competing for the 2 cores); realtime hands ticks to a recorder
/// thread at normal priority, so that file-system stalls (writing
/// `trajectory.csv`) never delay a tick. Same recorder, same rows.
enum RecordSink {
    Inline(Box<Recorder<BufWriter<File>>>),
    Thread {
        tx: Option<SyncSender<Tick>>,
        handle: std::thread::JoinHandle<Result<RunMetrics>>,
    },
}

impl RecordSink {
    /// `plant` is a copy of the initial plant: the recorder only uses it for
    /// the true disturbance Θ_i(t), a function of the scenario and t.
    fn thread(mut rec: Recorder<BufWriter<File>>, plant: Plant) -> Result<Self> {
        let (tx, rx) = sync_channel::<Tick>(1 << 16);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || -> Result<RunMetrics> {
                // Back to normal scheduling (the plant thread may be SCHED_FIFO).
                // SAFETY: sched_setscheduler on the calling thread.
                unsafe {
                    let param = libc::sched_param { sched_priority: 0 };
                    libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
                }
                while let Ok((w, r, a, st)) = rx.recv() {
                    rec.record_full(&w, &plant, &r, Some(&a), Some(&st))
                        .context("writing trajectory.csv")?;
                }
                rec.finish().context("finishing trajectory.csv")
            })
            .context("starting the recorder thread")?;
        Ok(RecordSink::Thread {
            tx: Some(tx),
            handle,
        })
    }

    fn record(&mut self, world: &World, plant: &Plant, t: &Applied) -> Result<()> {
        match self {
            RecordSink::Inline(r) => r
                .record_full(world, plant, &t.reports, Some(&t.inputs), Some(&t.status))
                .context("writing trajectory.csv"),
            RecordSink::Thread { tx, .. } => {
                let ok = tx.as_ref().is_some_and(|tx| {
                    tx.send((
                        world.clone(),
                        t.reports.clone(),
                        t.inputs.clone(),
                        t.status.clone(),
                    ))
                    .is_ok()
                });
                if ok {
                    Ok(())
                } else {
                    bail!("the recorder thread stopped")
                }
            }
        }
    }

    fn finish(self) -> Result<RunMetrics> {
        match self {
            RecordSink::Inline(r) => r.finish().context("finishing trajectory.csv"),
            RecordSink::Thread { mut tx, handle } => {
                drop(tx.take());
                handle
                    .join()
                    .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?
            }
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
    pid: u32,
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
}

/// The plant's fault machinery: the schedule, the per-fault reports and
/// the run-log lines. Track i is fault i of the schedule and report i of the
/// log.
struct Faults {
    schedule: Schedule,
    log: FaultLog,
    /// Per track: wall-clock onset (for `detection_ms`).
    onset: Vec<Option<Instant>>,
    notes: Vec<RunNote>,
    /// Lockstep: agents to SIGCONT right after the next world is published.
    resume_after_publish: Vec<usize>,
}

impl Faults {
    fn new(sc: &scenario::Scenario) -> Self {
        let log = FaultLog::new(sc);
        Self {
            onset: vec![None; log.len()],
            schedule: Schedule::new(sc),
            log,
            notes: Vec::new(),
            resume_after_publish: Vec::new(),
        }
    }

    fn note(&mut self, k: u64, text: String) {
        child::log("plant", &text);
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
    fn detections(&mut self, k: u64) {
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
    iox: &'a iceoryx2::config::Config,
    ports: &'a Ports,
    agents: Vec<AgentState>,
    stats: Stats,
    faults: Faults,
    events: &'a mut EventWriter,
    live: Liveness,
    last_status: Instant,
}

fn run(cfg: &LaunchConfig, events: &mut EventWriter) -> Result<()> {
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
    let mode = cfg.mode;
    let total = sc.ticks();
    let setup_started = Instant::now();

    let iox = cfg.run.iox_config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(PLANT_NODE).map_err(|e| port_err("node name", e))?)
        .config(&iox)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| port_err("node", e))?;
    let names = ServiceNames::new(&cfg.run.run_id, n);
    let ports = open_ports(&node, &names, n, mode)?;

    std::fs::create_dir_all(&cfg.out_dir)
        .with_context(|| format!("creating {}", cfg.out_dir.display()))?;
    let csv_path = cfg.out_dir.join("trajectory.csv");
    let csv =
        File::create(&csv_path).with_context(|| format!("creating {}", csv_path.display()))?;
    let recorder = Recorder::new(sc, BufWriter::with_capacity(1 << 20, csv))
        .context("starting the recorder")?;
    let mut plant = Plant::new(sc);
    let mut recorder = match mode {
        Mode::Lockstep => RecordSink::Inline(Box::new(recorder)),
        Mode::Realtime => RecordSink::thread(recorder, plant.clone())?,
    };
    let mut live = Liveness::new(cfg);

    // ---- wait until every agent is connected --------------------------------
    let leader_subs = (0..n).filter(|&i| sc.graph.has_leader_edge(i)).count();
    let mut ready: Vec<Option<StatusMsg>> = vec![None; n];
    let setup_timeout = Duration::from_secs(30) + Duration::from_millis(250 * n as u64);
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    let early_stop: Option<StopCause> = loop {
        while let Some(s) = ports
            .status
            .receive()
            .map_err(|e| port_err("status receive", e))?
        {
            let a = s.agent as usize;
            if s.kind == status::READY && a < n {
                ready[a] = Some(*s);
            }
        }
        for c in &ports.commands {
            // Connects the subscriber to the agent's publisher (and drops nothing:
            // no command exists before tick 0).
            let _ = c.has_samples();
        }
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

    let agents: Vec<AgentState> = ready
        .iter()
        .map(|r| AgentState {
            pid: r.map(|s| s.pid).unwrap_or(0),
            dead: false,
            stalled: false,
            ooo: false,
            restarting: None,
            latest: None,
            tick_msg: None,
            last_seen: Instant::now(),
            cpu: 0,
        })
        .collect();
    let stats = Stats {
        latency_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
            .map_err(|e| anyhow::anyhow!("histogram: {e}"))?,
        missed_ticks: 0,
        missed_per_agent: vec![0; n],
        overruns: 0,
        max_lateness: Duration::ZERO,
        dead: Vec::new(),
        out_of_order: 0,
    };
    let mut rt = Rt {
        cfg,
        iox: &iox,
        ports: &ports,
        agents,
        stats,
        faults: Faults::new(sc),
        events,
        live,
        last_status: Instant::now(),
    };

    let mut stop_cause = early_stop;
    let mut ticks_done = 0u64;
    let mut rejected = 0u64;
    let loop_started = Instant::now();
    if stop_cause.is_none() {
        rt.events.send(&Event::Ready {
            wiring: wiring(&iox),
            setup_ms: setup_started.elapsed().as_secs_f64() * 1e3,
        });
        let r = match mode {
            Mode::Lockstep => lockstep(&mut rt, &mut plant, &mut recorder)?,
            Mode::Realtime => realtime(&mut rt, &mut plant, &mut recorder)?,
        };
        ticks_done = r.0;
        stop_cause = r.1;
        rejected = r.2;
    }
    let loop_wall_s = loop_started.elapsed().as_secs_f64();

    // ---- shut down: tell the agents, then finish the files --------------------
    let stop = ControlMsg {
        kind: control::STOP,
        _reserved: 0,
        tick: ticks_done,
    };
    let _ = ports.control.send_copy(stop);
    if let Some(w) = &ports.wake {
        let _ = w.notify();
    }
    // A stalled agent must be able to see the stop.
    for a in &rt.agents {
        if a.stalled && !a.dead {
            child::send_signal(a.pid, libc::SIGCONT);
        }
    }
    let metrics = recorder.finish()?;
    let Rt {
        stats,
        faults,
        events,
        ..
    } = rt;
    events.send(&Event::Progress {
        tick: ticks_done,
        total,
    });
    events.send(&Event::Done(Box::new(PlantDone {
        metrics,
        ticks_done,
        completed: ticks_done == total && stop_cause.is_none(),
        stop_cause: stop_cause
            .map(|c| c.as_str())
            .unwrap_or("completed")
            .to_string(),
        latency_us: percentiles_us(&stats.latency_ns),
        missed_ticks: stats.missed_ticks,
        missed_per_agent: stats.missed_per_agent,
        overruns: stats.overruns,
        max_lateness_us: stats.max_lateness.as_secs_f64() * 1e6,
        dead_agents: stats.dead,
        loop_wall_s,
        faults: faults.log.finish(),
        notes: faults.notes,
        rejected_commands: rejected,
        out_of_order_commands: stats.out_of_order,
    })));
    drop(ports);
    drop(node);
    Ok(())
}

/// Receive every pending command; updates `agents` and the open tick tracks.
/// Returns the number of commands received. `lockstep`: every agent answers
/// each tick with one message (an agent under an `out_of_order` corruption
/// with one wrongly stamped message), so an agent whose answer to the
/// newest tick is in is not read again this tick (no empty receive per
/// answered agent on every poll: at 16 agents that is most of a poll).
fn drain_commands(
    ports: &Ports,
    agents: &mut [AgentState],
    tracks: &mut VecDeque<TickTrack>,
    stats: &mut Stats,
    lockstep: bool,
) -> Result<usize> {
    let ooo_wait = lockstep;
    let answered = |tracks: &VecDeque<TickTrack>, i: usize| {
        lockstep && tracks.back().is_some_and(|t| t.got[i])
    };
    let mut got = 0;
    for (i, sub) in ports.commands.iter().enumerate() {
        while !answered(tracks, i) {
            // A dead publisher being cleaned up can make a receive fail: the
            // agent is then silent, never a reason to stop the plant.
            let s = match sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    child::log("plant", &format!("command/{i} receive: {e:?}"));
                    break;
                }
            };
            let c: CommandMsg = *s;
            drop(s);
            got += 1;
            if c.agent as usize != i {
                continue;
            }
            let a = &mut agents[i];
            if a.dead {
                continue;
            }
            a.last_seen = Instant::now();
            a.cpu = c.cpu;
            let in_order = a.latest.is_none_or(|l| c.tick > l.tick);
            let current = tracks.back().map(|t| t.tick);
            let for_tick = if ooo_wait && a.ooo {
                // The one answer to this tick, stamped wrong on purpose.
                if Some(c.tick) != current {
                    stats.out_of_order += 1;
                }
                a.tick_msg = Some(c);
                current
            } else if in_order {
                a.latest = Some(c);
                Some(c.tick)
            } else {
                stats.out_of_order += 1;
                None
            };
            let Some(tick) = for_tick else { continue };
            if let Some(tr) = tracks.iter_mut().find(|t| t.tick == tick) {
                if !tr.got[i] {
                    tr.got[i] = true;
                    tr.remaining = tr.remaining.saturating_sub(1);
                    if tr.remaining == 0 {
                        let ns = wait::monotonic_ns().saturating_sub(tr.published_ns);
                        let _ = stats.latency_ns.record(ns.max(1));
                    }
                }
            }
        }
    }
    Ok(got)
}

/// Returns the publish stamp (`msg.published_ns`, CLOCK_MONOTONIC ns).
fn publish(ports: &Ports, world: &World, msg: &mut WorldMsg) -> Result<u64> {
    ports
        .leader
        .send_copy(LeaderMsg::of(world))
        .map_err(|e| port_err("leader send", e))?;
    msg.fill(world);
    msg.faults_sent = ports.faults_sent.get();
    // Loan (reclaiming the samples readers returned) before the stamp: the
    // round trip starts at the send.
    ports
        .world
        .prepare()
        .map_err(|e| anyhow::anyhow!("iceoryx2 world loan: {e}"))?;
    msg.published_ns = wait::monotonic_ns();
    // Only the used entries of the fixed-capacity arrays are written.
    ports
        .world
        .send(msg)
        .map_err(|e| anyhow::anyhow!("iceoryx2 world send: {e}"))?;
    Ok(msg.published_ns)
}

fn new_track(tick: u64, published_ns: u64, agents: &[AgentState]) -> TickTrack {
    let got: Vec<bool> = agents.iter().map(|a| !a.expected()).collect();
    let remaining = got.iter().filter(|g| !**g).count();
    TickTrack {
        tick,
        published_ns,
        got,
        remaining,
    }
}

fn progress(k: u64, total: u64, events: &mut EventWriter) {
    let stride = (total / 200).max(1);
    if k.is_multiple_of(stride) {
        events.send(&Event::Progress { tick: k, total });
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
    fn lockstep(&self) -> bool {
        self.cfg.mode == Mode::Lockstep
    }

    fn t_of(&self, k: u64) -> f64 {
        k as f64 * self.cfg.scenario.dt
    }

    /// Declare agent `i` dead at tick `k` (no waiting, failsafe from now on).
    /// `live`: not scripted — a live `kill` fault is added to the report with
    /// its detection latency (from the agent's last command).
    fn declare_dead(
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
            self.faults.set_detection(track, last_seen);
            let t = self.t_of(k);
            self.faults
                .note(k, format!("t={t:.3} follower {}: lost ({reason})", i + 1));
        } else {
            child::log(
                "plant",
                &format!("agent {i} declared dead at tick {k}: {reason}"),
            );
        }
        for tr in tracks.iter_mut() {
            if !tr.got[i] {
                tr.got[i] = true;
                tr.remaining = tr.remaining.saturating_sub(1);
            }
        }
    }

    /// Remove the iceoryx2 resources of dead nodes (a killed agent's ports)
    /// so that a restarted agent can connect again.
    fn cleanup_dead_nodes(&self) -> (usize, usize) {
        let (mut ok, mut failed) = (0, 0);
        let _ = Node::<ipc::Service>::list(self.iox, |st| {
            if let IoxNodeState::Dead(d) = st {
                match d.try_remove_stale_resources() {
                    Ok(()) => ok += 1,
                    Err(_) => failed += 1,
                }
            }
            CallbackProgression::Continue
        });
        (ok, failed)
    }

    /// Ask for agent `i` to be started again at tick `k`.
    fn begin_restart(&mut self, i: usize, k: u64) {
        let a = &self.agents[i];
        if !a.dead || a.restarting.is_some() {
            return;
        }
        let old = a.pid;
        // The old process must be gone for its node to count as dead.
        wait_for(Duration::from_secs(2), || !child::pid_alive(old));
        let (ok, failed) = self.cleanup_dead_nodes();
        child::log(
            "plant",
            &format!(
                "restart of agent {i} at tick {k}: removed {ok} dead node(s) ({failed} failed)"
            ),
        );
        self.agents[i].restarting = Some((Instant::now(), old));
        self.events.send(&Event::Respawn { agent: i, tick: k });
    }

    /// Readiness of restarting agents (READY with a new pid, command
    /// publisher connected); the ones ready join at tick `k`.
    fn poll_restarts(&mut self, k: u64) -> Result<()> {
        if self.agents.iter().all(|a| a.restarting.is_none()) {
            return Ok(());
        }
        let n = self.agents.len();
        while let Some(s) = self
            .ports
            .status
            .receive()
            .map_err(|e| port_err("status receive", e))?
        {
            let i = s.agent as usize;
            if s.kind != status::READY || i >= n {
                continue;
            }
            let Some((_, old)) = self.agents[i].restarting else {
                continue;
            };
            if s.pid == old || s.pid == 0 {
                continue;
            }
            if self.ports.command_svcs[i]
                .dynamic_config()
                .number_of_publishers()
                == 0
            {
                continue;
            }
            let _ = self.ports.commands[i].has_samples();
            let a = &mut self.agents[i];
            a.pid = s.pid;
            a.dead = false;
            a.stalled = false;
            a.restarting = None;
            a.latest = None;
            a.tick_msg = None;
            a.last_seen = Instant::now();
            let t = self.t_of(k);
            self.faults
                .note(k, format!("t={t:.3} follower {}: restarted", i + 1));
        }
        Ok(())
    }

    /// Lockstep: wait until every restarting agent is ready (bounded; one
    /// that does not come up stays dead).
    fn wait_restarts(&mut self, k: u64) -> Result<Option<StopCause>> {
        let limit = Duration::from_secs(30);
        let mut b = Backoff::new(WaitPolicy::SETUP);
        loop {
            self.poll_restarts(k)?;
            let pending: Vec<usize> = (0..self.agents.len())
                .filter(|&i| self.agents[i].restarting.is_some())
                .collect();
            if pending.is_empty() {
                return Ok(None);
            }
            if let Err(c) = self.live.check() {
                return Ok(Some(c));
            }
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

    /// Live commands from the orchestrator, applied from tick `k`.
    fn take_live_commands(&mut self, k: u64) {
        for line in child::take_commands() {
            let cmd = match ipc_types::from_line::<PlantCommand>(&line) {
                Ok(c) => c,
                Err(e) => {
                    child::log("plant", &format!("unreadable command {line:?}: {e}"));
                    continue;
                }
            };
            match cmd {
                PlantCommand::Fault {
                    kind,
                    duration_ticks,
                } => {
                    if let Err(e) = self.check_live(&kind) {
                        child::log("plant", &format!("live fault refused: {e}"));
                        continue;
                    }
                    let end = duration_ticks.map(|d| k + d.max(1));
                    let track = self.faults.add_live(kind.clone(), k, end, Instant::now());
                    self.publish_link_fault(&kind, k, end, track);
                }
                PlantCommand::Restart { agent } => {
                    if agent < self.agents.len() && self.agents[agent].dead {
                        self.faults.log.end_latest("kill", agent, k);
                        self.begin_restart(agent, k);
                    } else {
                        child::log(
                            "plant",
                            &format!("restart of follower {} refused: it is not dead", agent + 1),
                        );
                    }
                }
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
                Err(e) => child::log("plant", &format!("live link fault not sent: {e:?}")),
            }
        }
    }

    /// Everything that happens at the start of tick `k`, before world `k`:
    /// live commands, then scripted/live faults that start or end at `k`
    /// (in the reference's order: per fault, its start then its end).
    fn begin_tick(
        &mut self,
        k: u64,
        tracks: &mut VecDeque<TickTrack>,
    ) -> Result<Option<StopCause>> {
        self.take_live_commands(k);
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
                    let pid = self.agents[agent].pid;
                    child::send_signal(pid, libc::SIGKILL);
                    if lockstep {
                        // It must not see world k: wait until it is gone.
                        wait_for(Duration::from_secs(2), || !child::pid_alive(pid));
                    }
                    self.faults.set_detection(track, onset);
                    self.faults
                        .note(k, format!("t={t:.3} follower {}: killed", agent + 1));
                    self.declare_dead(agent, k, "killed (fault)".into(), false, tracks);
                }
                Action::Stall(agent) if !self.agents[agent].dead => {
                    let pid = self.agents[agent].pid;
                    child::send_signal(pid, libc::SIGSTOP);
                    if lockstep {
                        wait_for(Duration::from_secs(2), || {
                            !matches!(child::proc_state(pid), Some('R' | 'S' | 'D'))
                        });
                    }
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
                            child::send_signal(a.pid, libc::SIGCONT);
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
                return self.wait_restarts(k);
            }
        } else {
            self.poll_restarts(k)?;
        }
        Ok(None)
    }

    /// Right after world `k` is published (lockstep): resume stalled agents,
    /// whose newest world is now `k`.
    fn after_publish(&mut self) {
        for i in std::mem::take(&mut self.faults.resume_after_publish) {
            child::send_signal(self.agents[i].pid, libc::SIGCONT);
        }
    }

    /// After tick `k` is decided: fault reports and the periodic status.
    fn end_tick(&mut self, k: u64, world: &World, applied: &Applied) {
        self.faults.log.observe(world, &applied.status);
        self.faults.detections(k);
        if k.is_multiple_of(64) && self.last_status.elapsed() >= Duration::from_millis(100) {
            self.last_status = Instant::now();
            let agents = self
                .agents
                .iter()
                .enumerate()
                .map(|(i, a)| AgentLive {
                    agent: i,
                    pid: a.pid,
                    state: if a.restarting.is_some() {
                        "restarting".into()
                    } else if a.dead {
                        "dead".into()
                    } else if a.stalled {
                        "stalled".into()
                    } else {
                        applied.status[i].as_str().into()
                    },
                    command_age_ticks: a.latest.map(|c| k.saturating_sub(c.tick)),
                    missed: self.stats.missed_per_agent[i],
                })
                .collect();
            self.events.send(&Event::Status(PlantStatus {
                tick: k,
                t: world.t,
                total: self.cfg.scenario.ticks(),
                agents,
                missed_ticks: self.stats.missed_ticks,
                rejected_commands: applied.rejected(),
            }));
        }
    }
}

/// Returns (ticks done, stop cause, rejected commands).
fn lockstep(
    rt: &mut Rt<'_>,
    plant: &mut Plant,
    recorder: &mut RecordSink,
) -> Result<(u64, Option<StopCause>, u64)> {
    let sc = &rt.cfg.scenario;
    let n = rt.agents.len();
    let total = sc.ticks();
    let timeout = Duration::from_millis(u64::from(sc.runtime.agent_timeout_ticks))
        .max(Duration::from_secs(1));
    let mut world = plant.world();
    let mut msg = WorldMsg::default();
    let mut applied = Applied::new(sc);
    let mut tracks: VecDeque<TickTrack> = VecDeque::with_capacity(2);
    for k in 0..total {
        if let Err(c) = rt.live.check() {
            return Ok((k, Some(c), applied.rejected()));
        }
        tracks.clear();
        if let Some(c) = rt.begin_tick(k, &mut tracks)? {
            return Ok((k, Some(c), applied.rejected()));
        }
        plant.world_into(&mut world);
        let t_pub = publish(rt.ports, &world, &mut msg)?;
        rt.after_publish();
        tracks.push_back(new_track(k, t_pub, &rt.agents));
        let mut backoff = Backoff::new(WaitPolicy::LOCKSTEP);
        // Processes are checked at most every 10 ms (from the publish on).
        let mut last_proc_check_ns = t_pub;
        // No agent can have answered a world just published: yield first
        // (the back-off's clock starts at the first empty poll).
        wait::yield_now();
        let mine = wait::current_cpu_tag();
        let mut spin = wait::SpinBudget::default();
        loop {
            drain_commands(rt.ports, &mut rt.agents, &mut tracks, &mut rt.stats, true)?;
            if tracks[0].remaining == 0 {
                break;
            }
            // Only agents on other cores still computing: spin, don't yield
            // (`wait::others_only`), within the tick's budget.
            let others = wait::others_only(
                mine,
                rt.agents
                    .iter()
                    .zip(&tracks[0].got)
                    .filter(|(a, got)| a.expected() && !**got)
                    .map(|(a, _)| a.cpu),
            );
            if others && spin.spin() {
                continue;
            }
            if let Err(c) = rt.live.check() {
                return Ok((k, Some(c), applied.rejected()));
            }
            if backoff.elapsed() > Duration::from_millis(10)
                && wait::monotonic_ns().saturating_sub(last_proc_check_ns) > 10_000_000
            {
                last_proc_check_ns = wait::monotonic_ns();
                for i in 0..n {
                    if tracks[0].got[i] {
                        continue;
                    }
                    let pid = rt.agents[i].pid;
                    if !child::pid_alive(pid) {
                        rt.declare_dead(i, k, "process gone".into(), true, &mut tracks);
                    } else if backoff.elapsed() > timeout {
                        // Fenced: it must not come back with stale state.
                        child::send_signal(pid, libc::SIGKILL);
                        let reason =
                            format!("no command for {} ms; killed (fenced)", timeout.as_millis());
                        rt.declare_dead(i, k, reason, true, &mut tracks);
                    }
                }
                continue;
            }
            backoff.idle_sleep();
        }
        decide(&mut applied, k, &world, &mut rt.agents);
        recorder.record(&world, plant, &applied)?;
        rt.end_tick(k, &world, &applied);
        plant.step(&applied.inputs);
        progress(k + 1, total, rt.events);
    }
    Ok((total, None, applied.rejected()))
}

/// Returns (ticks done, stop cause, rejected commands).
fn realtime(
    rt: &mut Rt<'_>,
    plant: &mut Plant,
    recorder: &mut RecordSink,
) -> Result<(u64, Option<StopCause>, u64)> {
    let sc = &rt.cfg.scenario;
    let n = rt.agents.len();
    let total = sc.ticks();
    let dt = Duration::from_secs_f64(sc.dt);
    let mut world = plant.world();
    let mut msg = WorldMsg::default();
    let mut applied = Applied::new(sc);
    let mut tracks: VecDeque<TickTrack> = VecDeque::with_capacity(4);
    let mut last_proc_check = vec![0u64; n];
    // Tick k is published at start + k dt.
    let start = Instant::now() + Duration::from_millis(1);
    for k in 0..total {
        let deadline = start + dt.mul_f64(k as f64);
        // Sleeps overshoot by ~40–110 µs on this VM class: poll the last 200 µs.
        wait::sleep_until(deadline, Duration::from_micros(200));
        let late = Instant::now().saturating_duration_since(deadline);
        rt.stats.max_lateness = rt.stats.max_lateness.max(late);
        if late > dt {
            rt.stats.overruns += 1;
        }
        if let Err(c) = rt.live.check() {
            return Ok((k, Some(c), applied.rejected()));
        }
        rt.begin_tick(k, &mut tracks)?;
        plant.world_into(&mut world);
        let t_pub = publish(rt.ports, &world, &mut msg)?;
        if let Some(w) = &rt.ports.wake {
            let _ = w.notify();
        }
        while tracks.len() >= 4 {
            tracks.pop_front();
        }
        tracks.push_back(new_track(k, t_pub, &rt.agents));

        // Collect until the next deadline: poll while commands of tick k are
        // outstanding (briefly yielding, then short naps), sleep otherwise.
        // A tick the plant itself published late (an overrun: on this VM
        // class a sleeping vCPU is sometimes woken milliseconds late) still
        // gives the agents half a tick to answer, so that the plant's own
        // lateness is counted as an overrun, not as missed agent deadlines;
        // the schedule stays absolute, the following ticks catch up: a late
        // tick goes on as soon as every command is in (waiting out half a
        // tick regardless recovered only dt/2 per tick, so a 100 ms stall
        // of the VM cost ~200 overrun ticks instead of ~100).
        let on_time = deadline + dt;
        let next = on_time.max(Instant::now() + dt / 2);
        let catching_up = next > on_time;
        let mut backoff = Backoff::new(WaitPolicy {
            spin_for: Duration::from_micros(150),
            nap: Duration::from_micros(40),
        });
        loop {
            drain_commands(rt.ports, &mut rt.agents, &mut tracks, &mut rt.stats, false)?;
            let now = Instant::now();
            if now + Duration::from_micros(30) >= next {
                break;
            }
            let outstanding = tracks.back().map(|t| t.remaining).unwrap_or(0);
            if outstanding == 0 && catching_up {
                break;
            }
            if outstanding == 0 {
                // Everything of tick k is in: sleep to just before the deadline.
                wait::sleep_until(next - Duration::from_micros(30), Duration::from_micros(60));
                continue;
            }
            let left = next - now;
            backoff.idle(|nap| std::thread::sleep(nap.min(left)));
        }
        drain_commands(rt.ports, &mut rt.agents, &mut tracks, &mut rt.stats, false)?;

        // Zero-order hold with the newest command; a live agent whose tick-k
        // command has not arrived missed its deadline. A silent agent is
        // flown by the failsafe; one whose process is gone is dead (checked
        // every 10 ticks while it is silent).
        let mut missed = false;
        for (i, checked) in last_proc_check.iter_mut().enumerate() {
            let a = &rt.agents[i];
            if !a.expected() {
                continue;
            }
            let fresh = a.latest.is_some_and(|c| c.tick == k);
            if fresh {
                continue;
            }
            rt.stats.missed_per_agent[i] += 1;
            missed = true;
            if k >= *checked + 10 {
                *checked = k;
                if !child::pid_alive(a.pid) {
                    rt.declare_dead(i, k, "process gone".into(), true, &mut tracks);
                }
            }
        }
        if missed {
            rt.stats.missed_ticks += 1;
        }
        decide(&mut applied, k, &world, &mut rt.agents);
        recorder.record(&world, plant, &applied)?;
        rt.end_tick(k, &world, &applied);
        plant.step(&applied.inputs);
        progress(k + 1, total, rt.events);
    }
    Ok((total, None, applied.rejected()))
}
