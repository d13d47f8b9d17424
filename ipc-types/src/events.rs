//! Child → orchestrator reports: JSON lines on the child's stdout (one event
//! per line). Readable when debugging, and with serde_json's
//! `float_roundtrip` every finite f64 parses back bit for bit; a non-finite
//! one is written as `null` and every float is read null-tolerantly
//! ([`state::json`]), so a report always parses.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Distribution summary of a latency, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    pub count: u64,
    #[serde(deserialize_with = "state::json::lenient")]
    pub mean: f64,
    #[serde(deserialize_with = "state::json::lenient")]
    pub p50: f64,
    #[serde(deserialize_with = "state::json::lenient")]
    pub p90: f64,
    #[serde(deserialize_with = "state::json::lenient")]
    pub p99: f64,
    #[serde(deserialize_with = "state::json::lenient")]
    pub p999: f64,
    #[serde(deserialize_with = "state::json::lenient")]
    pub max: f64,
}

/// What one agent opened, in its own words (sent once its ports are connected).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentConnections {
    pub agent: usize,
    pub pid: u32,
    /// Its publishers (what the plant and its neighbours will accept).
    pub ports: crate::AgentPorts,
    /// Services this agent subscribed to.
    pub subscribed: Vec<String>,
    /// Services this agent publishes on.
    pub published: Vec<String>,
    /// Subscribed to `<run>/world`.
    pub world: bool,
    /// Subscribed to `<run>/leader` (only with a_i0 = 1).
    pub leader: bool,
    /// Followers whose `<run>/estimate/<j>` this agent subscribed to (sorted).
    pub neighbour_estimates: Vec<usize>,
}

/// One service as iceoryx2's own service listing shows it just before tick 0
/// (collected by the plant with `ipc::Service::list`): the nodes that have
/// it open. Node names are the process roles (`plant`, `agent-3`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ServiceWiring {
    pub service: String,
    /// Sorted node names.
    pub nodes: Vec<String>,
}

/// Per directed link j → i (agent i reading agent j's estimate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LinkStaleness {
    /// Publishing neighbour j.
    pub from: usize,
    /// Reading agent i.
    pub to: usize,
    /// Ticks k ≥ 1 where the estimate used was older than k − 1.
    pub stale_ticks: u64,
    /// Ticks k ≥ 1 where no usable estimate existed (the neighbour dropped out of the sums).
    pub missing_ticks: u64,
    /// Largest age (k − 1 − tick of the estimate used), in ticks.
    pub max_age_ticks: u64,
}

/// An agent the plant stopped waiting for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DeadAgent {
    pub agent: usize,
    /// First tick at which its input was forced to zero.
    pub tick: u64,
    pub reason: String,
}

/// One line of the run's log (`summary.json` → `events`), stamped with the
/// tick it happened at; `order` sorts lines of one tick as the in-process
/// reference writes them (0: the plant's kills and restarts, then i + 1 for
/// follower i's own reports).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunNote {
    pub tick: u64,
    pub order: usize,
    pub text: String,
}

/// A follower as the plant sees it right now (`orchestrator status`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentLive {
    pub agent: usize,
    pub pid: u32,
    /// `ok`, `stale`, `hold`, `brake`, `dead`, `stalled`, `restarting`.
    pub state: String,
    /// Ticks since the newest command of this agent arrived (None: none yet).
    pub command_age_ticks: Option<u64>,
    /// Realtime: ticks whose command missed its deadline.
    pub missed: u64,
}

/// The plant's periodic state report (about every 100 ms of wall time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantStatus {
    pub tick: u64,
    pub t: f64,
    pub total: u64,
    pub agents: Vec<AgentLive>,
    /// Realtime: ticks with at least one missed command.
    pub missed_ticks: u64,
    /// Invalid commands rejected so far (non-finite or outside U).
    pub rejected_commands: u64,
}

/// Age of the newest usable estimate on one link, as its receiver sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkAge {
    pub from: usize,
    pub to: usize,
    /// Ticks since the estimate was sent (None: nothing received yet).
    pub age_ticks: Option<u64>,
    /// Older than `runtime.neighbour_stale_ticks`: dropped from the sums (16).
    pub silent: bool,
}

/// What an agent's inbox did with its neighbours' estimates
/// (`swarm::inbox::InboxStats`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct InboxCounts {
    pub received: u64,
    pub dropped_by_fault: u64,
    pub delayed_by_fault: u64,
    /// Non-finite or out-of-order estimates rejected.
    pub rejected: u64,
}

/// An agent process that ended during the run (killed, crashed, fenced).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentExit {
    pub agent: usize,
    pub pid: u32,
    /// "killed by signal 9 (SIGKILL)", "exited with status 0", ...
    pub exit: String,
    /// The plant's tick when the orchestrator reaped it (from its progress reports).
    pub near_tick: u64,
}

/// Orchestrator → plant (one JSON line on the plant's stdin): a live fault,
/// applied at the start of the plant's next tick exactly like a scripted one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PlantCommand {
    /// Start `kind` now, for `duration_ticks` (None: to the end of the run).
    Fault {
        kind: scenario::FaultKind,
        duration_ticks: Option<u64>,
    },
    /// Start the (dead) agent again, fresh.
    Restart { agent: usize },
    /// The orchestrator sent SIGKILL to the agent's process `pid` at
    /// `at_ns` (CLOCK_MONOTONIC): the onset its loss is measured from.
    Killed { agent: usize, pid: u32, at_ns: u64 },
    /// Follower `agent`'s process is connected: the pid the orchestrator
    /// spawned, and the publishers it reported on its own stdout. The plant
    /// waits for one per agent before tick 0 (and for a restarted agent).
    Joined {
        agent: usize,
        pid: u32,
        ports: crate::AgentPorts,
    },
    /// Follower `agent`'s process is out of reach (its host left the run):
    /// dead from now on, reported as a live kill.
    Lost { agent: usize, reason: String },
    /// The answer to the plant's [`PlantEvent::Signal`] for a follower on
    /// another host, relayed from that host.
    Signalled(SignalAnswer),
}

/// Orchestrator → plant: one [`PlantCommand`], numbered; the plant answers
/// every request with a [`PlantEvent::Answer`] of the same `id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantRequest {
    pub id: u64,
    pub command: PlantCommand,
}

/// Final report of the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantDone<M, F = serde_json::Value> {
    /// `swarm::record::RunMetrics`.
    pub metrics: M,
    /// Ticks integrated.
    pub ticks_done: u64,
    /// All ticks of the scenario were run.
    pub completed: bool,
    /// Why the loop ended ("completed", "stop requested", "SIGTERM", "orchestrator gone").
    pub stop_cause: String,
    /// Plant publishes world k → last command of tick k received.
    pub latency_us: Percentiles,
    /// Realtime: ticks where at least one live agent's command of that tick
    /// had not arrived by the next deadline (zero-order hold used the older one).
    pub missed_ticks: u64,
    /// Realtime: per agent, ticks whose command arrived late or never.
    pub missed_per_agent: Vec<u64>,
    /// Realtime: ticks the plant itself started later than one tick after its deadline.
    pub overruns: u64,
    /// Realtime: largest lateness of a tick start behind its deadline, µs.
    #[serde(deserialize_with = "state::json::lenient")]
    pub max_lateness_us: f64,
    pub dead_agents: Vec<DeadAgent>,
    /// Wall time of the tick loop (tick 0 to the end), seconds.
    #[serde(deserialize_with = "state::json::lenient")]
    pub loop_wall_s: f64,
    /// One report per fault, scripted then live (`plant::faultlog::FaultReport`).
    pub faults: Vec<F>,
    /// The plant's lines of the run log (kills, restarts, losses).
    #[serde(default)]
    pub notes: Vec<RunNote>,
    /// Commands rejected by the failsafe (non-finite or outside U).
    #[serde(default)]
    pub rejected_commands: u64,
    /// Commands stamped with a tick other than the current one (out of order).
    #[serde(default)]
    pub out_of_order_commands: u64,
    /// The run ended because a state diverged (`swarm::diverge`).
    #[serde(default)]
    pub diverged: Option<state::Divergence>,
    /// Samples the plant dropped because of their sender.
    #[serde(default)]
    pub intrusions: Vec<crate::Intrusion>,
    /// Progress and status reports dropped because the orchestrator was
    /// not reading (its pipe was full).
    #[serde(default)]
    pub dropped_reports: u64,
    /// `run.mcap` could not be written: why (the run's other results stand).
    #[serde(default)]
    pub mcap_error: Option<String>,
}

/// Events of the plant process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PlantEvent<M, F = serde_json::Value> {
    /// The plant's publishers exist (its first report): the orchestrator
    /// starts the agents with these ids.
    Ports(crate::PlantPorts),
    /// Every agent is connected; tick 0 starts now.
    Ready {
        wiring: Vec<ServiceWiring>,
        setup_ms: f64,
    },
    /// `tick` of `total` ticks done.
    Progress { tick: u64, total: u64 },
    /// An agent stopped answering (the failsafe flies its UAV from then on).
    AgentDead(DeadAgent),
    /// Start agent `agent` again (a restart): the orchestrator spawns a
    /// fresh process; the plant has removed the dead node's iceoryx2
    /// resources and waits for the new agent's readiness.
    Respawn { agent: usize, tick: u64 },
    /// Periodic state (for `orchestrator status`).
    Status(PlantStatus),
    /// What became of request `id`: applied (`accepted`) or refused, and
    /// the plant's words on it.
    Answer {
        id: u64,
        accepted: bool,
        message: String,
    },
    /// The fault reports so far, at tick `tick` (about once a second while
    /// there are any): what the orchestrator reports if the plant dies
    /// before its final report.
    Faults { tick: u64, reports: Vec<F> },
    /// The run's files are written.
    Done(Box<PlantDone<M, F>>),
    /// A fatal error; the plant exits non-zero after this.
    Error { message: String },
    /// Signal a follower's process on another host: the orchestrator hands
    /// it to its host's bridge, which asks that host's daemon.
    Signal(SignalRequest),
}

/// Events of an agent process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum AgentEvent {
    Connected(AgentConnections),
    /// Clean exit after the plant's stop.
    Done {
        agent: usize,
        ticks: u64,
        links: Vec<LinkStaleness>,
        /// Step wall time (inputs taken in → estimate sent), µs.
        step_us: Percentiles,
        /// Plant publishes the world → this agent has received it, µs.
        world_delay_us: Percentiles,
        /// A neighbour's estimate sent → taken in by this agent at the start
        /// of the tick that uses it, µs (every link into this agent).
        #[serde(default)]
        link_us: Percentiles,
        /// What the inbox accepted and rejected.
        #[serde(default)]
        inbox: InboxCounts,
        /// Samples this agent dropped because of their sender.
        #[serde(default)]
        intrusions: Vec<crate::Intrusion>,
    },
    /// The first sample from a publisher this agent does not accept
    /// (sent at once; the final counts come with `Done`).
    Intrusion {
        agent: usize,
        intrusion: crate::Intrusion,
    },
    Error {
        agent: usize,
        message: String,
    },
    /// A line for the run's log (e.g. cut off from the leader), sent at once.
    Note {
        agent: usize,
        note: RunNote,
    },
    /// Periodic link ages (for `orchestrator status`).
    Status {
        agent: usize,
        tick: u64,
        links: Vec<LinkAge>,
    },
}

impl AgentEvent {
    /// The follower the event is about, in the sender's words.
    pub fn agent(&self) -> usize {
        match self {
            AgentEvent::Connected(c) => c.agent,
            AgentEvent::Done { agent, .. }
            | AgentEvent::Intrusion { agent, .. }
            | AgentEvent::Error { agent, .. }
            | AgentEvent::Note { agent, .. }
            | AgentEvent::Status { agent, .. } => *agent,
        }
    }
}

/// The publishers a bridge opened on its host for a follower of another
/// host: what that host's receivers accept for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RemotePorts {
    pub agent: usize,
    pub ports: crate::AgentPorts,
}

/// Events of the plant host's bridge (its other lines are the remote
/// agents' [`AgentEvent`]s it relays).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum BridgeEvent {
    /// Its publishers for the remote followers (its first report): the
    /// orchestrator passes them to the plant when a remote agent joins.
    Ports(Vec<RemotePorts>),
    /// Host `host` went away (its daemon or its link) before its agents
    /// were done: they are dead.
    HostLost { host: String },
    /// A host's answer to a [`SignalRequest`].
    Signalled(SignalAnswer),
}

/// A signal the plant sends to a follower's process (on another host: by
/// name, since signal numbers are the host's business).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RemoteSignal {
    /// SIGKILL (a `kill` fault, a fence).
    Kill,
    /// SIGSTOP (a `stall`).
    Stop,
    /// SIGCONT (a stall's end).
    Cont,
}

impl RemoteSignal {
    /// This host's signal number.
    pub fn number(self) -> i32 {
        match self {
            RemoteSignal::Kill => libc::SIGKILL,
            RemoteSignal::Stop => libc::SIGSTOP,
            RemoteSignal::Cont => libc::SIGCONT,
        }
    }
}

/// Plant → orchestrator → plant host's bridge → the follower's host (its
/// `join` daemon, which started the process): signal follower `agent`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SignalRequest {
    /// The plant's number for the request, repeated in the answer.
    pub id: u64,
    pub agent: usize,
    pub signal: RemoteSignal,
}

/// The follower's host → back to the plant: whether the signal took
/// effect (`Kill`: the process is gone; `Stop`: it is stopped; `Cont`:
/// sent), and if not, why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SignalAnswer {
    pub id: u64,
    pub agent: usize,
    pub signal: RemoteSignal,
    pub done: bool,
    pub message: String,
}

/// Encode one event as a JSON line (with the trailing newline).
pub fn to_line<T: Serialize>(ev: &T) -> String {
    let mut s = serde_json::to_string(ev).unwrap_or_else(|e| {
        format!("{{\"Error\":{{\"message\":\"event not serialisable: {e}\"}}}}")
    });
    s.push('\n');
    s
}

/// Decode one JSON line.
pub fn from_line<T: DeserializeOwned>(line: &str) -> Result<T, serde_json::Error> {
    serde_json::from_str(line.trim_end())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_survive_a_json_line_bit_for_bit() {
        let awkward = [
            0.1 + 0.2,
            1.0 / 3.0,
            std::f64::consts::PI * 1e-300,
            -2.2250738585072014e-308,
            123456789.12345679,
        ];
        let ev: PlantEvent<Vec<f64>> = PlantEvent::Done(Box::new(PlantDone {
            metrics: awkward.to_vec(),
            ticks_done: 3,
            completed: true,
            stop_cause: "completed".into(),
            latency_us: Percentiles::default(),
            missed_ticks: 0,
            missed_per_agent: vec![0, 1],
            overruns: 0,
            max_lateness_us: 0.0,
            dead_agents: vec![],
            loop_wall_s: 0.5,
            faults: vec![],
            notes: vec![],
            rejected_commands: 0,
            out_of_order_commands: 0,
            diverged: None,
            intrusions: vec![],
            dropped_reports: 0,
            mcap_error: None,
        }));
        let line = to_line(&ev);
        assert!(line.ends_with('\n'));
        let back: PlantEvent<Vec<f64>> = from_line(&line).unwrap();
        match back {
            PlantEvent::Done(d) => {
                for (a, b) in d.metrics.iter().zip(awkward.iter()) {
                    assert_eq!(a.to_bits(), b.to_bits());
                }
            }
            other => panic!("wrong event {other:?}"),
        }
    }

    #[test]
    fn plant_commands_round_trip() {
        let cmds = [
            PlantCommand::Fault {
                kind: scenario::FaultKind::Delay {
                    links: vec![(1, 2)],
                    ticks: 30,
                },
                duration_ticks: Some(500),
            },
            PlantCommand::Restart { agent: 3 },
            PlantCommand::Killed {
                agent: 1,
                pid: 77,
                at_ns: 5_000_000_000,
            },
            PlantCommand::Joined {
                agent: 2,
                pid: 77,
                ports: crate::AgentPorts {
                    estimate: crate::PortId(u128::MAX),
                    command: crate::PortId(1),
                },
            },
        ];
        for (id, command) in cmds.into_iter().enumerate() {
            let r = PlantRequest {
                id: id as u64,
                command,
            };
            let back: PlantRequest = from_line(&to_line(&r)).unwrap();
            assert_eq!(back, r);
        }
    }
}
