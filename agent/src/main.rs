//! The `agent` process: one follower's controller in a multi-process run.
//!
//! Started by `orchestrator up` with a [`ipc_types::LaunchConfig`] on stdin.
//! The communication graph is the wiring: the agent subscribes to the world,
//! to the leader service only if it has a leader edge (a_i0 = 1), and to
//! exactly its graph neighbours' estimate services; it publishes its own
//! estimate (χ_i, ς_i) and its command.
//!
//! On world tick k it builds the controller input exactly as the in-process
//! reference does (`orchestrator::inprocess`): own p, v from the world; the
//! leader of tick k if linked; each neighbour's estimate of tick k−1 (sorted
//! by id; a neighbour whose newest estimate is older than
//! `runtime.neighbour_stale_ticks` ticks is left out); every obstacle (id =
//! index) and, with follower avoidance, every other follower (the controller
//! applies the sensing radius itself). It then publishes its estimate, then its command
//! (the plant only publishes tick k+1 after every command of tick k, so in
//! lockstep each neighbour's tick-k estimate is already delivered when tick
//! k+1 arrives: the run is deterministic).
//!
//! Faults, as in the in-process reference:
//! - a scripted `corrupt` fault of this follower: for ticks in [start, end)
//!   the agent sends what [`agent::corrupt_output`] makes of its output
//!   (NaN, a command 10× outside U, or messages stamped tick 0);
//! - link faults act in the [`agent::inbox::Inbox`]: the scenario's from the
//!   start, live ones (`<run>/faults`, published by the plant before the
//!   world of their first tick) when they arrive;
//! - after a stall (SIGSTOP/SIGCONT) the agent takes only the newest world
//!   and publishes nothing for the ticks it missed;
//! - a restarted agent (`LaunchConfig::restart`) starts fresh (controller and
//!   inbox re-initialised) at the tick the plant publishes next;
//! - a follower without a leader edge whose every neighbour is silent says
//!   so in the run's log ([`AgentEvent::Note`]) and keeps predicting with its
//!   own estimate.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use agent::{
    AgentInput, Controller, LeaderView, NeighbourEstimate, ObstacleView, PeerView, QpStatus, V3,
};
use anyhow::{bail, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::child::{self, EventWriter, Liveness, StopCause};
use ipc_types::wait::{Backoff, WaitPolicy};
use ipc_types::{
    agent_node_name, command_flags, control, services, status, AgentConnections, AgentEvent,
    CommandMsg, ControlMsg, EstimateMsg, InboxCounts, LaunchConfig, LeaderMsg, LinkAge,
    LinkFaultMsg, LinkStaleness, Percentiles, QpCode, Role, RunNote, ServiceNames, StatusMsg,
    WorldMsg, MAX_FOLLOWERS,
};
use scenario::Mode;
use scenario::{Corruption, FaultKind};

fn main() -> ExitCode {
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
    match run(&cfg, &mut events) {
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
fn take_link_faults(p: &Ports, inbox: &mut agent::inbox::Inbox) -> Result<()> {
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

/// The scripted corruption of follower `i` in effect at tick `k`, if any.
fn corruption_at(schedule: &[(u64, u64, Corruption)], k: u64) -> Option<Corruption> {
    schedule
        .iter()
        .find(|(s, e, _)| *s <= k && k < *e)
        .map(|(_, _, how)| *how)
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

fn run(cfg: &LaunchConfig, events: &mut EventWriter) -> Result<Exit> {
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
    let mut ports = open_ports(&node, cfg, i)?;
    let mut controller = Controller::new(sc, i);
    let mut live = Liveness::new(cfg);
    let degree = ports.neighbours.len();

    // ---- connect, announce, wait for tick 0 -----------------------------------
    let mut held: Option<WorldSample> = None;
    let mut announced = false;
    let mut last_ready: Option<Instant> = None;
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    let setup_timeout = Duration::from_secs(60);
    loop {
        // A restarted agent joins a running realtime swarm: the plant
        // accepts it on its READY, so announce before taking a world.
        if (!cfg.restart || last_ready.is_some()) && newest_world(&ports, &mut held, None)? {
            break;
        }
        if stop_received(&ports)? {
            return Ok(Exit::Clean);
        }
        if let Err(c) = live.check() {
            return Ok(exit_of(c));
        }
        if connected(&ports, degree, cfg.restart) {
            if !announced {
                let _ = ports.estimate.update_connections();
                let _ = ports.command.update_connections();
                events.send(&AgentEvent::Connected(ports.report.clone()));
                announced = true;
            }
            // Repeated until tick 0 arrives (the plant ignores duplicates).
            if last_ready.is_none_or(|t| t.elapsed() > Duration::from_millis(20)) {
                let _ = ports.status.send_copy(ready_msg(&ports, i));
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

    // ---- tick loop ---------------------------------------------------------------
    let neighbour_stale = u64::from(sc.runtime.neighbour_stale_ticks);
    let avoidance = sc.safety.follower_avoidance;
    let tick_len = Duration::from_secs_f64(sc.dt);
    let policy = match cfg.mode {
        Mode::Lockstep => WaitPolicy::LOCKSTEP,
        Mode::Realtime => WaitPolicy::REALTIME_AGENT,
    };
    let mut nb_buf: Vec<NeighbourEstimate> = Vec::with_capacity(degree);
    let mut inbox = agent::inbox::Inbox::new(sc, i);
    let leader_edge = sc.graph.has_leader_edge(i);
    let u_max = V3::from(sc.safety.u_max);
    let corrupt: Vec<(u64, u64, Corruption)> = sc
        .faults
        .iter()
        .filter_map(|f| match f.kind {
            FaultKind::Corrupt { agent, how } if agent == i => {
                Some((f.start_tick, f.end_tick.unwrap_or(u64::MAX), how))
            }
            _ => None,
        })
        .collect();
    let mut cut_off = false;
    let mut estimate_errors = 0u64;
    let mut last_status = Instant::now();
    let mut all_obstacles: Vec<ObstacleView> = Vec::with_capacity(ipc_types::MAX_OBSTACLES);
    let mut all_peers: Vec<PeerView> = Vec::with_capacity(n);
    let mut leader_latest: Option<LeaderMsg> = None;
    let mut leader_reader = ipc_types::LeaderReader::default();
    let mut delay_ns: Vec<u64> = Vec::with_capacity(sc.ticks().min(4_000_000) as usize);
    let mut step_ns: Vec<u64> = Vec::with_capacity(sc.ticks().min(4_000_000) as usize);
    let mut ticks = 0u64;
    let mut schedule = ipc_types::wait::TickSchedule::new(tick_len);
    let mut last_tick: Option<u64> = None;
    // `WorldMsg::faults_sent` when the faults queue was last read (a
    // restarted agent reads whatever is queued at its first world).
    let mut faults_seen = u32::MAX;
    let exit = 'ticks: loop {
        let Some(world) = held.as_deref() else {
            bail!("no world sample held");
        };
        let k = world.tick;
        if last_tick.is_some_and(|l| k <= l) {
            bail!("world tick {k} after tick {last_tick:?}");
        }
        last_tick = Some(k);
        let started = Instant::now();
        if delay_ns.len() < delay_ns.capacity() {
            delay_ns.push(ipc_types::wait::monotonic_ns().saturating_sub(world.published_ns));
        }

        // Leader of tick k (published before the world), only with a leader
        // edge: up to tick k, no further (`ipc_types::LeaderReader`).
        let leader = match &ports.leader {
            Some((_, sub)) => {
                leader_reader.read(
                    k,
                    || {
                        sub.receive()
                            .map(|s| s.map(|s| *s))
                            .map_err(|e| port_err("leader receive", e))
                    },
                    |l| leader_latest = Some(l),
                )?;
                leader_latest.map(|l| LeaderView {
                    p: V3::from(l.p),
                    v: V3::from(l.v),
                })
            }
            None => None,
        };

        // Live link faults first (the plant sent them before this world;
        // the world counts them, so the queue is read only when one came).
        if world.faults_sent != faults_seen {
            faults_seen = world.faults_sent;
            take_link_faults(&ports, &mut inbox)?;
        }

        // Neighbours' estimates: everything that arrived goes into the
        // inbox (the same `agent::inbox::Inbox` as in-process: one-tick
        // delay, link faults, staleness rule); it yields the usable ones
        // of tick k, sorted by id.
        // A neighbour that died (or is being cleaned up) can make a
        // receive fail: that link is silent, not this agent's failure.
        // Only estimates sent for an older world count (one-tick delay,
        // as in the reference), whatever tick they claim.
        for nb in &mut ports.neighbours {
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
                        estimate_errors += 1;
                        if estimate_errors.is_power_of_two() {
                            child::log(&me, &format!("estimate/{} receive: {e:?}", nb.id));
                        }
                        break;
                    }
                }
            }
        }
        nb_buf.clear();
        nb_buf.extend_from_slice(inbox.current(k));
        let stale = nb_buf.len() < degree;
        // Cut off from every path to the leader (the same rule and words
        // as orchestrator::inprocess): keeps predicting with its own estimate.
        let lost = k > 0 && !leader_edge && nb_buf.is_empty() && degree > 0;
        if lost != cut_off {
            let text = if lost {
                format!(
                        "t={:.3} follower {}: no path to the leader (every neighbour silent); predicting with its own estimate",
                        world.t,
                        i + 1
                    )
            } else {
                format!(
                    "t={:.3} follower {}: hears a neighbour again",
                    world.t,
                    i + 1
                )
            };
            events.send(&AgentEvent::Note {
                agent: i,
                note: RunNote {
                    tick: k,
                    order: i + 1,
                    text,
                },
            });
        }
        cut_off = lost;
        if k > 0 {
            for (nb, age) in ports.neighbours.iter_mut().zip(inbox.ages(k)) {
                match age {
                    Some(a) if a <= neighbour_stale => {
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

        let me_state = match world.followers().get(i) {
            Some(s) => *s,
            None => bail!("world of tick {k} has {} followers", world.n_followers),
        };
        let p = V3::from(me_state.p);
        let v = V3::from(me_state.v);
        all_obstacles.clear();
        all_obstacles.extend(
            world
                .obstacles()
                .iter()
                .enumerate()
                .map(|(id, o)| ObstacleView {
                    id,
                    p: V3::from(o.p),
                    v: V3::from(o.v),
                    a: V3::from(o.a),
                    radius: o.radius,
                }),
        );
        // Every obstacle and peer: the controller applies the sensing radius
        // itself (exactly like orchestrator::inprocess).
        all_peers.clear();
        if avoidance {
            all_peers.extend(
                world
                    .followers()
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(id, f)| PeerView {
                        id,
                        p: V3::from(f.p),
                        v: V3::from(f.v),
                    }),
            );
        }
        let input = AgentInput {
            tick: k,
            t: world.t,
            p,
            v,
            leader,
            neighbours: &nb_buf,
            obstacles: &all_obstacles,
            peers: &all_peers,
        };
        let out = controller.step(&input);
        // A scripted corruption replaces what is sent (the reference's rule).
        let (cmd, stamp, chi, zeta) = match corruption_at(&corrupt, k) {
            Some(how) => agent::corrupt_output(how, k, &out, &u_max),
            None => (Some(out.u), k, out.chi, out.zeta),
        };

        // Estimate first, then the command (the plant's tick k+1 then implies
        // this estimate is delivered).
        ports
            .estimate
            .send_copy(EstimateMsg {
                tick: stamp,
                agent: i as u32,
                world_tick: k as u32,
                chi: chi.into(),
                zeta: zeta.into(),
            })
            .map_err(|e| port_err("estimate send", e))?;
        let elapsed = started.elapsed().as_nanos() as u64;
        let qp_status = match out.qp.status {
            QpStatus::Disabled => QpCode::Disabled,
            QpStatus::Skipped => QpCode::Skipped,
            QpStatus::Solved => QpCode::Solved,
            QpStatus::Relaxed => QpCode::Relaxed,
            QpStatus::Failed => QpCode::Failed,
        };
        ports
            .command
            .send_copy(CommandMsg {
                tick: stamp,
                agent: i as u32,
                qp_status: qp_status as u32,
                u: cmd.unwrap_or(out.u).into(),
                u_nominal: out.u_nominal.into(),
                chi: out.chi.into(),
                zeta: out.zeta.into(),
                theta_hat: out.theta_hat.into(),
                solve_us: out.qp.solve_us,
                active_rows: out.qp.active_rows,
                rows: out.qp.rows,
                flags: if stale { command_flags::STALE } else { 0 },
                cpu: ipc_types::wait::current_cpu_tag(),
                step_ns: elapsed,
            })
            .map_err(|e| port_err("command send", e))?;
        if step_ns.len() < step_ns.capacity() {
            step_ns.push(elapsed);
        }
        ticks += 1;
        if ticks.is_multiple_of(32) && last_status.elapsed() >= Duration::from_millis(100) {
            last_status = Instant::now();
            let ages = inbox.ages(k);
            events.send(&AgentEvent::Status {
                agent: i,
                tick: k,
                links: ports
                    .neighbours
                    .iter()
                    .zip(ages)
                    .map(|(nb, age)| LinkAge {
                        from: nb.id,
                        to: i,
                        age_ticks: age,
                        silent: age.is_none_or(|a| a > neighbour_stale),
                    })
                    .collect(),
            });
        }

        // Wait for the next world. Realtime: sleep until shortly before
        // it is due (one tick after this one arrived), then poll, then
        // block on the plant's wake-up event.
        // The wake-up is keyed to the plant's schedule (world k+1 due at
        // t0 + (k+1)·dt, estimated from the publish stamps), not to when
        // this agent happened to get world k.
        if cfg.mode == Mode::Realtime {
            schedule.observe(k, world.published_ns);
            let wake_ns = schedule
                .due_ns(k + 1)
                .map(|d| d.saturating_sub(REALTIME_WAKE_AHEAD.as_nanos() as u64));
            if let Some(w) = wake_ns {
                // Never sleep past a full tick from now (a bad stamp must
                // not make the agent miss ticks).
                let cap = ipc_types::wait::monotonic_ns() + tick_len.as_nanos() as u64;
                ipc_types::wait::sleep_until_monotonic_ns(w.min(cap));
            }
        }
        let next = (cfg.mode == Mode::Lockstep).then_some(k + 1);
        let mut backoff = Backoff::new(policy);
        if next.is_some() {
            // Lockstep: world k+1 needs this command first, so a poll now
            // finds nothing; hand the core to a peer before the first poll
            // (returns at once when no other process wants this core).
            ipc_types::wait::yield_now();
        }
        loop {
            if newest_world(&ports, &mut held, next)? {
                break;
            }
            if backoff.polls() % 16 == 15 && stop_received(&ports)? {
                break 'ticks Exit::Clean;
            }
            if let Err(c) = live.check() {
                // The plant's stop may be waiting: a clean end, not a loss.
                if stop_received(&ports)? {
                    break 'ticks Exit::Clean;
                }
                break 'ticks exit_of(c);
            }
            match &ports.wake {
                Some(l) => backoff.idle(|nap| {
                    let _ = l.timed_wait(|_| {}, nap);
                }),
                None => backoff.idle_sleep(),
            }
        }
    };
    events.send(&AgentEvent::Done {
        agent: i,
        ticks,
        links: ports.neighbours.iter().map(|n| n.link).collect(),
        step_us: percentiles_us(step_ns),
        world_delay_us: percentiles_us(delay_ns),
        inbox: {
            let st = inbox.stats();
            InboxCounts {
                received: st.received,
                dropped_by_fault: st.dropped_by_fault,
                delayed_by_fault: st.delayed_by_fault,
                rejected: st.rejected,
            }
        },
    });
    drop(held);
    drop(ports);
    drop(node);
    Ok(exit)
}
