//! The bridge's loop: iceoryx2 samples of this host out to Zenoh, Zenoh
//! samples of other hosts into this host's iceoryx2, in an order that keeps
//! the lockstep protocol deterministic (see the crate documentation and
//! [`crate::plan::Plan::is_gate`]).

use std::cell::RefCell;
use std::fmt::Debug;
use std::rc::Rc;
use std::sync::Arc;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ipc, PortFactory as _, PortName, ZeroCopySend};
use ipc_types::bell::Bell;
use ipc_types::{services, LaunchConfig, PeerMsg, PlantPorts, PortId, ServiceNames};
use runtime::wait::{Backoff, WaitPolicy};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::flight::Flight;
use crate::keys::Keys;
use crate::plan::{Plan, Service};
use crate::wire::Wire;
use crate::BridgeError;

/// The name of the bridge's iceoryx2 node and ports.
pub(crate) const BRIDGE_NODE: &str = "bridge";

/// One outbound service: its subscribers (one per remote reader; the first
/// is read, the others are drained) and its Zenoh publisher.
trait Out {
    /// Take what is queued: put it at once, or hold it (a gate).
    fn take(&mut self) -> Result<usize, BridgeError>;
    /// Put what a gate holds.
    fn flush(&mut self) -> Result<(), BridgeError>;
}

struct OutPort<T: Wire + ZeroCopySend> {
    name: String,
    subs: Vec<Subscriber<ipc::Service, T, ()>>,
    publisher: zenoh::pubsub::Publisher<'static>,
    held: Vec<T>,
    gate: bool,
}

impl<T: Wire + ZeroCopySend> Out for OutPort<T> {
    fn take(&mut self) -> Result<usize, BridgeError> {
        for s in &self.subs[1..] {
            while s
                .receive()
                .map_err(|e| BridgeError::iox(&self.name, e))?
                .is_some()
            {}
        }
        let mut n = 0;
        while let Some(s) = self.subs[0]
            .receive()
            .map_err(|e| BridgeError::iox(&self.name, e))?
        {
            let m: T = *s;
            drop(s);
            n += 1;
            if self.gate {
                self.held.push(m);
            } else {
                put(&self.publisher, m)?;
            }
        }
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), BridgeError> {
        for m in std::mem::take(&mut self.held) {
            put(&self.publisher, m)?;
        }
        Ok(())
    }
}

/// Put `m`, its send stamp turned into its age now ([`Wire::to_age`]).
fn put<T: Wire>(p: &zenoh::pubsub::Publisher<'static>, mut m: T) -> Result<(), BridgeError> {
    m.to_age(runtime::wait::monotonic_ns());
    p.put(m.bytes().to_vec()).wait().map_err(BridgeError::zenoh)
}

/// One inbound service: its iceoryx2 publisher on this host.
trait In {
    /// Publish a payload that arrived at `at_ns` after `flight_ns` in
    /// flight ([`Wire::restamp_from_age`]).
    fn publish(&mut self, bytes: &[u8], at_ns: u64, flight_ns: u64) -> Result<(), BridgeError>;
    /// The publisher's id: what this host's receivers must accept.
    fn id(&self) -> PortId;
}

/// A change made to each message before it is published on this host.
type Rewrite<T> = Box<dyn Fn(&mut T)>;

struct InPort<T: Wire + ZeroCopySend> {
    name: String,
    publisher: Publisher<ipc::Service, T, ()>,
    rewrite: Option<Rewrite<T>>,
}

impl<T: Wire + ZeroCopySend> In for InPort<T> {
    fn id(&self) -> PortId {
        PortId::of(self.publisher.id())
    }

    fn publish(&mut self, bytes: &[u8], at_ns: u64, flight_ns: u64) -> Result<(), BridgeError> {
        let Some(mut m) = T::from_bytes(bytes) else {
            return Err(BridgeError::Protocol(format!(
                "{}: a payload of {} bytes, not {} (a different build?)",
                self.name,
                bytes.len(),
                size_of::<T>()
            )));
        };
        m.restamp_from_age(at_ns, flight_ns);
        if let Some(f) = &self.rewrite {
            f(&mut m);
        }
        self.publisher
            .send_copy(m)
            .map(|_| ())
            .map_err(|e| BridgeError::iox(&self.name, e))
    }
}

/// Who this host's receivers accept as each follower's estimate publisher:
/// a local agent's own (set as it connects, [`Pump::set_peer`]), else this
/// bridge's (the estimates of other hosts' followers it publishes here),
/// else nobody (zero). The announcements on `<run>/peers` that come in are
/// rewritten with it: what another host accepts means nothing here.
type PeerTable = Rc<RefCell<Vec<PortId>>>;

fn announce_here(table: &PeerTable) -> Rewrite<PeerMsg> {
    let table = Rc::clone(table);
    Box::new(move |m: &mut PeerMsg| {
        let id = table
            .borrow()
            .get(m.agent as usize)
            .copied()
            .unwrap_or_default();
        m.estimate = id.words();
    })
}

/// The host's bells ([`ipc_types::bell`]). A realtime bridge sleeps on the
/// bridge chime between passes, which this host's processes ring after
/// they publish and its Zenoh subscribers when a sample arrives; a
/// lockstep one polls.
#[derive(Clone)]
pub(crate) struct Bells {
    bell: Arc<Bell>,
    /// Ring the tick chime after each world and control message published
    /// here (a joining host, whose worlds come from the bridge).
    rings_ticks: bool,
    /// Sleep on the bridge chime between passes (realtime).
    sleeps: bool,
}

impl Bells {
    /// The bells of the host whose iceoryx2 root is `root`. A joining
    /// host's bridge creates them (its worlds come from it, so it rings
    /// the tick chime, on which its agents wait); the plant's host's opens
    /// the plant's.
    pub(crate) fn of_host(
        mode: scenario::Mode,
        root: &std::path::Path,
        joining: bool,
    ) -> Result<Bells, BridgeError> {
        let bell = if joining {
            Bell::create(root)?
        } else {
            Bell::open(root)?
        };
        Ok(Bells {
            bell: Arc::new(bell),
            rings_ticks: joining,
            sleeps: mode == scenario::Mode::Realtime,
        })
    }
}

/// The longest sleep of a realtime bridge between passes: what it does
/// besides moving samples (signal requests, reports, a host's loss) waits
/// at most this long.
const REALTIME_NAP: Duration = Duration::from_millis(1);

/// Every port of one host's bridge, and the Zenoh samples that came in.
pub(crate) struct Pump {
    gates: Vec<(Service, Box<dyn Out>)>,
    others: Vec<Box<dyn Out>>,
    inbound: Vec<(Service, Box<dyn In>)>,
    /// (inbound index, payload, CLOCK_MONOTONIC ns when Zenoh delivered it).
    rx: Receiver<(usize, Vec<u8>, u64)>,
    /// The flight time of what comes in from other hosts.
    flight: Flight,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    peers: PeerTable,
    /// This host's bells ([`Bells`]).
    bells: Bells,
    /// The bridge chime as the last pass began ([`Pump::pace`]).
    seen: u32,
    /// A world has gone through: the run's tick loop has begun.
    ticking: bool,
    /// The run's scheduling policy has been applied.
    scheduled: bool,
    backoff: Backoff,
}

impl Pump {
    /// Open `plan`'s ports: first the Zenoh subscribers, then this host's
    /// iceoryx2 publishers (so a local reader that sees a publisher knows
    /// the remote samples are subscribed), then the outbound side.
    pub(crate) fn open(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        session: &Session,
        keys: &Keys,
        plan: &Plan,
        flight: Flight,
        bells: Bells,
    ) -> Result<Self, BridgeError> {
        let (tx, rx) = crossbeam_channel::unbounded();
        let mut subscribers = Vec::new();
        let knock = Arc::clone(&bells.bell);
        for (idx, s) in plan.inbound.iter().enumerate() {
            subscribers.push(subscribe_stamped(
                session,
                key_of(keys, *s),
                idx,
                tx.clone(),
                knock.clone(),
            )?);
        }
        let port = PortName::new(BRIDGE_NODE).map_err(|e| BridgeError::iox("port name", e))?;
        let peers: PeerTable = Rc::new(RefCell::new(vec![PortId::default(); names.followers()]));
        let mut inbound: Vec<(Service, Box<dyn In>)> = Vec::new();
        for s in &plan.inbound {
            let port = match *s {
                Service::World => in_port(services::world(node, names)?, &port, None)?,
                Service::Leader => in_port(services::leader(node, names)?, &port, None)?,
                Service::Control => in_port(services::control(node, names)?, &port, None)?,
                Service::Faults => in_port(services::faults(node, names)?, &port, None)?,
                Service::Peers => in_port(
                    services::peers(node, names)?,
                    &port,
                    Some(announce_here(&peers)),
                )?,
                Service::Estimate(j) => {
                    let p = in_port(services::estimate(node, names, j)?, &port, None)?;
                    if let Some(slot) = peers.borrow_mut().get_mut(j) {
                        *slot = p.id();
                    }
                    p
                }
                Service::Command(i) => in_port(services::command(node, names, i)?, &port, None)?,
            };
            inbound.push((*s, port));
        }
        let mut gates: Vec<(Service, Box<dyn Out>)> = Vec::new();
        let mut others: Vec<Box<dyn Out>> = Vec::new();
        for o in &plan.outbound {
            let gate = plan.is_gate(o.service);
            let zp = publisher(session, key_of(keys, o.service))?;
            let r = o.readers;
            let out = match o.service {
                Service::World => out_port(services::world(node, names)?, &port, r, zp, gate)?,
                Service::Leader => out_port(services::leader(node, names)?, &port, r, zp, gate)?,
                Service::Control => out_port(services::control(node, names)?, &port, r, zp, gate)?,
                Service::Faults => out_port(services::faults(node, names)?, &port, r, zp, gate)?,
                Service::Peers => out_port(services::peers(node, names)?, &port, r, zp, gate)?,
                Service::Estimate(j) => {
                    out_port(services::estimate(node, names, j)?, &port, r, zp, gate)?
                }
                Service::Command(i) => {
                    out_port(services::command(node, names, i)?, &port, r, zp, gate)?
                }
            };
            if gate {
                gates.push((o.service, out));
            } else {
                others.push(out);
            }
        }
        Ok(Pump {
            gates,
            others,
            inbound,
            rx,
            flight,
            _subscribers: subscribers,
            peers,
            bells,
            seen: 0,
            ticking: false,
            scheduled: false,
            backoff: Backoff::new(WaitPolicy::SETUP),
        })
    }

    /// The id of this bridge's publisher of inbound `s` on this host.
    pub(crate) fn publisher_of(&self, s: Service) -> Option<PortId> {
        self.inbound
            .iter()
            .find(|(x, _)| *x == s)
            .map(|(_, p)| p.id())
    }

    /// What this host's agents accept on the plant's services: this
    /// bridge's publishers (zero for a service it does not carry here).
    pub(crate) fn plant_ports(&self) -> PlantPorts {
        let id = |s| self.publisher_of(s).unwrap_or_default();
        PlantPorts {
            world: id(Service::World),
            leader: id(Service::Leader),
            control: id(Service::Control),
            faults: id(Service::Faults),
            peers: id(Service::Peers),
        }
    }

    /// Local follower `j`'s estimate publisher, as it reported it.
    pub(crate) fn set_peer(&mut self, j: usize, id: PortId) {
        if let Some(slot) = self.peers.borrow_mut().get_mut(j) {
            *slot = id;
        }
    }

    /// After a pass that moved `moved` messages: go on at once, or wait.
    /// Lockstep: back off as the run's processes do (yield-poll, then
    /// nap). Realtime: sleep on the bridge chime ([`Bells`]), at most
    /// [`REALTIME_NAP`]. Once the tick loop has begun, the run's
    /// scheduling policy for every thread of this process, Zenoh's
    /// included (`runtime::sched`, [`Seat::Bridge`]: realtime, above the
    /// agents, since it sleeps rather than polls).
    ///
    /// [`Seat::Bridge`]: runtime::sched::Seat::Bridge
    pub(crate) fn pace(&mut self, moved: usize, cfg: &LaunchConfig) {
        if self.ticking && !self.scheduled {
            self.scheduled = true;
            policy_for_every_thread(cfg);
        }
        if self.bells.sleeps {
            if moved == 0 {
                self.bells.bell.bridge().wait(self.seen, REALTIME_NAP);
            }
            return;
        }
        if moved > 0 {
            let policy = if self.ticking {
                WaitPolicy::LOCKSTEP
            } else {
                WaitPolicy::SETUP
            };
            self.backoff = Backoff::new(policy);
        } else {
            self.backoff.idle_sleep();
        }
    }

    /// One pass: outbound (gates last), then every inbound sample that
    /// arrived. Returns how many messages moved.
    pub(crate) fn step(&mut self) -> Result<usize, BridgeError> {
        // Read before the pass: a ring during it moves the word, and the
        // sleep in `pace` then returns at once.
        self.seen = self.bells.bell.bridge().current();
        let mut n = 0;
        for (s, g) in &mut self.gates {
            let k = g.take()?;
            self.ticking |= k > 0 && *s == Service::World;
            n += k;
        }
        // Everything published before the gates' samples is visible now.
        for o in &mut self.others {
            n += o.take()?;
        }
        for (_, g) in &mut self.gates {
            g.flush()?;
        }
        while let Ok((idx, bytes, at_ns)) = self.rx.try_recv() {
            if let Some((s, p)) = self.inbound.get_mut(idx) {
                p.publish(&bytes, at_ns, self.flight.of(idx))?;
                self.ticking |= *s == Service::World;
                if self.bells.rings_ticks && matches!(s, Service::World | Service::Control) {
                    self.bells.bell.tick().ring();
                }
                n += 1;
            }
        }
        Ok(n)
    }
}

pub(crate) fn key_of(keys: &Keys, s: Service) -> String {
    match s {
        Service::World => keys.world(),
        Service::Leader => keys.leader(),
        Service::Control => keys.control(),
        Service::Faults => keys.faults(),
        Service::Peers => keys.peers(),
        Service::Estimate(j) => keys.estimate(j),
        Service::Command(i) => keys.command(i),
    }
}

/// A reliable publisher that blocks rather than drops when the link is
/// congested, sent at once (no batching delay).
pub(crate) fn publisher(
    session: &Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, BridgeError> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(BridgeError::zenoh)
}

/// A subscriber that hands each payload, tagged `idx`, to `tx`.
pub(crate) fn subscribe(
    session: &Session,
    key: String,
    idx: usize,
    tx: Sender<(usize, Vec<u8>)>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let _ = tx.send((idx, sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(BridgeError::zenoh)
}

/// Like [`subscribe`], with the time (CLOCK_MONOTONIC ns) Zenoh delivered
/// each payload; rings the bridge chime of `knock` after each.
fn subscribe_stamped(
    session: &Session,
    key: String,
    idx: usize,
    tx: Sender<(usize, Vec<u8>, u64)>,
    knock: Arc<Bell>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let at = runtime::wait::monotonic_ns();
            let _ = tx.send((idx, sample.payload().to_bytes().into_owned(), at));
            knock.bridge().ring();
        })
        .wait()
        .map_err(BridgeError::zenoh)
}

fn in_port<T: Wire + ZeroCopySend + Debug>(
    svc: services::PubSub<T>,
    port: &PortName,
    rewrite: Option<Rewrite<T>>,
) -> Result<Box<dyn In>, BridgeError> {
    let name = svc.name().to_string();
    let publisher = svc
        .publisher_builder()
        .name(port)
        .create()
        .map_err(|e| BridgeError::iox(&name, e))?;
    Ok(Box::new(InPort {
        name,
        publisher,
        rewrite,
    }))
}

fn out_port<T: Wire + ZeroCopySend + Debug>(
    svc: services::PubSub<T>,
    port: &PortName,
    readers: usize,
    publisher: zenoh::pubsub::Publisher<'static>,
    gate: bool,
) -> Result<Box<dyn Out>, BridgeError> {
    let name = svc.name().to_string();
    let mut subs = Vec::with_capacity(readers);
    for _ in 0..readers.max(1) {
        subs.push(
            svc.subscriber_builder()
                .name(port)
                .create()
                .map_err(|e| BridgeError::iox(&name, e))?,
        );
    }
    Ok(Box::new(OutPort {
        name,
        subs,
        publisher,
        held: Vec::new(),
        gate,
    }))
}

/// The run's scheduling policy for a bridge (`runtime::sched`) for every
/// thread of this process, Zenoh's included: a bridge under the normal
/// policy would wait for the run's polling processes to nap. Threads
/// Zenoh starts later inherit it. Best effort; a refusal is logged.
fn policy_for_every_thread(cfg: &LaunchConfig) {
    use runtime::sched::{policy_for, Policy, Seat};
    let (class, p) = match policy_for(cfg.mode, Seat::Bridge, cfg.rt_priority) {
        Policy::Normal => return,
        Policy::RoundRobin(p) => (libc::SCHED_RR, p),
        Policy::Fifo(p) => (libc::SCHED_FIFO, p),
    };
    let param = libc::sched_param { sched_priority: p };
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return;
    };
    for t in tasks.flatten() {
        let Some(tid) = t.file_name().to_str().and_then(|s| s.parse::<i32>().ok()) else {
            continue;
        };
        // SAFETY: a valid sched_param for a thread of this process.
        if unsafe { libc::sched_setscheduler(tid, class, &param) } != 0 {
            tracing::warn!(
                "realtime policy not permitted ({}); the normal policy",
                std::io::Error::last_os_error()
            );
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_peer_announcement_names_the_publisher_this_host_accepts() {
        let table: PeerTable = Rc::new(RefCell::new(vec![PortId(7), PortId::default()]));
        let rewrite = announce_here(&table);
        let mut m = PeerMsg {
            agent: 0,
            estimate: PortId(99).words(),
            ..Default::default()
        };
        rewrite(&mut m);
        assert_eq!(PortId::from_words(m.estimate), PortId(7));
        // Learnt later (a local agent connected): the table's newest entry.
        table.borrow_mut()[1] = PortId(8);
        m.agent = 1;
        rewrite(&mut m);
        assert_eq!(PortId::from_words(m.estimate), PortId(8));
        // A follower the run does not have: nobody.
        m.agent = 5;
        rewrite(&mut m);
        assert_eq!(PortId::from_words(m.estimate), PortId::default());
    }
}
