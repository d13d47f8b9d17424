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

mod ports;
mod tick;

use std::process::ExitCode;
use std::time::{Duration, Instant};

use ::control::Law;
use anyhow::{bail, Result};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{
    agent_node_name, AgentEvent, LaunchConfig, LawChoice, Percentiles, Role, MAX_FOLLOWERS,
};
use scenario::Scenario;

use crate::child::{self, EventWriter, Liveness, StopCause};
use crate::wait::{Backoff, WaitPolicy};
use ports::{connected, newest_world, open_ports, stop_received, Ports, WorldSample};
use tick::TickLoop;

/// The agent process of follower `cfg.role`, computing with the law its
/// launch configuration names (`LaunchConfig::law`: the paper's controller,
/// or the bench's trivial one). Exit status: 0 stopped cleanly, 1 error,
/// 2 no launch configuration, 3 the plant is gone, 4 the orchestrator is
/// gone.
pub fn main() -> ExitCode {
    let (cfg, mut events) = match child::start() {
        Ok(x) => x,
        Err(e) => {
            tracing::error!("cannot start: {e}");
            return ExitCode::from(2);
        }
    };
    let index = match cfg.role {
        Role::Agent(i) => i as usize,
        Role::Plant | Role::Bridge => usize::MAX,
    };
    let result = match cfg.law {
        LawChoice::Paper => run(&cfg, &mut events, ::control::Controller::new),
        LawChoice::Trivial => run(&cfg, &mut events, ::control::trivial::Trivial::new),
    };
    match result {
        Ok(Exit::Clean) => ExitCode::SUCCESS,
        Ok(Exit::PlantGone) => {
            tracing::warn!("the plant is gone: exiting");
            ExitCode::from(3)
        }
        Ok(Exit::OrchestratorGone) => ExitCode::from(4),
        Err(e) => {
            let message = format!("{e:#}");
            tracing::error!("{message}");
            events.send(&AgentEvent::Error {
                agent: index,
                message,
            });
            ExitCode::from(1)
        }
    }
}

pub(crate) enum Exit {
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

fn port_err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2 {what}: {e:?}")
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
    let iox = if cfg.restart {
        cfg.run.iox_config_replacing()?
    } else {
        cfg.run.iox_config()?
    };
    let node = NodeBuilder::new()
        .name(&NodeName::new(&me).map_err(|e| port_err("node name", e))?)
        .config(&iox)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| port_err("node", e))?;
    let mut ports = open_ports(&node, cfg, i)?;
    let mut live = Liveness::new(cfg);
    let mut held = match connect(cfg, &mut ports, &mut live, events)? {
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

/// Connect every port, report them to the orchestrator (which tells the
/// plant: that is this agent's readiness), and wait for the first world
/// at which the plant has announced this agent's estimate publisher (it is
/// admitted; every neighbour's is known from then on). `Err`: the run
/// ended before it started.
fn connect(
    cfg: &LaunchConfig,
    ports: &mut Ports,
    live: &mut Liveness,
    events: &mut EventWriter,
) -> Result<Result<WorldSample, Exit>> {
    let degree = ports.neighbours.len();
    let mut held: Option<WorldSample> = None;
    let mut announced = false;
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    let setup_timeout = Duration::from_secs(60);
    let started = Instant::now();
    loop {
        // Read before the polls: a world published after them moves it,
        // and the sleep below returns at once.
        let seen = ports.bell.tick().current();
        // A restarted agent joins a running realtime swarm: worlds before
        // its admission are skipped.
        if announced {
            ports.connect_subscribers();
        }
        if announced && newest_world(ports, &mut held, None)? {
            if let Some(world) = held.as_deref() {
                ports.take_peers(world.peers_sent)?;
            }
            if ports.admitted {
                if let Some(world) = held {
                    return Ok(Ok(world));
                }
            }
        }
        if stop_received(ports)? {
            return Ok(Err(Exit::Clean));
        }
        if let Err(c) = live.check() {
            return Ok(Err(exit_of(c)));
        }
        if !announced && connected(ports, degree, cfg.restart) {
            let _ = ports.estimate.update_connections();
            let _ = ports.command.update_connections();
            events.send(&AgentEvent::Connected(ports.report.clone()));
            announced = true;
            // The tick loop's policy now, not at the first world: an agent
            // still under the normal policy then waits for the cores behind
            // the plant and the agents that already run under SCHED_RR, and
            // the first world of a 64-agent run reached the last agents
            // 0.18-0.5 s late (now 2-5 ms). From here the agent sleeps on
            // the tick bell, which the plant rings after each world: the
            // announced swarm leaves the cores to the agents still setting
            // up and to the orchestrator starting them.
            child::enter_tick_loop(cfg);
            backoff = Backoff::new(WaitPolicy::ANNOUNCED);
        }
        if started.elapsed() > setup_timeout {
            bail!(
                "no world tick 0 after {} s (connected: {announced})",
                setup_timeout.as_secs()
            );
        }
        if announced {
            let bell = &ports.bell;
            backoff.idle(|nap| bell.tick().wait(seen, nap));
        } else {
            backoff.idle_sleep();
        }
    }
}
