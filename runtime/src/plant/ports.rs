//! The plant's iceoryx2 ports: opening them, the run's wiring, publishing a
//! world and receiving the agents' commands.

use std::collections::VecDeque;
use std::time::Instant;

use anyhow::Result;
use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{
    services, CommandMsg, ControlMsg, LeaderMsg, LinkFaultMsg, PeerMsg, PlantPorts, PortId,
    ServiceNames, ServiceWiring, WorldMsg, PLANT_NODE,
};
use scenario::Mode;
use state::World;

use super::{AgentState, Stats, TickTrack};
use crate::wait;

/// Everything the plant holds open over iceoryx2.
pub(super) struct Ports {
    pub(super) world_svc: services::PubSub<WorldMsg>,
    pub(super) leader_svc: services::PubSub<LeaderMsg>,
    pub(super) command_svcs: Vec<services::PubSub<CommandMsg>>,
    world: services::WorldPublisher,
    leader: Publisher<ipc::Service, LeaderMsg, ()>,
    pub(super) control: Publisher<ipc::Service, ControlMsg, ()>,
    pub(super) faults: Publisher<ipc::Service, LinkFaultMsg, ()>,
    /// Live link-fault messages sent so far (`WorldMsg::faults_sent`).
    pub(super) faults_sent: std::cell::Cell<u32>,
    peers: Publisher<ipc::Service, PeerMsg, ()>,
    /// Peer announcements sent so far (`WorldMsg::peers_sent`).
    peers_sent: std::cell::Cell<u32>,
    pub(super) commands: Vec<Subscriber<ipc::Service, CommandMsg, ()>>,
    /// `<run>/command/<i>` (named in intrusion reports).
    command_names: Vec<String>,
    /// Rung after each world and the stop ([`Ports::ring`]).
    bell: ipc_types::bell::Bell,
    /// Realtime: a bridge on this host sleeps on its chime.
    bridge_sleeps: bool,
}

pub(super) fn port_err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2 {what}: {e:?}")
}

pub(super) fn open_ports(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    n: usize,
    mode: Mode,
    root: &std::path::Path,
) -> Result<Ports> {
    let port = PortName::new(PLANT_NODE).map_err(|e| port_err("port name", e))?;
    let world_svc = services::world(node, names)?;
    let leader_svc = services::leader(node, names)?;
    let control_svc = services::control(node, names)?;
    let faults_svc = services::faults(node, names)?;
    let peers_svc = services::peers(node, names)?;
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
    let bell = ipc_types::bell::Bell::create(root)?;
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
        peers: peers_svc
            .publisher_builder()
            .name(&port)
            .create()
            .map_err(|e| port_err(&names.peers(), e))?,
        peers_sent: std::cell::Cell::new(0),
        command_names: (0..n).map(|i| names.command(i)).collect(),
        world_svc,
        leader_svc,
        command_svcs,
        commands,
        bell,
        bridge_sleeps: mode == Mode::Realtime,
    })
}

impl Ports {
    /// After a world or the stop was published: the agents' tick chime
    /// and, realtime, this host's bridge's ([`ipc_types::bell`]; two
    /// atomic operations each while nobody sleeps on them).
    pub(super) fn ring(&self) {
        self.bell.tick().ring();
        if self.bridge_sleeps {
            self.bell.bridge().ring();
        }
    }

    /// Connect the plant's publishers to every subscriber there is now
    /// (every agent has announced its ports). Otherwise iceoryx2 makes the
    /// connections at the first send, inside tick 0.
    pub(super) fn connect_all(&self) {
        let results = [
            self.world.port().update_connections(),
            self.leader.update_connections(),
            self.control.update_connections(),
            self.faults.update_connections(),
            self.peers.update_connections(),
        ];
        for r in results {
            if let Err(e) = r {
                // The first send tries again.
                tracing::warn!("connecting a publisher before tick 0: {e:?}");
            }
        }
    }

    /// The plant's publishers, for the agents' launch configurations.
    pub(super) fn ids(&self) -> PlantPorts {
        PlantPorts {
            world: PortId::of(self.world.port().id()),
            leader: PortId::of(self.leader.id()),
            control: PortId::of(self.control.id()),
            faults: PortId::of(self.faults.id()),
            peers: PortId::of(self.peers.id()),
        }
    }

    /// Tell every agent every follower's estimate publisher (before the
    /// next world, which counts the announcements).
    pub(super) fn announce_peers(&self, agents: &[AgentState]) {
        for (i, a) in agents.iter().enumerate() {
            let m = PeerMsg {
                agent: i as u32,
                _reserved: 0,
                estimate: a.ports.estimate.words(),
            };
            match self.peers.send_copy(m) {
                Ok(_) => self.peers_sent.set(self.peers_sent.get().wrapping_add(1)),
                Err(e) => tracing::warn!("peer announcement not sent: {e:?}"),
            }
        }
    }
}

/// iceoryx2's own listing of this run's services and the nodes that have
/// them open.
pub(super) fn wiring(cfg: &iceoryx2::config::Config) -> Vec<ServiceWiring> {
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

/// Receive every pending command; updates `agents` and the open tick tracks.
/// Returns the number of commands received. `lockstep`: every agent answers
/// each tick with one message (an agent under an `out_of_order` corruption
/// with one wrongly stamped message), so an agent whose answer to the
/// newest tick is in is not read again this tick (no empty receive per
/// answered agent on every poll: at 16 agents that is most of a poll).
pub(super) fn drain_commands(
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
                    tracing::warn!("command/{i} receive: {e:?}");
                    break;
                }
            };
            let c: CommandMsg = *s;
            let from = PortId::of(s.origin());
            drop(s);
            got += 1;
            if from != agents[i].ports.command {
                let k = tracks.back().map(|t| t.tick).unwrap_or(0);
                intruded(stats, &ports.command_names[i], from, k);
                continue;
            }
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
                        // Lockstep: until the plant has the last command;
                        // realtime (read at the deadline): until it was sent.
                        let end = if lockstep {
                            wait::monotonic_ns()
                        } else {
                            c.sent_ns
                        };
                        let ns = end.saturating_sub(tr.published_ns);
                        let _ = stats.latency_ns.record(ns.max(1));
                    }
                }
            }
        }
    }
    Ok(got)
}

/// The command queues of dead agents (the lockstep tick loop no longer
/// reads them): whatever sits there is dropped, and what came from
/// another publisher than the agent's is recorded as an intrusion. Called
/// with the periodic status (about every 100 ms) and at the end.
pub(super) fn drain_unheard(ports: &Ports, agents: &[AgentState], stats: &mut Stats, k: u64) {
    for (i, sub) in ports.commands.iter().enumerate() {
        if !agents[i].dead {
            continue;
        }
        while let Ok(Some(s)) = sub.receive() {
            let from = PortId::of(s.origin());
            if from != agents[i].ports.command {
                intruded(stats, &ports.command_names[i], from, k);
            }
        }
    }
}

#[cold]
fn intruded(stats: &mut Stats, name: &str, from: PortId, k: u64) {
    if let Some(x) = stats.intrusions.record(name, from, PLANT_NODE, k) {
        tracing::warn!(
            "intrusion: dropped a command on {name} from publisher {}",
            x.publisher
        );
    }
}

/// Returns the publish stamp (`msg.published_ns`, CLOCK_MONOTONIC ns).
pub(super) fn publish(ports: &Ports, world: &World, msg: &mut WorldMsg) -> Result<u64> {
    ports
        .leader
        .send_copy(LeaderMsg::of(world))
        .map_err(|e| port_err("leader send", e))?;
    msg.fill(world);
    msg.faults_sent = ports.faults_sent.get();
    msg.peers_sent = ports.peers_sent.get();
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
