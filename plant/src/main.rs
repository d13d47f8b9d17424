//! The `plant` process: the tick master of a multi-process run.
//!
//! Started by `orchestrator up` with a [`ipc_types::LaunchConfig`] on stdin.
//! Each tick k it publishes the leader state (`<run>/leader`, read only by
//! followers with a_i0 = 1) and the world (`<run>/world`), collects one
//! command per live agent (`<run>/command/<i>`), records tick k with the same
//! `plant::record::Recorder` as the in-process reference, and integrates (3)
//! to tick k+1 with the commands held constant.
//!
//! - lockstep: waits for every live agent's tick-k command (bounded
//!   `sched_yield` polling, then short naps), so the run is deterministic;
//! - realtime: ticks on the wall clock at dt; at each deadline it uses the
//!   newest command each agent has sent (zero-order hold) and counts the
//!   commands that were late as missed deadlines.
//!
//! An agent that stops answering (its process is gone; lockstep: no command
//! for max(agent_timeout_ticks ms, 1 s); realtime: none for
//! agent_timeout_ticks ticks) is declared dead and gets zero input from then
//! on: the plant never blocks forever on a dead agent.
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
use hdrhistogram::Histogram;
use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::child::{self, EventWriter, Liveness, StopCause};
use ipc_types::wait::{self, Backoff, WaitPolicy};
use ipc_types::{
    command_flags, control, services, status, CommandMsg, ControlMsg, DeadAgent, LaunchConfig,
    LeaderMsg, Percentiles, PlantDone, PlantEvent, QpCode, Role, ServiceNames, ServiceWiring,
    StatusMsg, WorldMsg, MAX_FOLLOWERS, MAX_OBSTACLES, PLANT_NODE,
};
use plant::failsafe::{Failsafe, Status as FailsafeStatus};
use plant::record::{AgentReport, FollowerStatus, QpOutcome, Recorder, RunMetrics};
use plant::{Plant, World, V3};
use scenario::Mode;

type Event = PlantEvent<RunMetrics>;

fn main() -> ExitCode {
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
    world: Publisher<ipc::Service, WorldMsg, ()>,
    leader: Publisher<ipc::Service, LeaderMsg, ()>,
    control: Publisher<ipc::Service, ControlMsg, ()>,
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
        world: world_svc
            .publisher_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.world(), e))?,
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

fn world_msg(w: &World, out: &mut WorldMsg) {
    out.tick = w.tick;
    out.t = w.t;
    out.n_followers = w.followers.len() as u32;
    out.n_obstacles = w.obstacles.len() as u32;
    for (dst, f) in out.followers.iter_mut().zip(&w.followers) {
        dst.p = f.p.into();
        dst.v = f.v.into();
    }
    for (dst, o) in out.obstacles.iter_mut().zip(&w.obstacles) {
        dst.p = o.p.into();
        dst.v = o.v.into();
        dst.a = o.a.into();
        dst.radius = o.radius;
    }
}

fn report_of(c: &CommandMsg) -> AgentReport {
    let qp = match QpCode::try_from(c.qp_status) {
        Ok(QpCode::Disabled) => QpOutcome::Disabled,
        Ok(QpCode::Skipped) => QpOutcome::Skipped,
        Ok(QpCode::Solved) => QpOutcome::Solved,
        Ok(QpCode::Relaxed) => QpOutcome::Relaxed,
        Ok(QpCode::Failed) | Err(_) => QpOutcome::Failed,
    };
    AgentReport {
        u: V3::from(c.u),
        u_nominal: V3::from(c.u_nominal),
        chi: V3::from(c.chi),
        zeta: V3::from(c.zeta),
        theta_hat: V3::from(c.theta_hat),
        qp,
        solve_us: c.solve_us,
        active_rows: c.active_rows,
    }
}

/// One recorded tick for the recorder thread: world, reports, applied inputs, statuses.
type Tick = (
    World,
    Vec<Option<AgentReport>>,
    Vec<V3>,
    Vec<FollowerStatus>,
);

/// What the plant applies at a tick: per UAV the agent's command of this
/// tick when it is valid and on time, else the failsafe of
/// `plant::failsafe` (hold the last valid command for
/// `runtime.agent_timeout_ticks`, then brake to hover) — the same rule as
/// the in-process reference.
struct Applied {
    failsafe: Failsafe,
    inputs: Vec<V3>,
    reports: Vec<Option<AgentReport>>,
    status: Vec<FollowerStatus>,
}

impl Applied {
    fn new(sc: &scenario::Scenario) -> Self {
        let n = sc.n_followers();
        Self {
            failsafe: Failsafe::new(sc),
            inputs: vec![V3::zeros(); n],
            reports: vec![None; n],
            status: vec![FollowerStatus::Ok; n],
        }
    }

    /// Decide tick `k`: a live agent's command counts only if it is of tick `k`.
    fn decide(&mut self, k: u64, world: &World, agents: &[AgentState]) {
        for (i, a) in agents.iter().enumerate() {
            let fresh = match (a.dead, a.latest) {
                (false, Some(c)) if c.tick == k => Some(c),
                _ => None,
            };
            self.reports[i] = fresh.as_ref().map(report_of);
            let (u, fs) =
                self.failsafe
                    .apply(i, k, fresh.map(|c| V3::from(c.u)), &world.followers[i].v);
            self.inputs[i] = u;
            let stale = fresh.is_some_and(|c| c.flags & command_flags::STALE != 0);
            self.status[i] = if a.dead {
                FollowerStatus::Dead
            } else {
                match fs {
                    FailsafeStatus::Hold => FollowerStatus::Hold,
                    FailsafeStatus::Brake => FollowerStatus::Brake,
                    FailsafeStatus::Ok if stale => FollowerStatus::Stale,
                    FailsafeStatus::Ok => FollowerStatus::Ok,
                }
            };
        }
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
    published: Instant,
    got: Vec<bool>,
    remaining: usize,
}

/// Per-agent liveness as the plant sees it.
struct AgentState {
    pid: u32,
    dead: bool,
    /// Newest command received (any tick).
    latest: Option<CommandMsg>,
    /// When (wall) / at which tick the newest command arrived.
    last_seen: Instant,
}

struct Stats {
    latency_ns: Histogram<u64>,
    missed_ticks: u64,
    missed_per_agent: Vec<u64>,
    overruns: u64,
    max_lateness: Duration,
    dead: Vec<DeadAgent>,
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
    let names = ServiceNames::new(&cfg.run.run_id);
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

    let mut agents: Vec<AgentState> = ready
        .iter()
        .map(|r| AgentState {
            pid: r.map(|s| s.pid).unwrap_or(0),
            dead: false,
            latest: None,
            last_seen: Instant::now(),
        })
        .collect();
    let mut stats = Stats {
        latency_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
            .map_err(|e| anyhow::anyhow!("histogram: {e}"))?,
        missed_ticks: 0,
        missed_per_agent: vec![0; n],
        overruns: 0,
        max_lateness: Duration::ZERO,
        dead: Vec::new(),
    };

    let mut stop_cause = early_stop;
    let mut ticks_done = 0u64;
    let loop_started = Instant::now();
    if stop_cause.is_none() {
        events.send(&Event::Ready {
            wiring: wiring(&iox),
            setup_ms: setup_started.elapsed().as_secs_f64() * 1e3,
        });
        let r = match mode {
            Mode::Lockstep => lockstep(
                cfg,
                &ports,
                &mut plant,
                &mut recorder,
                &mut agents,
                &mut stats,
                &mut live,
                events,
            )?,
            Mode::Realtime => realtime(
                cfg,
                &ports,
                &mut plant,
                &mut recorder,
                &mut agents,
                &mut stats,
                &mut live,
                events,
            )?,
        };
        ticks_done = r.0;
        stop_cause = r.1;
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
    let metrics = recorder.finish()?;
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
    })));
    drop(ports);
    drop(node);
    Ok(())
}

/// Receive every pending command; updates `agents` and the open tick tracks.
/// Returns the number of commands received.
fn drain_commands(
    ports: &Ports,
    agents: &mut [AgentState],
    tracks: &mut VecDeque<TickTrack>,
    stats: &mut Stats,
) -> Result<usize> {
    let mut got = 0;
    for (i, sub) in ports.commands.iter().enumerate() {
        while let Some(s) = sub.receive().map_err(|e| port_err("command receive", e))? {
            let c: CommandMsg = *s;
            drop(s);
            got += 1;
            if c.agent as usize != i {
                continue;
            }
            let a = &mut agents[i];
            if a.latest.is_some_and(|l| l.tick >= c.tick) {
                continue;
            }
            a.latest = Some(c);
            a.last_seen = Instant::now();
            if let Some(tr) = tracks.iter_mut().find(|t| t.tick == c.tick) {
                if !tr.got[i] {
                    tr.got[i] = true;
                    tr.remaining = tr.remaining.saturating_sub(1);
                    if tr.remaining == 0 {
                        let ns = tr.published.elapsed().as_nanos() as u64;
                        let _ = stats.latency_ns.record(ns.max(1));
                    }
                }
            }
        }
    }
    Ok(got)
}

fn declare_dead(
    i: usize,
    tick: u64,
    reason: String,
    agents: &mut [AgentState],
    stats: &mut Stats,
    events: &mut EventWriter,
    tracks: &mut VecDeque<TickTrack>,
) {
    if agents[i].dead {
        return;
    }
    agents[i].dead = true;
    child::log(
        "plant",
        &format!("agent {i} declared dead at tick {tick}: {reason}"),
    );
    let d = DeadAgent {
        agent: i,
        tick,
        reason,
    };
    events.send(&Event::AgentDead(d.clone()));
    stats.dead.push(d);
    for tr in tracks.iter_mut() {
        if !tr.got[i] {
            tr.got[i] = true;
            tr.remaining = tr.remaining.saturating_sub(1);
        }
    }
}

fn publish(ports: &Ports, world: &World, msg: &mut WorldMsg) -> Result<Instant> {
    ports
        .leader
        .send_copy(LeaderMsg {
            tick: world.tick,
            t: world.t,
            p: world.leader.p.into(),
            v: world.leader.v.into(),
            a: world.leader.a.into(),
        })
        .map_err(|e| port_err("leader send", e))?;
    world_msg(world, msg);
    let t = Instant::now();
    msg.published_ns = wait::monotonic_ns();
    ports
        .world
        .send_copy(*msg)
        .map_err(|e| port_err("world send", e))?;
    Ok(t)
}

fn new_track(tick: u64, published: Instant, agents: &[AgentState]) -> TickTrack {
    let got: Vec<bool> = agents.iter().map(|a| a.dead).collect();
    let remaining = got.iter().filter(|g| !**g).count();
    TickTrack {
        tick,
        published,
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

#[allow(clippy::too_many_arguments)]
fn lockstep(
    cfg: &LaunchConfig,
    ports: &Ports,
    plant: &mut Plant,
    recorder: &mut RecordSink,
    agents: &mut [AgentState],
    stats: &mut Stats,
    live: &mut Liveness,
    events: &mut EventWriter,
) -> Result<(u64, Option<StopCause>)> {
    let sc = &cfg.scenario;
    let n = agents.len();
    let total = sc.ticks();
    let timeout = Duration::from_millis(u64::from(sc.runtime.agent_timeout_ticks))
        .max(Duration::from_secs(1));
    let mut world = plant.world();
    let mut msg = WorldMsg::default();
    let mut applied = Applied::new(sc);
    let mut tracks: VecDeque<TickTrack> = VecDeque::with_capacity(2);
    for k in 0..total {
        if let Err(c) = live.check() {
            return Ok((k, Some(c)));
        }
        plant.world_into(&mut world);
        let t_pub = publish(ports, &world, &mut msg)?;
        tracks.clear();
        tracks.push_back(new_track(k, t_pub, agents));
        let mut backoff = Backoff::new(WaitPolicy::LOCKSTEP);
        let mut last_proc_check = Instant::now();
        loop {
            drain_commands(ports, agents, &mut tracks, stats)?;
            if tracks[0].remaining == 0 {
                break;
            }
            if let Err(c) = live.check() {
                return Ok((k, Some(c)));
            }
            if backoff.elapsed() > Duration::from_millis(10)
                && last_proc_check.elapsed() > Duration::from_millis(10)
            {
                last_proc_check = Instant::now();
                for i in 0..n {
                    if tracks[0].got[i] {
                        continue;
                    }
                    if !child::pid_alive(agents[i].pid) {
                        declare_dead(
                            i,
                            k,
                            "process gone".into(),
                            agents,
                            stats,
                            events,
                            &mut tracks,
                        );
                    } else if backoff.elapsed() > timeout {
                        declare_dead(
                            i,
                            k,
                            format!("no command for {} ms", timeout.as_millis()),
                            agents,
                            stats,
                            events,
                            &mut tracks,
                        );
                    }
                }
                continue;
            }
            backoff.idle_sleep();
        }
        applied.decide(k, &world, agents);
        recorder.record(&world, plant, &applied)?;
        plant.step(&applied.inputs);
        progress(k + 1, total, events);
    }
    Ok((total, None))
}

#[allow(clippy::too_many_arguments)]
fn realtime(
    cfg: &LaunchConfig,
    ports: &Ports,
    plant: &mut Plant,
    recorder: &mut RecordSink,
    agents: &mut [AgentState],
    stats: &mut Stats,
    live: &mut Liveness,
    events: &mut EventWriter,
) -> Result<(u64, Option<StopCause>)> {
    let sc = &cfg.scenario;
    let n = agents.len();
    let total = sc.ticks();
    let dt = Duration::from_secs_f64(sc.dt);
    let timeout_ticks = u64::from(sc.runtime.agent_timeout_ticks);
    let mut world = plant.world();
    let mut msg = WorldMsg::default();
    let mut applied = Applied::new(sc);
    let mut tracks: VecDeque<TickTrack> = VecDeque::with_capacity(4);
    // Tick k is published at start + k dt.
    let start = Instant::now() + Duration::from_millis(1);
    for k in 0..total {
        let deadline = start + dt.mul_f64(k as f64);
        // Sleeps overshoot by ~40–110 µs on this VM class: poll the last 200 µs.
        wait::sleep_until(deadline, Duration::from_micros(200));
        let late = Instant::now().saturating_duration_since(deadline);
        stats.max_lateness = stats.max_lateness.max(late);
        if late > dt {
            stats.overruns += 1;
        }
        if let Err(c) = live.check() {
            return Ok((k, Some(c)));
        }
        plant.world_into(&mut world);
        let t_pub = publish(ports, &world, &mut msg)?;
        if let Some(w) = &ports.wake {
            let _ = w.notify();
        }
        while tracks.len() >= 4 {
            tracks.pop_front();
        }
        tracks.push_back(new_track(k, t_pub, agents));

        // Collect until the next deadline: poll while commands of tick k are
        // outstanding (briefly yielding, then short naps), sleep otherwise.
        let next = deadline + dt;
        let mut backoff = Backoff::new(WaitPolicy {
            spin_for: Duration::from_micros(150),
            nap: Duration::from_micros(40),
        });
        loop {
            drain_commands(ports, agents, &mut tracks, stats)?;
            let now = Instant::now();
            if now + Duration::from_micros(30) >= next {
                break;
            }
            let outstanding = tracks.back().map(|t| t.remaining).unwrap_or(0);
            if outstanding == 0 {
                // Everything of tick k is in: sleep to just before the deadline.
                wait::sleep_until(next - Duration::from_micros(30), Duration::from_micros(60));
                continue;
            }
            let left = next - now;
            backoff.idle(|nap| std::thread::sleep(nap.min(left)));
        }
        drain_commands(ports, agents, &mut tracks, stats)?;

        // Zero-order hold with the newest command; a live agent whose tick-k
        // command has not arrived missed its deadline.
        let mut missed = false;
        for i in 0..n {
            let a = &agents[i];
            let fresh = a.latest.is_some_and(|c| c.tick == k);
            if !a.dead && !fresh {
                stats.missed_per_agent[i] += 1;
                missed = true;
            }
            let age = a.latest.map(|c| k.saturating_sub(c.tick)).unwrap_or(k + 1);
            if !a.dead && (age > timeout_ticks || (k % 50 == 0 && !child::pid_alive(a.pid))) {
                let reason = if age > timeout_ticks {
                    format!("no command for {age} ticks")
                } else {
                    "process gone".to_string()
                };
                declare_dead(i, k, reason, agents, stats, events, &mut tracks);
            }
        }
        if missed {
            stats.missed_ticks += 1;
        }
        applied.decide(k, &world, agents);
        recorder.record(&world, plant, &applied)?;
        plant.step(&applied.inputs);
        progress(k + 1, total, events);
    }
    Ok((total, None))
}
