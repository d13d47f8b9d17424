//! The agent process: one follower's controller in a multi-process run.
//!
//! Started by `orchestrator up` with a [`ipc_types::LaunchConfig`] on stdin.
//! The communication graph is the wiring: the agent subscribes to the world,
//! to the leader service only if it has a leader edge (a_i0 = 1), and to
//! exactly its graph neighbours' estimate services; it publishes its own
//! estimate (χ_i, ς_i) and its command.
//!
//! On world tick k it delivers what arrived into its follower's inbox and
//! calls [`swarm::follower::Follower::step`], the rule the in-process
//! reference calls too (inputs, corruption, cut-off), with the world's
//! obstacles and, with follower avoidance, its followers. It then publishes
//! its estimate, then its command (the plant only publishes tick k+1 after
//! every command of tick k, so in lockstep each neighbour's tick-k estimate
//! is already delivered when tick k+1 arrives: the run is deterministic).
//!
//! Faults:
//! - scripted `corrupt` faults of this follower act inside the follower's
//!   step;
//! - link faults act in the follower's [`swarm::inbox::Inbox`]: the
//!   scenario's from the start, live ones (`<run>/faults`, published by the
//!   plant before the world of their first tick) when they arrive;
//! - after a stall (SIGSTOP/SIGCONT) the agent takes only the newest world
//!   and publishes nothing for the ticks it missed;
//! - a restarted agent (`LaunchConfig::restart`) starts fresh (controller and
//!   inbox re-initialised) at the tick the plant publishes next;
//! - a follower without a leader edge whose every neighbour is silent says
//!   so in the run's log ([`AgentEvent::Note`]) and keeps predicting with its
//!   own estimate.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use ::control::Law;
use anyhow::{bail, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{
    agent_node_name, command_flags, control, services, status, AgentConnections, AgentEvent,
    CommandMsg, ControlMsg, EstimateMsg, InboxCounts, LaunchConfig, LeaderMsg, LinkAge,
    LinkFaultMsg, LinkStaleness, Percentiles, Role, RunNote, ServiceNames, StatusMsg, WorldMsg,
    MAX_FOLLOWERS,
};
use scenario::{FaultKind, Mode, Scenario};
use state::{FollowerState, LeaderState, ObstacleState, V3};
use swarm::follower::Follower;
use swarm::inbox::Inbox;

use crate::child::{self, EventWriter, Liveness, StopCause};
use crate::wait::{self, Backoff, TickSchedule, WaitPolicy};

/// The agent process of follower `cfg.role`, computing with the law that
/// `make(scenario, index)` builds (the paper's controller in the `agent`
/// executable, a trivial one in the bench). Exit status: 0 stopped cleanly,
/// 1 error, 2 no launch configuration, 3 the plant is gone, 4 the
/// orchestrator is gone.
pub fn main<L: Law + Clone>(make: impl FnOnce(&Scenario, usize) -> L) -> ExitCode {
    let (cfg, mut events) = match child::start() {
        Ok(x) => x,
        Err(e) => {
            child::log("agent", &format!("cannot start: {e}"));
            return ExitCode::from(2);
        }
    };
    let index = match cfg.role {
        Role::Agent(i) => i as usize,
        Role::Plant => usize::MAX,
    };
    match run(&cfg, &mut events, make) {
        Ok(Exit::Clean) => ExitCode::SUCCESS,
        Ok(Exit::PlantGone) => {
            child::log(&agent_node_name(index), "the plant is gone: exiting");
            ExitCode::from(3)
        }
        Ok(Exit::OrchestratorGone) => ExitCode::from(4),
        Err(e) => {
            let message = format!("{e:#}");
            child::log(&agent_node_name(index), &message);
            events.send(&AgentEvent::Error {
                agent: index,
                message,
            });
            ExitCode::from(1)
        }
    }
}

enum Exit {
    Clean,
    PlantGone,
    OrchestratorGone,
}

fn exit_of(c: StopCause) -> Exit {
    match c {
        StopCause::PlantGone => Exit::PlantGone,
        StopCause::OrchestratorGone => Exit::OrchestratorGone,
        StopCause::Requested | StopCause::Signal => Exit::Clean,
    }
}

/// Realtime: wake up this long before the next world is due.
const REALTIME_WAKE_AHEAD: Duration = Duration::from_micros(200);

fn port_err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2 {what}: {e:?}")
}

/// One neighbour's estimate service and the samples received but not yet due.
struct Neighbour {
    id: usize,
    svc: services::PubSub<EstimateMsg>,
    sub: Subscriber<ipc::Service, EstimateMsg, ()>,
    link: LinkStaleness,
    /// Estimates that answer the current (or a later) world: held back until
    /// the next tick.
    held: std::collections::VecDeque<EstimateMsg>,
}

struct Ports {
    world_svc: services::PubSub<WorldMsg>,
    world: Subscriber<ipc::Service, WorldMsg, ()>,
    control: Subscriber<ipc::Service, ControlMsg, ()>,
    faults: Subscriber<ipc::Service, LinkFaultMsg, ()>,
    leader: Option<(
        services::PubSub<LeaderMsg>,
        Subscriber<ipc::Service, LeaderMsg, ()>,
    )>,
    neighbours: Vec<Neighbour>,
    estimate_svc: services::PubSub<EstimateMsg>,
    estimate: Publisher<ipc::Service, EstimateMsg, ()>,
    command_svc: services::PubSub<CommandMsg>,
    command: Publisher<ipc::Service, CommandMsg, ()>,
    status_svc: services::PubSub<StatusMsg>,
    status: Publisher<ipc::Service, StatusMsg, ()>,
    wake: Option<Listener<ipc::Service>>,
    report: AgentConnections,
}

fn open_ports(node: &Node<ipc::Service>, cfg: &LaunchConfig, i: usize) -> Result<Ports> {
    let sc = &cfg.scenario;
    let names = ServiceNames::new(&cfg.run.run_id, sc.n_followers());
    let me = agent_node_name(i);
    let port = PortName::new(&me).map_err(|e| port_err("port name", e))?;
    let mut subscribed = Vec::new();
    let mut published = Vec::new();

    let world_svc = services::world(node, &names)?;
    let world = world_svc
        .subscriber_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.world(), e))?;
    subscribed.push(names.world());
    let control_svc = services::control(node, &names)?;
    let control = control_svc
        .subscriber_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.control(), e))?;
    subscribed.push(names.control());
    let faults_svc = services::faults(node, &names)?;
    let faults = faults_svc
        .subscriber_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.faults(), e))?;
    subscribed.push(names.faults());
    // The leader service is opened only with a leader edge (a_i0 = 1).
    let leader = if sc.graph.has_leader_edge(i) {
        let svc = services::leader(node, &names)?;
        let sub = svc
            .subscriber_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.leader(), e))?;
        subscribed.push(names.leader());
        Some((svc, sub))
    } else {
        None
    };
    // Exactly the graph neighbours' estimates.
    let mut neighbours = Vec::new();
    for j in sc.graph.neighbours(i) {
        let svc = services::estimate(node, &names, j)?;
        let sub = svc
            .subscriber_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.estimate(j), e))?;
        subscribed.push(names.estimate(j));
        neighbours.push(Neighbour {
            id: j,
            svc,
            sub,
            link: LinkStaleness {
                from: j,
                to: i,
                ..Default::default()
            },
            held: std::collections::VecDeque::new(),
        });
    }
    let estimate_svc = services::estimate(node, &names, i)?;
    let estimate = estimate_svc
        .publisher_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.estimate(i), e))?;
    published.push(names.estimate(i));
    let command_svc = services::command(node, &names, i)?;
    let command = command_svc
        .publisher_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.command(i), e))?;
    published.push(names.command(i));
    let status_svc = services::status(node, &names)?;
    let status = status_svc
        .publisher_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.status(), e))?;
    published.push(names.status());
    let wake = if cfg.mode == Mode::Realtime {
        let svc = services::wake(node, &names)?;
        let l = svc
            .listener_builder()
            .create()
            .map_err(|e| port_err(&names.wake(), e))?;
        subscribed.push(names.wake());
        Some(l)
    } else {
        None
    };
    let report = AgentConnections {
        agent: i,
        pid: std::process::id(),
        world: true,
        leader: leader.is_some(),
        neighbour_estimates: neighbours.iter().map(|n| n.id).collect(),
        subscribed,
        published,
    };
    Ok(Ports {
        world_svc,
        world,
        control,
        faults,
        leader,
        neighbours,
        estimate_svc,
        estimate,
        command_svc,
        command,
        status_svc,
        status,
        wake,
        report,
    })
}

/// Every port sees its peers (publishers we read from exist, subscribers we
/// write to exist). A restarted agent joins a running swarm in which some
/// neighbours may be dead: it only needs the plant's side.
fn connected(p: &Ports, degree: usize, restart: bool) -> bool {
    let plant_side = p.world_svc.dynamic_config().number_of_publishers() >= 1
        && p.leader
            .as_ref()
            .is_none_or(|(s, _)| s.dynamic_config().number_of_publishers() >= 1)
        && p.command_svc.dynamic_config().number_of_subscribers() >= 1
        && p.status_svc.dynamic_config().number_of_subscribers() >= 1;
    plant_side
        && (restart
            || (p
                .neighbours
                .iter()
                .all(|n| n.svc.dynamic_config().number_of_publishers() >= 1)
                && p.estimate_svc.dynamic_config().number_of_subscribers() >= degree))
}

fn ready_msg(p: &Ports, i: usize) -> StatusMsg {
    let mut s = StatusMsg {
        kind: status::READY,
        agent: i as u32,
        pid: std::process::id(),
        leader: p.leader.is_some() as u32,
        n_neighbours: p.neighbours.len().min(MAX_FOLLOWERS) as u32,
        ..Default::default()
    };
    for (dst, n) in s.neighbours.iter_mut().zip(&p.neighbours) {
        *dst = n.id as u32;
    }
    s
}

/// The world sample being worked on, held and read in place in shared
/// memory (no 8 KB copy per tick; the plant writes only the used entries).
type WorldSample = iceoryx2::sample::Sample<ipc::Service, WorldMsg, ()>;

/// Newest world sample, if any (older ones are dropped: realtime lag).
/// Replacing the held sample releases the older one (at most two are
/// borrowed at a time, iceoryx2's default limit).
/// Take the newest world into `held`; true if there was one.
///
/// `next` (lockstep): the tick that must come next. The plant publishes
/// world k + 1 only once this agent's command of tick k is in, so once
/// world `next` is taken nothing newer can be queued and the loop stops
/// without a further, empty receive. Not after a stall (SIGSTOP, then
/// SIGCONT; `child::take_continued`): the plant went on without this agent,
/// and it reads on to the newest world.
fn newest_world(p: &Ports, held: &mut Option<WorldSample>, next: Option<u64>) -> Result<bool> {
    let mut got = false;
    while let Some(s) = p
        .world
        .receive()
        .map_err(|e| port_err("world receive", e))?
    {
        let is_next = next == Some(s.tick);
        *held = Some(s);
        got = true;
        if is_next && !child::take_continued() {
            break;
        }
    }
    Ok(got)
}

fn stop_received(p: &Ports) -> Result<bool> {
    let mut stop = false;
    while let Some(s) = p
        .control
        .receive()
        .map_err(|e| port_err("control receive", e))?
    {
        stop |= s.kind == control::STOP;
    }
    Ok(stop)
}

/// Live link faults from the plant into the inbox (only those into this agent act).
fn take_link_faults(p: &Ports, inbox: &mut Inbox) -> Result<()> {
    while let Some(m) = p
        .faults
        .receive()
        .map_err(|e| port_err("faults receive", e))?
    {
        let links = vec![(m.from as usize, m.to as usize)];
        let kind = match m.kind {
            ipc_types::link_kind::DELAY => FaultKind::Delay {
                links,
                ticks: m.delay_ticks.min(u64::from(u32::MAX)) as u32,
            },
            ipc_types::link_kind::DROP => FaultKind::Drop {
                links,
                probability: m.probability,
                seed: m.seed,
            },
            ipc_types::link_kind::PARTITION => FaultKind::Partition { links },
            _ => continue,
        };
        let end = (m.end_tick != u64::MAX).then_some(m.end_tick);
        inbox.add_fault(&kind, m.start_tick, end);
    }
    Ok(())
}

fn percentiles_us(mut v: Vec<u64>) -> Percentiles {
    if v.is_empty() {
        return Percentiles::default();
    }
    v.sort_unstable();
    let q = |x: f64| v[((v.len() - 1) as f64 * x).round() as usize] as f64 / 1000.0;
    Percentiles {
        count: v.len() as u64,
        mean: v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64 / 1000.0,
        p50: q(0.5),
        p90: q(0.9),
        p99: q(0.99),
        p999: q(0.999),
        max: *v.last().unwrap_or(&0) as f64 / 1000.0,
    }
}

fn run<L: Law + Clone>(
    cfg: &LaunchConfig,
    events: &mut EventWriter,
    make: impl FnOnce(&Scenario, usize) -> L,
) -> Result<Exit> {
    let Role::Agent(i) = cfg.role else {
        bail!("launched as {:?}, expected an agent role", cfg.role);
    };
    let i = i as usize;
    let sc = &cfg.scenario;
    let n = sc.n_followers();
    if i >= n || n > MAX_FOLLOWERS {
        bail!("agent index {i} with {n} followers (at most {MAX_FOLLOWERS})");
    }
    let me = agent_node_name(i);
    let iox = cfg.run.iox_config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(&me).map_err(|e| port_err("node name", e))?)
        .config(&iox)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| port_err("node", e))?;
    let ports = open_ports(&node, cfg, i)?;
    let mut live = Liveness::new(cfg);
    let mut held = match connect(cfg, &ports, &mut live, events, i)? {
        Ok(world) => Some(world),
        Err(exit) => return Ok(exit),
    };
    let mut agent = TickLoop::new(cfg, i, make(sc, i), ports, live);
    let exit = loop {
        let Some(world) = held.as_deref() else {
            bail!("no world sample held");
        };
        let (k, published_ns) = (world.tick, world.published_ns);
        agent.tick(world, events)?;
        if let Some(exit) = agent.wait_next(&mut held, k, published_ns)? {
            break exit;
        }
    };
    drop(held);
    agent.done(events);
    drop(agent);
    drop(node);
    Ok(exit)
}

/// Connect every port, announce readiness (repeated until tick 0 arrives;
/// the plant ignores duplicates), and wait for the first world. `Err`: the
/// run ended before it started.
fn connect(
    cfg: &LaunchConfig,
    ports: &Ports,
    live: &mut Liveness,
    events: &mut EventWriter,
    i: usize,
) -> Result<Result<WorldSample, Exit>> {
    let degree = ports.neighbours.len();
    let mut held: Option<WorldSample> = None;
    let mut announced = false;
    let mut last_ready: Option<Instant> = None;
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    let setup_timeout = Duration::from_secs(60);
    loop {
        // A restarted agent joins a running realtime swarm: the plant
        // accepts it on its READY, so announce before taking a world.
        if (!cfg.restart || last_ready.is_some()) && newest_world(ports, &mut held, None)? {
            if let Some(world) = held {
                return Ok(Ok(world));
            }
        }
        if stop_received(ports)? {
            return Ok(Err(Exit::Clean));
        }
        if let Err(c) = live.check() {
            return Ok(Err(exit_of(c)));
        }
        if connected(ports, degree, cfg.restart) {
            if !announced {
                let _ = ports.estimate.update_connections();
                let _ = ports.command.update_connections();
                events.send(&AgentEvent::Connected(ports.report.clone()));
                announced = true;
            }
            if last_ready.is_none_or(|t| t.elapsed() > Duration::from_millis(20)) {
                let _ = ports.status.send_copy(ready_msg(ports, i));
                last_ready = Some(Instant::now());
            }
        }
        if backoff.elapsed() > setup_timeout {
            bail!(
                "no world tick 0 after {} s (connected: {announced})",
                setup_timeout.as_secs()
            );
        }
        backoff.idle_sleep();
    }
}

/// One agent's tick loop: its ports, its follower (the shared rule) and its
/// diagnostics.
struct TickLoop<L> {
    i: usize,
    me: String,
    mode: Mode,
    ports: Ports,
    live: Liveness,
    follower: Follower<L>,
    avoidance: bool,
    neighbour_stale: u64,
    tick_len: Duration,
    obstacles: Vec<ObstacleState>,
    peers: Vec<FollowerState>,
    leader_latest: Option<LeaderMsg>,
    leader_reader: ipc_types::LeaderReader,
    /// `WorldMsg::faults_sent` when the faults queue was last read (a
    /// restarted agent reads whatever is queued at its first world).
    faults_seen: u32,
    last_tick: Option<u64>,
    schedule: TickSchedule,
    estimate_errors: u64,
    last_status: Instant,
    ticks: u64,
    delay_ns: Vec<u64>,
    step_ns: Vec<u64>,
}

impl<L: Law + Clone> TickLoop<L> {
    fn new(cfg: &LaunchConfig, i: usize, law: L, ports: Ports, live: Liveness) -> Self {
        let sc = &cfg.scenario;
        let samples = sc.ticks().min(4_000_000) as usize;
        Self {
            i,
            me: agent_node_name(i),
            mode: cfg.mode,
            ports,
            live,
            follower: Follower::new(sc, i, law),
            avoidance: sc.safety.follower_avoidance,
            neighbour_stale: u64::from(sc.runtime.neighbour_stale_ticks),
            tick_len: Duration::from_secs_f64(sc.dt),
            obstacles: Vec::with_capacity(ipc_types::MAX_OBSTACLES),
            peers: Vec::with_capacity(sc.n_followers()),
            leader_latest: None,
            leader_reader: ipc_types::LeaderReader::default(),
            faults_seen: u32::MAX,
            last_tick: None,
            schedule: TickSchedule::new(Duration::from_secs_f64(sc.dt)),
            estimate_errors: 0,
            last_status: Instant::now(),
            ticks: 0,
            delay_ns: Vec::with_capacity(samples),
            step_ns: Vec::with_capacity(samples),
        }
    }

    /// World tick k: take in the leader, live link faults and neighbour
    /// estimates, step the follower, publish its estimate, then its command.
    fn tick(&mut self, world: &WorldMsg, events: &mut EventWriter) -> Result<()> {
        let k = world.tick;
        if self.last_tick.is_some_and(|l| k <= l) {
            bail!("world tick {k} after tick {:?}", self.last_tick);
        }
        self.last_tick = Some(k);
        let started = Instant::now();
        if self.delay_ns.len() < self.delay_ns.capacity() {
            self.delay_ns
                .push(wait::monotonic_ns().saturating_sub(world.published_ns));
        }
        let leader = self.read_leader(k)?;
        // Live link faults first (the plant sent them before this world;
        // the world counts them, so the queue is read only when one came).
        if world.faults_sent != self.faults_seen {
            self.faults_seen = world.faults_sent;
            take_link_faults(&self.ports, self.follower.inbox())?;
        }
        self.read_estimates(k);
        if k > 0 {
            self.count_link_ages(k);
        }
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
        let mut estimate = EstimateMsg {
            tick: sent.stamp,
            agent: self.i as u32,
            chi: sent.chi.into(),
            zeta: sent.zeta.into(),
            ..EstimateMsg::default()
        };
        estimate.set_world_tick(k);
        self.ports
            .estimate
            .send_copy(estimate)
            .map_err(|e| port_err("estimate send", e))?;
        let elapsed = started.elapsed().as_nanos() as u64;
        let command = CommandMsg {
            flags: if sent.stale { command_flags::STALE } else { 0 },
            cpu: wait::current_cpu_tag(),
            step_ns: elapsed,
            ..CommandMsg::carrying(sent.stamp, self.i, &sent.report)
        };
        self.ports
            .command
            .send_copy(command)
            .map_err(|e| port_err("command send", e))?;
        if self.step_ns.len() < self.step_ns.capacity() {
            self.step_ns.push(elapsed);
        }
        self.ticks += 1;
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
        let Some((_, sub)) = &self.ports.leader else {
            return Ok(None);
        };
        let latest = &mut self.leader_latest;
        self.leader_reader.read(
            k,
            || {
                sub.receive()
                    .map(|s| s.map(|s| *s))
                    .map_err(|e| port_err("leader receive", e))
            },
            |l| *latest = Some(l),
        )?;
        Ok(self.leader_latest.as_ref().map(LeaderState::from))
    }

    /// Everything that arrived from the neighbours goes into the inbox.
    /// Only estimates sent for an older world count (one-tick delay, as in
    /// the reference), whatever tick they claim; later ones are held back.
    /// A neighbour that died (or is being cleaned up) can make a receive
    /// fail: that link is silent, not this agent's failure.
    fn read_estimates(&mut self, k: u64) {
        let inbox = self.follower.inbox();
        for nb in &mut self.ports.neighbours {
            while nb.held.front().is_some_and(|e| e.answers_before(k)) {
                if let Some(e) = nb.held.pop_front() {
                    inbox.receive(nb.id, e.tick, V3::from(e.chi), V3::from(e.zeta));
                }
            }
            loop {
                match nb.sub.receive() {
                    Ok(Some(s)) => {
                        if s.agent as usize != nb.id {
                            continue;
                        }
                        if nb.held.is_empty() && s.answers_before(k) {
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
                            child::log(&self.me, &format!("estimate/{} receive: {e:?}", nb.id));
                        }
                        break;
                    }
                }
            }
        }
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
        events.send(&AgentEvent::Status {
            agent: self.i,
            tick: k,
            links,
        });
    }

    /// Wait for the world after tick `k` into `held`; `Some`: the run is over.
    /// Realtime: sleep until shortly before it is due (keyed to the
    /// plant's schedule, world k+1 due at t0 + (k+1)·dt estimated from the
    /// publish stamps, not to when this agent happened to get world k),
    /// then poll, then block on the plant's wake-up event.
    fn wait_next(
        &mut self,
        held: &mut Option<WorldSample>,
        k: u64,
        published_ns: u64,
    ) -> Result<Option<Exit>> {
        if self.mode == Mode::Realtime {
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
        let next = (self.mode == Mode::Lockstep).then_some(k + 1);
        let policy = match self.mode {
            Mode::Lockstep => WaitPolicy::LOCKSTEP,
            Mode::Realtime => WaitPolicy::REALTIME_AGENT,
        };
        let mut backoff = Backoff::new(policy);
        if next.is_some() {
            // Lockstep: world k+1 needs this command first, so a poll now
            // finds nothing; hand the core to a peer before the first poll
            // (returns at once when no other process wants this core).
            wait::yield_now();
        }
        loop {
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
            match &self.ports.wake {
                Some(l) => backoff.idle(|nap| {
                    let _ = l.timed_wait(|_| {}, nap);
                }),
                None => backoff.idle_sleep(),
            }
        }
    }

    /// The agent's final report.
    fn done(&mut self, events: &mut EventWriter) {
        let st = self.follower.inbox().stats();
        events.send(&AgentEvent::Done {
            agent: self.i,
            ticks: self.ticks,
            links: self.ports.neighbours.iter().map(|n| n.link).collect(),
            step_us: percentiles_us(std::mem::take(&mut self.step_ns)),
            world_delay_us: percentiles_us(std::mem::take(&mut self.delay_ns)),
            inbox: InboxCounts {
                received: st.received,
                dropped_by_fault: st.dropped_by_fault,
                delayed_by_fault: st.delayed_by_fault,
                rejected: st.rejected,
            },
        });
    }
}
