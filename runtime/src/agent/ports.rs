//! The agent's iceoryx2 ports: exactly the services its graph position
//! needs, readiness, and the receives of the world, stop and live link
//! faults.

use anyhow::Result;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::{
    agent_node_name, control, services, status, AgentConnections, CommandMsg, ControlMsg,
    EstimateMsg, LaunchConfig, LeaderMsg, LinkFaultMsg, LinkStaleness, ServiceNames, StatusMsg,
    WorldMsg, MAX_FOLLOWERS,
};
use scenario::{FaultKind, Mode};
use swarm::inbox::Inbox;

use super::port_err;
use crate::child;

/// One neighbour's estimate service and the samples received but not yet due.
pub(super) struct Neighbour {
    pub(super) id: usize,
    pub(super) svc: services::PubSub<EstimateMsg>,
    pub(super) sub: Subscriber<ipc::Service, EstimateMsg, ()>,
    pub(super) link: LinkStaleness,
    /// Estimates that answer the current (or a later) world: held back until
    /// the next tick.
    pub(super) held: std::collections::VecDeque<EstimateMsg>,
}

pub(super) struct Ports {
    pub(super) world_svc: services::PubSub<WorldMsg>,
    pub(super) world: Subscriber<ipc::Service, WorldMsg, ()>,
    pub(super) control: Subscriber<ipc::Service, ControlMsg, ()>,
    pub(super) faults: Subscriber<ipc::Service, LinkFaultMsg, ()>,
    pub(super) leader: Option<(
        services::PubSub<LeaderMsg>,
        Subscriber<ipc::Service, LeaderMsg, ()>,
    )>,
    pub(super) neighbours: Vec<Neighbour>,
    pub(super) estimate_svc: services::PubSub<EstimateMsg>,
    pub(super) estimate: Publisher<ipc::Service, EstimateMsg, ()>,
    pub(super) command_svc: services::PubSub<CommandMsg>,
    pub(super) command: Publisher<ipc::Service, CommandMsg, ()>,
    pub(super) status_svc: services::PubSub<StatusMsg>,
    pub(super) status: Publisher<ipc::Service, StatusMsg, ()>,
    pub(super) wake: Option<Listener<ipc::Service>>,
    pub(super) report: AgentConnections,
}

pub(super) fn open_ports(node: &Node<ipc::Service>, cfg: &LaunchConfig, i: usize) -> Result<Ports> {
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
pub(super) fn connected(p: &Ports, degree: usize, restart: bool) -> bool {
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

pub(super) fn ready_msg(p: &Ports, i: usize) -> StatusMsg {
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
pub(super) type WorldSample = iceoryx2::sample::Sample<ipc::Service, WorldMsg, ()>;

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
pub(super) fn newest_world(
    p: &Ports,
    held: &mut Option<WorldSample>,
    next: Option<u64>,
) -> Result<bool> {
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

pub(super) fn stop_received(p: &Ports) -> Result<bool> {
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
pub(super) fn take_link_faults(p: &Ports, inbox: &mut Inbox) -> Result<()> {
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
