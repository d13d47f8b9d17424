//! The agent's iceoryx2 ports: exactly the services its graph position
//! needs, and the receives of the world, stop, live link faults and peer
//! announcements. Every receive accepts a sample only from the publisher
//! it was told of ([`ipc_types::trust`]): the plant's from the launch
//! configuration, a neighbour's estimate publisher from the plant's
//! announcements on `<run>/peers`; anything else is dropped and recorded.

use std::cell::RefCell;

use anyhow::Result;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{
    agent_node_name, control, services, services::RunNames, AgentConnections, AgentPorts,
    CommandMsg, ControlMsg, EstimateMsg, Intrusion, Intrusions, LaunchConfig, LeaderMsg,
    LinkFaultMsg, LinkStaleness, PeerMsg, PlantPorts, PortId, ServiceNames, WorldMsg,
};
use scenario::FaultKind;
use swarm::inbox::Inbox;

use super::port_err;
use crate::child;

/// One neighbour's estimate service and the samples received but not yet due.
pub(super) struct Neighbour {
    pub(super) id: usize,
    pub(super) svc: services::PubSub<EstimateMsg>,
    pub(super) sub: Subscriber<ipc::Service, EstimateMsg, ()>,
    pub(super) link: LinkStaleness,
    /// Its estimate publisher, as the plant announced it (None: not yet).
    pub(super) accepted: Option<PortId>,
    /// `<run>/estimate/<id>`.
    pub(super) name: String,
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
    peers: Subscriber<ipc::Service, PeerMsg, ()>,
    /// `WorldMsg::peers_sent` when the peers queue was last read.
    pub(super) peers_seen: u32,
    /// The plant has announced this agent's own estimate publisher: it
    /// is part of the swarm (its neighbours accept its estimates).
    pub(super) admitted: bool,
    /// The tick bell of this host ([`ipc_types::bell`]): the plant's, or
    /// on a joining host its bridge's.
    pub(super) bell: ipc_types::bell::Bell,
    pub(super) report: AgentConnections,
    pub(super) gate: Gate,
}

/// What the receives check each sample's sender against, and what they dropped.
pub(super) struct Gate {
    /// The only publishers accepted on the plant's services.
    plant: PlantPorts,
    names: ServiceNames,
    me: String,
    /// The tick of the newest world taken (when an intrusion was seen).
    pub(super) tick: std::cell::Cell<u64>,
    /// Samples dropped because of their sender, and the records not yet reported.
    intrusions: RefCell<(Intrusions, Vec<Intrusion>)>,
}

pub(super) fn open_ports(node: &Node<ipc::Service>, cfg: &LaunchConfig, i: usize) -> Result<Ports> {
    let sc = &cfg.scenario;
    let names = ServiceNames::for_scenario(&cfg.run.run_id, sc);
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
    let peers = services::peers(node, &names)?
        .subscriber_builder()
        .name(&port)
        .create()
        .map_err(|e| port_err(&names.peers(), e))?;
    subscribed.push(names.peers());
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
            accepted: None,
            name: names.estimate(j),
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
    let bell = ipc_types::bell::Bell::open(&cfg.run.iox_root)?;
    let report = AgentConnections {
        agent: i,
        pid: std::process::id(),
        ports: AgentPorts {
            estimate: PortId::of(estimate.id()),
            command: PortId::of(command.id()),
        },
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
        peers,
        peers_seen: u32::MAX,
        admitted: false,
        bell,
        report,
        gate: Gate {
            plant: cfg.plant_ports,
            names,
            me,
            tick: std::cell::Cell::new(0),
            intrusions: RefCell::new((Intrusions::default(), Vec::new())),
        },
    })
}

impl Gate {
    /// Drop-and-record a sample on `service` from `from` (never an accepted one).
    #[cold]
    fn intruded(&self, service: &str, from: PortId) {
        let mut x = self.intrusions.borrow_mut();
        if let Some(new) = x.0.record(service, from, &self.me, self.tick.get()) {
            tracing::warn!(
                "intrusion: dropped a sample on {service} from publisher {}",
                new.publisher
            );
            x.1.push(new);
        }
    }

    /// Intrusions first seen since the last call (to report at once).
    pub(super) fn new_intrusions(&self) -> Vec<Intrusion> {
        std::mem::take(&mut self.intrusions.borrow_mut().1)
    }

    /// Every intrusion, with its final count.
    pub(super) fn intrusions(&self) -> Vec<Intrusion> {
        self.intrusions.borrow().0.list().to_vec()
    }

    /// Is this sample's sender `expected`? If not, it is recorded as an
    /// intrusion on `service` (its name made only then).
    #[inline]
    fn sent_by(
        &self,
        origin: iceoryx2::identifiers::UniquePublisherId,
        expected: PortId,
        service: impl FnOnce(&RunNames) -> String,
    ) -> bool {
        let from = PortId::of(origin);
        if from == expected {
            return true;
        }
        self.intruded(&service(&self.names), from);
        false
    }
}

impl Ports {
    /// Set-up, once announced: connect every subscriber to the publishers
    /// there are now (cheap when none came or went). Otherwise iceoryx2
    /// connects them at the first receive, inside tick 0.
    pub(super) fn connect_subscribers(&self) {
        let mut results = vec![
            self.world.update_connections(),
            self.control.update_connections(),
            self.faults.update_connections(),
            self.peers.update_connections(),
        ];
        if let Some((_, l)) = &self.leader {
            results.push(l.update_connections());
        }
        results.extend(self.neighbours.iter().map(|n| n.sub.update_connections()));
        for r in results {
            if let Err(e) = r {
                // The first receive tries again.
                tracing::debug!("connecting a subscriber before tick 0: {e:?}");
            }
        }
    }

    /// The leader's next sample of the plant (others are dropped).
    pub(super) fn next_leader(&self) -> Result<Option<LeaderMsg>> {
        let Some((_, sub)) = &self.leader else {
            return Ok(None);
        };
        while let Some(s) = sub.receive().map_err(|e| port_err("leader receive", e))? {
            if self
                .gate
                .sent_by(s.origin(), self.gate.plant.leader, RunNames::leader)
            {
                return Ok(Some(*s));
            }
        }
        Ok(None)
    }

    /// The plant's peer announcements: the estimate publisher each
    /// neighbour's samples must come from, and whether this agent's own is
    /// announced (it is admitted). Read when the world counts new ones.
    pub(super) fn take_peers(&mut self, peers_sent: u32) -> Result<()> {
        if peers_sent == self.peers_seen {
            return Ok(());
        }
        self.peers_seen = peers_sent;
        self.read_peers()
    }

    /// Estimates whose publisher was not announced for their neighbour
    /// (`(neighbour index, sample, publisher)`): read the announcements
    /// now (realtime: a restarted neighbour's first estimate can arrive
    /// before the world that counts its announcement, never before the
    /// announcement itself); the ones now announced are kept for the next
    /// tick, the others are intrusions.
    #[cold]
    pub(super) fn recheck(&mut self, unannounced: Vec<(usize, EstimateMsg, PortId)>) -> Result<()> {
        self.read_peers()?;
        for (idx, msg, from) in unannounced {
            let Some(nb) = self.neighbours.get_mut(idx) else {
                continue;
            };
            if Some(from) != nb.accepted {
                self.gate.intruded(&nb.name, from);
            } else if msg.agent as usize == nb.id {
                nb.held.push_back(msg);
            }
        }
        Ok(())
    }

    fn read_peers(&mut self) -> Result<()> {
        let own = self.report.ports.estimate;
        let i = self.report.agent;
        while let Some(s) = self
            .peers
            .receive()
            .map_err(|e| port_err("peers receive", e))?
        {
            if !self
                .gate
                .sent_by(s.origin(), self.gate.plant.peers, RunNames::peers)
            {
                continue;
            }
            let (j, id) = (s.agent as usize, PortId::from_words(s.estimate));
            if j == i {
                self.admitted |= id == own;
            }
            if let Some(nb) = self.neighbours.iter_mut().find(|nb| nb.id == j) {
                nb.accepted = Some(id);
            }
        }
        Ok(())
    }
}

/// Every port sees its peers (publishers we read from exist, subscribers we
/// write to exist). A restarted agent joins a running swarm in which some
/// neighbours may be dead: it only needs the plant's side.
pub(super) fn connected(p: &Ports, degree: usize, restart: bool) -> bool {
    let plant_side = p.world_svc.dynamic_config().number_of_publishers() >= 1
        && p.leader
            .as_ref()
            .is_none_or(|(s, _)| s.dynamic_config().number_of_publishers() >= 1)
        && p.command_svc.dynamic_config().number_of_subscribers() >= 1;
    plant_side
        && (restart
            || (p
                .neighbours
                .iter()
                .all(|n| n.svc.dynamic_config().number_of_publishers() >= 1)
                && p.estimate_svc.dynamic_config().number_of_subscribers() >= degree))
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
        if !p
            .gate
            .sent_by(s.origin(), p.gate.plant.world, RunNames::world)
        {
            continue;
        }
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
        if !p
            .gate
            .sent_by(s.origin(), p.gate.plant.control, RunNames::control)
        {
            continue;
        }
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
        if !p
            .gate
            .sent_by(m.origin(), p.gate.plant.faults, RunNames::faults)
        {
            continue;
        }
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
