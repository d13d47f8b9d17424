//! Service naming scheme and the one place where every service's settings are
//! fixed (so the plant and the agents always open a service identically).
//!
//! Names, for a run id `R`:
//!
//! | service | pattern | publishers → subscribers |
//! | --- | --- | --- |
//! | `safeswarm/R/world` | pub-sub [`WorldMsg`] | plant → every agent |
//! | `safeswarm/R/leader` | pub-sub [`LeaderMsg`] | plant → agents with a_i0 = 1 only |
//! | `safeswarm/R/estimate/<i>` | pub-sub [`EstimateMsg`] | agent i → its graph neighbours |
//! | `safeswarm/R/command/<i>` | pub-sub [`CommandMsg`] | agent i → plant |
//! | `safeswarm/R/control` | pub-sub [`ControlMsg`] | plant → every agent |
//! | `safeswarm/R/faults` | pub-sub [`LinkFaultMsg`] | plant → every agent (live link faults) |
//! | `safeswarm/R/peers` | pub-sub [`PeerMsg`] | plant → every agent (estimate publishers) |
//!
//! (Every run also has the tick bell, a shared page outside iceoryx2:
//! [`crate::bell`].) Every service admits exactly one publisher: its
//! owner. Another process can open one only while the owner's port is gone
//! (a killed agent, before its restart), and its samples are then dropped by
//! the receiver, which checks each sample's sender ([`crate::trust`]). A
//! restarted agent gets the slot back because iceoryx2 removes the dead
//! node's ports when the restarted agent creates its node and opens its
//! services ([`crate::RunIds::iox_config_replacing`]; for the other
//! processes that search is off, [`crate::RunIds::iox_config`]).
//!
//! Indices `<i>` are 0-based follower indices. Every service is sized for
//! the processes that may read it (the run's number of followers; an
//! estimate the graph's largest degree, the leader the followers with a
//! leader edge, each plus a bridge: [`ServiceNames::for_scenario`]) plus a
//! few spare subscriber ports (iceoryx2's defaults are 8 subscribers, 2
//! publishers, 20 nodes):
//! a publisher walks every subscriber slot of its service on each send, so
//! slots for 64 followers in a 16-follower run cost ~0.25 µs per estimate
//! sent (measured with `orchestrator bench`), and a subscriber walks its
//! slots for departed publishers on each receive
//! ([`crate::RunIds::iox_config`] keeps 4 of them). The services an
//! observer may read (`orchestrator echo|hz`: world, leader, estimates,
//! commands) have [`OBSERVER_PORTS`] more subscriber slots, so observers
//! never take the spare slots a restarted agent needs. Their publishers
//! never wait for a reader: safe overflow (a full reader queue loses its
//! oldest sample) and no history.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::prelude::{ipc, ServiceName, ZeroCopySend};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::messages::*;
use crate::IpcError;

/// A publish-subscribe service of this project.
pub type PubSub<T> = PubSubFactory<ipc::Service, T, ()>;

/// Room for monitoring tools (e.g. `iox2`) on top of the followers and the
/// plant. Every slot is walked by each send, used or not: kept small.
const SPARE_PORTS: usize = 2;

/// Subscriber slots (and nodes) for read-only observers on the services
/// they may read, on top of [`SPARE_PORTS`].
pub const OBSERVER_PORTS: usize = 2;

/// The names of one run's services, `safeswarm/<run id>/<service>`: the
/// iceoryx2 service names on every host, and the Zenoh key expressions of
/// the services a bridge carries between hosts (one name, both transports).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunNames {
    base: String,
}

impl RunNames {
    pub fn new(run_id: &str) -> Self {
        Self {
            base: format!("safeswarm/{run_id}"),
        }
    }
    /// `safeswarm/<run id>/<rest>`.
    pub fn under(&self, rest: &str) -> String {
        format!("{}/{rest}", self.base)
    }
    pub fn world(&self) -> String {
        self.under("world")
    }
    pub fn leader(&self) -> String {
        self.under("leader")
    }
    pub fn estimate(&self, i: usize) -> String {
        self.under(&format!("estimate/{i}"))
    }
    pub fn command(&self, i: usize) -> String {
        self.under(&format!("command/{i}"))
    }
    pub fn control(&self) -> String {
        self.under("control")
    }
    pub fn faults(&self) -> String {
        self.under("faults")
    }
    pub fn peers(&self) -> String {
        self.under("peers")
    }
}

/// The service names of one run, and the number of followers every
/// service is sized for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    names: RunNames,
    followers: usize,
    /// Subscribers an estimate service is sized for (its publisher walks
    /// every slot on each send).
    estimate_readers: usize,
    /// Subscribers the leader service is sized for.
    leader_readers: usize,
}

impl std::ops::Deref for ServiceNames {
    type Target = RunNames;
    fn deref(&self) -> &RunNames {
        &self.names
    }
}

impl ServiceNames {
    /// Every process of a run must pass the same `followers` (a service is
    /// opened with the sizing it was created with); clamped to
    /// 1..=[`MAX_FOLLOWERS`]. Sized as if every follower read every
    /// estimate and the leader ([`ServiceNames::for_scenario`] sizes by the graph).
    pub fn new(run_id: &str, followers: usize) -> Self {
        let followers = followers.clamp(1, MAX_FOLLOWERS);
        Self {
            names: RunNames::new(run_id),
            followers,
            estimate_readers: followers,
            leader_readers: followers,
        }
    }

    /// The services of a run of `scenario`: an estimate is read only by
    /// the follower's graph neighbours and at most one bridge (a run over
    /// several hosts), so its service is sized for the graph's largest
    /// degree plus one (at 64 followers on a grid 5 instead of 64 slots);
    /// the leader only by the followers with a leader edge and a bridge.
    /// Every process that may create a run's services uses this.
    pub fn for_scenario(run_id: &str, scenario: &scenario::Scenario) -> Self {
        let n = scenario.n_followers();
        let degree = (0..n)
            .map(|i| scenario.graph.neighbours(i).len())
            .max()
            .unwrap_or(0);
        Self {
            estimate_readers: (degree + 1).min(MAX_FOLLOWERS),
            leader_readers: (scenario.graph.leader_edges.len() + 1).min(MAX_FOLLOWERS),
            ..Self::new(run_id, n)
        }
    }
    /// The number of followers the services are sized for.
    pub fn followers(&self) -> usize {
        self.followers
    }
}

/// Publishers of every pub-sub service: its owner alone.
const PUBLISHERS: usize = 1;

/// Queue settings of a pub-sub service.
#[derive(Debug, Clone, Copy)]
struct Sizing {
    subscribers: usize,
    buffer: usize,
}

impl Sizing {
    /// One producer, read by up to every follower (world, leader, control,
    /// estimates). A small buffer with safe overflow: a reader that lags
    /// behind (realtime) loses the oldest samples, never blocks the writer.
    fn fan_out(followers: usize) -> Self {
        Sizing {
            subscribers: followers + SPARE_PORTS,
            buffer: 8,
        }
    }
    /// One agent → the plant.
    const POINT_TO_POINT: Sizing = Sizing {
        subscribers: 2 + SPARE_PORTS,
        buffer: 8,
    };
    /// With [`OBSERVER_PORTS`] more subscribers (a service observers read).
    fn observed(self) -> Self {
        Sizing {
            subscribers: self.subscribers + OBSERVER_PORTS,
            ..self
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Name {
        name: name.to_string(),
        message: format!("{e:?}"),
    })
}

/// Open or create a pub-sub service, retrying while another process is
/// creating the same service concurrently.
fn pub_sub<T: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
    s: Sizing,
) -> Result<PubSub<T>, IpcError> {
    let sn = service_name(name)?;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r = node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .max_publishers(PUBLISHERS)
            .max_subscribers(s.subscribers)
            .max_nodes(PUBLISHERS + s.subscribers + SPARE_PORTS)
            .subscriber_max_buffer_size(s.buffer)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create();
        match r {
            Ok(f) => return Ok(f),
            Err(e) if Instant::now() < deadline => {
                // Typically `IsBeingCreatedByAnotherInstance`/`SystemInFlux`.
                let _ = e;
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => {
                return Err(IpcError::Service {
                    name: name.to_string(),
                    message: format!("{e:?}"),
                })
            }
        }
    }
}

/// `<run>/world`.
pub fn world(node: &Node<ipc::Service>, n: &ServiceNames) -> Result<PubSub<WorldMsg>, IpcError> {
    pub_sub(node, &n.world(), Sizing::fan_out(n.followers).observed())
}
/// `<run>/leader`.
pub fn leader(node: &Node<ipc::Service>, n: &ServiceNames) -> Result<PubSub<LeaderMsg>, IpcError> {
    pub_sub(
        node,
        &n.leader(),
        Sizing::fan_out(n.leader_readers).observed(),
    )
}
/// `<run>/estimate/<i>`.
pub fn estimate(
    node: &Node<ipc::Service>,
    n: &ServiceNames,
    i: usize,
) -> Result<PubSub<EstimateMsg>, IpcError> {
    pub_sub(
        node,
        &n.estimate(i),
        Sizing::fan_out(n.estimate_readers).observed(),
    )
}
/// `<run>/command/<i>`.
pub fn command(
    node: &Node<ipc::Service>,
    n: &ServiceNames,
    i: usize,
) -> Result<PubSub<CommandMsg>, IpcError> {
    pub_sub(node, &n.command(i), Sizing::POINT_TO_POINT.observed())
}
/// `<run>/control`.
pub fn control(
    node: &Node<ipc::Service>,
    n: &ServiceNames,
) -> Result<PubSub<ControlMsg>, IpcError> {
    pub_sub(node, &n.control(), Sizing::fan_out(n.followers))
}
/// `<run>/faults`: live link faults, plant → every agent. A deep buffer:
/// one message per affected link, all sent between two ticks.
pub fn faults(
    node: &Node<ipc::Service>,
    n: &ServiceNames,
) -> Result<PubSub<LinkFaultMsg>, IpcError> {
    pub_sub(
        node,
        &n.faults(),
        Sizing {
            buffer: MAX_FOLLOWERS,
            ..Sizing::fan_out(n.followers)
        },
    )
}
/// `<run>/peers`: every follower's estimate publisher, plant → every agent.
/// A deep buffer: one message per follower, all sent between two ticks.
pub fn peers(node: &Node<ipc::Service>, n: &ServiceNames) -> Result<PubSub<PeerMsg>, IpcError> {
    pub_sub(
        node,
        &n.peers(),
        Sizing {
            buffer: MAX_FOLLOWERS,
            ..Sizing::fan_out(n.followers)
        },
    )
}

type WorldSample =
    iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, std::mem::MaybeUninit<WorldMsg>, ()>;

/// The world publisher, with the loan split from the send.
///
/// Loaning a sample first reclaims the chunks the readers have returned: a
/// walk over every subscriber's completion queue, one cross-core cache miss
/// per agent (1.6 µs of the plant's 2.6 µs send at 16 agents, measured).
/// The plant calls [`WorldPublisher::prepare`] while it builds the message
/// and stamps `published_ns` after it, so the stamp and the round trip it
/// starts cover writing and delivering only.
pub struct WorldPublisher {
    // Declared before `publisher`: a loaned sample is dropped first.
    next: std::cell::Cell<Option<WorldSample>>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, WorldMsg, ()>,
}

impl WorldPublisher {
    pub fn new(
        publisher: iceoryx2::port::publisher::Publisher<ipc::Service, WorldMsg, ()>,
    ) -> Self {
        Self {
            next: std::cell::Cell::new(None),
            publisher,
        }
    }

    /// The iceoryx2 port (connection updates, introspection).
    pub fn port(&self) -> &iceoryx2::port::publisher::Publisher<ipc::Service, WorldMsg, ()> {
        &self.publisher
    }

    /// Loan the next sample now, if none is held. Returns the error text of
    /// a failed loan.
    pub fn prepare(&self) -> Result<(), String> {
        let held = self.next.take();
        let sample = match held {
            Some(s) => s,
            None => self.publisher.loan_uninit().map_err(|e| format!("{e:?}"))?,
        };
        self.next.set(Some(sample));
        Ok(())
    }

    /// Publish `msg` writing only what readers use: the header and the first
    /// `n_followers` / `n_obstacles` entries (at 4 followers and a few
    /// obstacles a few hundred bytes instead of the whole 8 KB
    /// fixed-capacity struct, so only those cache lines travel to the agents'
    /// cores). Uses the prepared sample, else loans one. Returns the error
    /// text of a failed loan/send.
    ///
    /// The entries past the counts keep whatever an earlier sample left in
    /// that shared-memory chunk (zero for a fresh one): readers must use
    /// [`WorldMsg::followers`] / [`WorldMsg::obstacles`], which every reader
    /// in this workspace does.
    pub fn send(&self, msg: &WorldMsg) -> Result<(), String> {
        let mut sample = match self.next.take() {
            Some(s) => s,
            None => self.publisher.loan_uninit().map_err(|e| format!("{e:?}"))?,
        };
        let dst = sample.payload_mut().as_mut_ptr();
        let nf = (msg.n_followers as usize).min(MAX_FOLLOWERS);
        let no = (msg.n_obstacles as usize).min(MAX_OBSTACLES);
        // SAFETY: `dst` points to one writable, suitably aligned `WorldMsg` in
        // the publisher's data segment; only in-bounds fields are written.
        // `assume_init` is sound because that memory is POSIX shared memory,
        // never uninitialised at the byte level (zero-filled on creation, or a
        // previous sample), and `WorldMsg` is plain data (integers and f64) for
        // which every bit pattern is a valid value.
        unsafe {
            std::ptr::addr_of_mut!((*dst).tick).write(msg.tick);
            std::ptr::addr_of_mut!((*dst).t).write(msg.t);
            std::ptr::addr_of_mut!((*dst).published_ns).write(msg.published_ns);
            std::ptr::addr_of_mut!((*dst).n_followers).write(msg.n_followers);
            std::ptr::addr_of_mut!((*dst).n_obstacles).write(msg.n_obstacles);
            std::ptr::addr_of_mut!((*dst).faults_sent).write(msg.faults_sent);
            std::ptr::addr_of_mut!((*dst).peers_sent).write(msg.peers_sent);
            std::ptr::copy_nonoverlapping(
                msg.followers.as_ptr(),
                std::ptr::addr_of_mut!((*dst).followers).cast::<BodyState>(),
                nf,
            );
            std::ptr::copy_nonoverlapping(
                msg.obstacles.as_ptr(),
                std::ptr::addr_of_mut!((*dst).obstacles).cast::<ObstacleMsg>(),
                no,
            );
            sample.assume_init().send().map_err(|e| format!("{e:?}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_scheme() {
        let n = ServiceNames::new("ss12x3", 4);
        assert_eq!(n.world(), "safeswarm/ss12x3/world");
        assert_eq!(n.leader(), "safeswarm/ss12x3/leader");
        assert_eq!(n.estimate(3), "safeswarm/ss12x3/estimate/3");
        assert_eq!(n.command(0), "safeswarm/ss12x3/command/0");
        assert_ne!(n.estimate(1), n.estimate(11));
        assert!(ServiceName::new(&n.estimate(63)).is_ok());
    }

    /// A 64-follower grid: an estimate has room for its 4 neighbours and a
    /// bridge (and the spare and observer slots), not for the swarm.
    #[test]
    fn estimates_are_sized_by_the_graph() {
        use iceoryx2::service::port_factory::PortFactory as _;
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/swarm64.toml");
        let sc = scenario::load(&path).expect("swarm64.toml");
        let n = ServiceNames::for_scenario("ss1x2", &sc);
        assert_eq!(n.followers(), 64);
        assert_eq!(n.estimate_readers, 5);
        assert_eq!(n.leader_readers, sc.graph.leader_edges.len() + 1);
        let all = ServiceNames::new("ss1x2", 64);
        assert_eq!(all.estimate_readers, 64);

        let dir = tempfile::tempdir().expect("temp dir");
        let ids = crate::RunIds::new(dir.path(), std::process::id());
        std::fs::create_dir_all(&ids.iox_root).expect("root");
        let node = iceoryx2::node::NodeBuilder::new()
            .config(&ids.iox_config().expect("config"))
            .create::<ipc::Service>()
            .expect("node");
        let n = ServiceNames::for_scenario(&ids.run_id, &sc);
        let svc = estimate(&node, &n, 9).expect("estimate");
        assert_eq!(
            svc.static_config().max_subscribers(),
            5 + SPARE_PORTS + OBSERVER_PORTS
        );
        drop(svc);
        drop(node);
        ids.remove_files();
    }

    /// One publisher per service: a second one is refused while the first
    /// lives, and admitted once it is gone.
    #[test]
    fn a_service_admits_its_owner_alone() {
        let dir = tempfile::tempdir().expect("temp dir");
        let ids = crate::RunIds::new(dir.path(), std::process::id());
        std::fs::create_dir_all(&ids.iox_root).expect("root");
        let cfg = ids.iox_config().expect("config");
        let node = iceoryx2::node::NodeBuilder::new()
            .config(&cfg)
            .create::<ipc::Service>()
            .expect("node");
        let n = ServiceNames::new(&ids.run_id, 2);
        let control = control(&node, &n).expect("control");
        let owner = control.publisher_builder().create().expect("owner");
        assert!(control.publisher_builder().create().is_err());
        let cmd = command(&node, &n, 1).expect("command");
        let agent = cmd.publisher_builder().create().expect("agent");
        assert!(cmd.publisher_builder().create().is_err());
        // Observers still subscribe.
        assert!(cmd.subscriber_builder().create().is_ok());
        drop(agent);
        assert!(cmd.publisher_builder().create().is_ok());
        drop(owner);
        drop(control);
        drop(cmd);
        drop(node);
        ids.remove_files();
    }
}
