//! What every benchmark node shares: the node configuration sent on stdin,
//! the bench-only timed estimate message, the graph, the clock, the trivial
//! agent and the histogram exchange format.

use std::io::{Read, Write};

use anyhow::{bail, Context, Result};
use hdrhistogram::Histogram;
use ipc_types::{CommandMsg, EstimateMsg, LeaderMsg, QpCode, RunIds, WorldMsg, MAX_OBSTACLES};
use serde::{Deserialize, Serialize};

/// How the processes talk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Transport {
    /// The runtime itself (`plant` and `agent` processes over iceoryx2 with
    /// the runtime's waiting strategy), agents running the trivial law.
    Iceoryx2,
    /// Unix domain `SOCK_SEQPACKET` socket pairs between the same processes,
    /// blocking reads.
    Uds,
    /// Threads in one process with crossbeam channels.
    InProcess,
    /// The runtime with every follower on a second "host" of this machine
    /// (`orchestrator join`, its own iceoryx2): world, leader and commands
    /// cross through the two hosts' bridges over Zenoh on 127.0.0.1.
    Zenoh,
    /// No transport: the same processes wake, stamp a shared page and wait
    /// as the runtime's do (`floor`): what a tick costs the machine itself.
    Floor,
}

impl Transport {
    pub const ALL: [Transport; 5] = [
        Transport::Iceoryx2,
        Transport::Uds,
        Transport::InProcess,
        Transport::Zenoh,
        Transport::Floor,
    ];
    /// What a sweep measures unless told otherwise (Zenoh on request: a
    /// bridged tick costs ~0.5 ms, a 64-agent sweep would take minutes).
    pub const DEFAULT: [Transport; 4] = [
        Transport::Iceoryx2,
        Transport::Uds,
        Transport::InProcess,
        Transport::Floor,
    ];
    /// The label in bench.json.
    pub fn label(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Uds => "uds",
            Transport::InProcess => "in-process",
            Transport::Zenoh => "zenoh",
            Transport::Floor => "floor",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.label() == s.trim())
    }
}

/// Lockstep (as fast as possible) or realtime (1 kHz on the wall clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum BenchMode {
    Lockstep,
    Realtime,
}

impl BenchMode {
    pub const ALL: [BenchMode; 2] = [BenchMode::Lockstep, BenchMode::Realtime];
    pub fn label(self) -> &'static str {
        match self {
            BenchMode::Lockstep => "lockstep",
            BenchMode::Realtime => "realtime",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.label() == s.trim())
    }
}

/// Role of one benchmark process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NodeRole {
    Plant,
    Agent(u32),
}

/// The Unix-socket ends a node inherited (fd numbers, valid in the child).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct UdsFds {
    /// Plant: the plant's end of each agent's socket pair, by agent.
    pub agents: Vec<i32>,
    /// Agent: its end of the socket pair to the plant.
    pub plant: i32,
    /// Agent: (neighbour, fd) of each ring edge (estimates both ways).
    pub edges: Vec<(u32, i32)>,
}

/// Everything one `bench-node` process needs (bincode on stdin).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeConfig {
    pub role: NodeRole,
    pub transport: Transport,
    pub mode: BenchMode,
    /// Number of agents.
    pub n: u32,
    /// Ticks to run (warm-up included).
    pub ticks: u64,
    /// Leading ticks not recorded.
    pub warmup: u64,
    /// Realtime tick period, ns.
    pub dt_ns: u64,
    /// iceoryx2 isolation of this measurement.
    pub run: RunIds,
    pub orchestrator_pid: u32,
    /// Agents: the plant's pid (they exit when it is gone).
    pub plant_pid: u32,
    pub uds: Option<UdsFds>,
    /// The floor row's shared page (an inherited memfd).
    pub page_fd: Option<i32>,
    /// Pin the process to this CPU.
    pub cpu: Option<usize>,
}

/// Length-prefixed bincode frame.
pub fn write_config(w: &mut impl Write, cfg: &NodeConfig) -> Result<()> {
    let body = bincode::serde::encode_to_vec(cfg, bincode::config::standard())
        .context("encoding the node configuration")?;
    w.write_all(&(body.len() as u64).to_le_bytes())?;
    w.write_all(&body)?;
    w.flush()?;
    Ok(())
}

pub fn read_config(r: &mut impl Read) -> Result<NodeConfig> {
    let mut len = [0u8; 8];
    r.read_exact(&mut len)
        .context("reading the configuration length")?;
    let len = u64::from_le_bytes(len);
    if len > 1 << 20 {
        bail!("configuration of {len} bytes: not a bench-node frame (bench-node is started by `orchestrator bench`)");
    }
    let mut body = vec![0u8; len as usize];
    r.read_exact(&mut body)
        .context("reading the configuration")?;
    let (cfg, _): (NodeConfig, usize) =
        bincode::serde::decode_from_slice(&body, bincode::config::standard())
            .context("decoding the configuration")?;
    Ok(cfg)
}

/// CLOCK_MONOTONIC in ns: one clock for every process of the machine
/// (`std::time::Instant` values cannot be compared across processes).
pub use runtime::wait::monotonic_ns as now_ns;

/// The ring: agent i reads the estimates of i−1 and i+1 (mod n); with two
/// agents each reads the other, one agent has no neighbour.
pub fn neighbours(i: usize, n: usize) -> Vec<usize> {
    let mut v = match n {
        0 | 1 => vec![],
        2 => vec![1 - i],
        _ => vec![(i + n - 1) % n, (i + 1) % n],
    };
    v.sort_unstable();
    v.dedup();
    v
}

/// Undirected ring edges (i < j).
pub fn edges(n: usize) -> Vec<(usize, usize)> {
    let mut v: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| {
            neighbours(i, n)
                .into_iter()
                .map(move |j| (i.min(j), i.max(j)))
        })
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

/// Agents 0 and 1 have a leader edge (a_i0 = 1).
pub fn has_leader_edge(i: usize) -> bool {
    i < 2
}

/// Obstacles in the bench's world message (as many as `scenarios/paper.toml`).
pub const BENCH_OBSTACLES: usize = 6;

/// The plant's world for tick `k` (followers' positions follow their last commands).
pub fn fill_world(w: &mut WorldMsg, k: u64, n: usize, dt: f64) {
    w.tick = k;
    w.t = k as f64 * dt;
    w.n_followers = n as u32;
    w.n_obstacles = BENCH_OBSTACLES.min(MAX_OBSTACLES) as u32;
    for (j, o) in w.obstacles.iter_mut().take(BENCH_OBSTACLES).enumerate() {
        o.p = [j as f64, 2.0, 3.0 + w.t];
        o.v = [0.0, 0.0, 1.0];
        o.radius = 0.5;
    }
}

/// The leader for tick `k`.
pub fn leader(k: u64, dt: f64) -> LeaderMsg {
    let t = k as f64 * dt;
    LeaderMsg {
        tick: k,
        t,
        p: [t.cos(), t.sin(), 0.1 * t],
        v: [-t.sin(), t.cos(), 0.1],
        a: [-t.cos(), -t.sin(), 0.0],
    }
}

/// The plant applies a command: p_i ← p_i + u dt (enough to make the data flow).
pub fn apply_command(w: &mut WorldMsg, c: &CommandMsg, dt: f64) {
    if let Some(f) = w.followers.get_mut(c.agent as usize) {
        for d in 0..3 {
            f.p[d] += c.u[d] * dt;
            f.v[d] = c.u[d];
        }
    }
}

/// The trivial agent: χ_i, ς_i = the leader (if linked) or the mean of the
/// neighbours' estimates; u = −(p − χ − offset) − v. Returns the estimate
/// and the command (with `step_ns` left for the caller).
pub fn trivial_agent(
    i: usize,
    world: &WorldMsg,
    leader: Option<&LeaderMsg>,
    nb: &[EstimateMsg],
) -> (EstimateMsg, CommandMsg) {
    let me = world.followers().get(i).copied().unwrap_or_default();
    let (mut chi, mut zeta) = ([0.0; 3], [0.0; 3]);
    if let Some(l) = leader {
        chi = l.p;
        zeta = l.v;
    } else if !nb.is_empty() {
        let w = 1.0 / nb.len() as f64;
        for e in nb {
            for d in 0..3 {
                chi[d] += w * e.chi[d];
                zeta[d] += w * e.zeta[d];
            }
        }
    }
    let offset = [i as f64, 0.0, 0.0];
    let mut u = [0.0; 3];
    for d in 0..3 {
        u[d] = -(me.p[d] - chi[d] - offset[d]) - (me.v[d] - zeta[d]);
    }
    let est = EstimateMsg {
        tick: world.tick,
        agent: i as u32,
        world_tick: world.tick as u32,
        chi,
        zeta,
        // Stamped by the caller when its compute ends.
        sent_ns: 0,
    };
    let cmd = CommandMsg {
        tick: world.tick,
        agent: i as u32,
        qp_status: QpCode::Disabled as u32,
        u,
        u_nominal: u,
        chi,
        zeta,
        ..Default::default()
    };
    (est, cmd)
}

/// A latency histogram in ns (1 ns .. 60 s, 3 significant digits).
pub fn histogram() -> Histogram<u64> {
    // The bounds are valid constants.
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

/// A histogram as (value, count) pairs (exact for merging across processes).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HistData(pub Vec<(u64, u64)>);

impl HistData {
    pub fn of(h: &Histogram<u64>) -> Self {
        HistData(
            h.iter_recorded()
                .map(|v| (v.value_iterated_to(), v.count_at_value()))
                .collect(),
        )
    }
    pub fn add_to(&self, h: &mut Histogram<u64>) {
        for &(v, c) in &self.0 {
            let _ = h.record_n(v.max(1), c);
        }
    }
}

/// What one node reports at the end (one JSON line on stdout).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NodeReport {
    /// Ticks run (warm-up included).
    pub ticks: u64,
    /// Plant: world published → last command of the tick received, ns.
    pub round_trip: HistData,
    /// Agents: neighbour estimate published → taken in, ns.
    pub link: HistData,
    /// Agents: the trivial controller step, ns.
    pub compute: HistData,
    /// Plant, realtime: ticks where a command of that tick was not in by the next deadline.
    pub missed: u64,
    /// Plant, realtime: ticks started more than one period late.
    pub overruns: u64,
    /// Plant: wall time of the tick loop, s.
    pub loop_s: f64,
}

/// Sizes of the messages actually sent.
pub fn payload_sizes() -> [(&'static str, usize); 4] {
    [
        ("world", std::mem::size_of::<WorldMsg>()),
        ("leader", std::mem::size_of::<LeaderMsg>()),
        ("estimate", std::mem::size_of::<EstimateMsg>()),
        ("command", std::mem::size_of::<CommandMsg>()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_is_symmetric() {
        for n in 1..10 {
            for i in 0..n {
                for j in neighbours(i, n) {
                    assert!(neighbours(j, n).contains(&i), "n={n} {i}<->{j}");
                    assert_ne!(i, j);
                }
            }
            let e = edges(n);
            let deg: usize = (0..n).map(|i| neighbours(i, n).len()).sum();
            assert_eq!(2 * e.len(), deg, "n={n}");
        }
        assert!(neighbours(0, 1).is_empty());
        assert_eq!(neighbours(0, 2), vec![1]);
        assert_eq!(neighbours(0, 5), vec![1, 4]);
    }

    #[test]
    fn config_round_trips() {
        let cfg = NodeConfig {
            role: NodeRole::Agent(3),
            transport: Transport::Uds,
            mode: BenchMode::Realtime,
            n: 4,
            ticks: 10,
            warmup: 2,
            dt_ns: 1_000_000,
            run: RunIds::new(std::path::Path::new("/tmp/safeswarm-test"), 1),
            orchestrator_pid: 1,
            plant_pid: 2,
            uds: Some(UdsFds {
                agents: vec![],
                plant: 5,
                edges: vec![(2, 7)],
            }),
            page_fd: Some(9),
            cpu: None,
        };
        let mut buf = Vec::new();
        write_config(&mut buf, &cfg).unwrap();
        assert_eq!(read_config(&mut buf.as_slice()).unwrap(), cfg);
        assert!(read_config(&mut [0xffu8; 8].as_slice()).is_err());
    }

    #[test]
    fn histograms_merge_exactly() {
        let mut a = histogram();
        for v in [100, 2000, 2000, 30_000] {
            a.record(v).unwrap();
        }
        let mut b = histogram();
        HistData::of(&a).add_to(&mut b);
        assert_eq!(a.len(), b.len());
        assert_eq!(a.value_at_quantile(0.5), b.value_at_quantile(0.5));
        assert_eq!(a.max(), b.max());
    }

    #[test]
    fn trivial_agent_uses_the_leader_or_the_neighbours() {
        let mut w = WorldMsg::default();
        fill_world(&mut w, 3, 2, 0.001);
        let l = leader(3, 0.001);
        let (e, c) = trivial_agent(0, &w, Some(&l), &[]);
        assert_eq!(e.chi, l.p);
        assert_eq!(c.tick, 3);
        let nb = EstimateMsg {
            chi: [2.0, 0.0, 0.0],
            ..Default::default()
        };
        let (e, _) = trivial_agent(1, &w, None, &[nb]);
        assert_eq!(e.chi, [2.0, 0.0, 0.0]);
    }
}
