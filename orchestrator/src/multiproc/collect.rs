//! What the supervisor gathers from its children's report lines.

use ipc_types::{
    AgentConnections, AgentEvent, AgentPorts, BridgeEvent, DeadAgent, InboxCounts, Intrusion,
    LinkAge, LinkStaleness, Percentiles, PlantDone, PlantEvent, PlantStatus, RemotePorts, RunNote,
    ServiceWiring, SignalAnswer, SignalRequest,
};
use swarm::faultlog::FaultReport;
use swarm::record::RunMetrics;

/// What a line of the plant host's bridge was.
pub(super) enum BridgeLine {
    /// The bridge's publishers for the remote followers.
    Ports(Vec<RemotePorts>),
    /// Remote follower `i` connected.
    Joined(usize),
    /// A host went away: its followers are dead.
    HostLost(String),
    /// A host's answer to the plant's signal request.
    Signalled(SignalAnswer),
    Other,
}

/// Called with (ticks done, total ticks) as the plant progresses.
pub(super) type Progress = Option<Box<dyn FnMut(u64, u64) + Send>>;

pub(super) struct Collected {
    pub done: Option<PlantDone<RunMetrics, FaultReport>>,
    /// The plant has started tick 0: agent deaths are faults from now on.
    pub ready: bool,
    pub respawn: Vec<(usize, u64)>,
    /// The plant's requests to signal followers on other hosts, for the
    /// bridge.
    pub signals: Vec<SignalRequest>,
    /// The plant's answers to live requests: (request id, accepted, message).
    pub answers: Vec<(u64, bool, String)>,
    pub notes: Vec<RunNote>,
    pub plant_status: Option<PlantStatus>,
    /// The plant's latest fault reports ([`PlantEvent::Faults`]) and the
    /// agents it declared dead: what is known if it dies before its
    /// final report.
    pub faults: Vec<FaultReport>,
    pub dead_agents: Vec<DeadAgent>,
    /// Per agent: (tick reported, link ages).
    pub link_ages: Vec<Option<(u64, Vec<LinkAge>)>>,
    pub inbox: Vec<InboxCounts>,
    pub tick: u64,
    pub wiring: Vec<ServiceWiring>,
    pub setup_ms: f64,
    pub connections: Vec<Option<AgentConnections>>,
    pub links: Vec<Vec<LinkStaleness>>,
    pub step_us: Vec<Percentiles>,
    pub link_us: Vec<Percentiles>,
    pub world_delay_us: Vec<Percentiles>,
    pub errors: Vec<String>,
    /// Samples the agents dropped because of their sender (first reports,
    /// replaced by the final counts).
    pub intrusions: Vec<Intrusion>,
}

impl Collected {
    /// Nothing reported yet by a run of `n` followers.
    pub fn new(n: usize) -> Self {
        Collected {
            done: None,
            ready: false,
            respawn: Vec::new(),
            signals: Vec::new(),
            answers: Vec::new(),
            notes: Vec::new(),
            plant_status: None,
            faults: Vec::new(),
            dead_agents: Vec::new(),
            link_ages: vec![None; n],
            inbox: vec![InboxCounts::default(); n],
            tick: 0,
            wiring: Vec::new(),
            setup_ms: 0.0,
            connections: vec![None; n],
            links: vec![Vec::new(); n],
            step_us: vec![Percentiles::default(); n],
            link_us: vec![Percentiles::default(); n],
            world_delay_us: vec![Percentiles::default(); n],
            errors: Vec::new(),
            intrusions: Vec::new(),
        }
    }

    /// One line of a child's stdout: from the plant (`agent = None`) or
    /// from a process of follower `agent`. Returns the publishers an agent
    /// reported when it connected.
    pub fn handle_line(
        &mut self,
        agent: Option<usize>,
        line: &str,
        progress: &mut Progress,
        n: usize,
    ) -> Option<AgentPorts> {
        match agent {
            None => {
                self.plant_line(line, progress);
                None
            }
            Some(i) => self.agent_line(i, line, n),
        }
    }

    /// A line of the plant host's bridge: its own publishers for the
    /// followers on other hosts, or a report of a remote agent it relays.
    /// A relayed report counts only for a follower `remote` says is on
    /// another host (it cannot speak for a local one).
    pub fn bridge_line(
        &mut self,
        line: &str,
        n: usize,
        remote: impl Fn(usize) -> bool,
    ) -> BridgeLine {
        match ipc_types::from_line::<BridgeEvent>(line) {
            Ok(BridgeEvent::Ports(ports)) => return BridgeLine::Ports(ports),
            Ok(BridgeEvent::HostLost { host }) => return BridgeLine::HostLost(host),
            Ok(BridgeEvent::Signalled(a)) => return BridgeLine::Signalled(a),
            Err(_) => {}
        }
        let agent = match ipc_types::from_line::<AgentEvent>(line) {
            Ok(ev) => ev.agent(),
            Err(e) => {
                self.errors
                    .push(format!("bridge: unreadable report ({e}): {}", line.trim()));
                return BridgeLine::Other;
            }
        };
        if !remote(agent) {
            self.errors.push(format!(
                "bridge: a report for follower {}, which is not on another host",
                agent + 1
            ));
            return BridgeLine::Other;
        }
        match self.agent_line(agent, line, n) {
            Some(_) => BridgeLine::Joined(agent),
            None => BridgeLine::Other,
        }
    }

    /// An agent's intrusion record, the newer count of one already known.
    fn intrusion(&mut self, x: Intrusion) {
        match self.intrusions.iter_mut().find(|y| {
            y.receiver == x.receiver && y.service == x.service && y.publisher == x.publisher
        }) {
            Some(y) => y.samples = y.samples.max(x.samples),
            None => self.intrusions.push(x),
        }
    }

    fn plant_line(&mut self, line: &str, progress: &mut Progress) {
        match ipc_types::from_line::<PlantEvent<RunMetrics, FaultReport>>(line) {
            Ok(PlantEvent::Ports(_)) => {}
            Ok(PlantEvent::Ready { wiring, setup_ms }) => {
                self.wiring = wiring;
                self.setup_ms = setup_ms;
                self.ready = true;
            }
            Ok(PlantEvent::Progress { tick, total }) => {
                self.tick = self.tick.max(tick);
                if let Some(p) = progress.as_mut() {
                    p(tick, total);
                }
            }
            Ok(PlantEvent::AgentDead(d)) => self.dead_agents.push(d),
            Ok(PlantEvent::Faults { tick, reports }) => {
                self.tick = self.tick.max(tick);
                self.faults = reports;
            }
            Ok(PlantEvent::Respawn { agent, tick }) => self.respawn.push((agent, tick)),
            Ok(PlantEvent::Answer {
                id,
                accepted,
                message,
            }) => self.answers.push((id, accepted, message)),
            Ok(PlantEvent::Status(st)) => {
                self.tick = self.tick.max(st.tick);
                self.plant_status = Some(st);
            }
            Ok(PlantEvent::Done(d)) => self.done = Some(*d),
            Ok(PlantEvent::Error { message }) => self.errors.push(format!("plant: {message}")),
            Ok(PlantEvent::Signal(r)) => self.signals.push(r),
            Err(e) => self
                .errors
                .push(format!("plant: unreadable report ({e}): {}", line.trim())),
        }
    }

    /// A line of follower `i`'s process. What it says of its index is not
    /// trusted: `i` is the follower the orchestrator started it as.
    fn agent_line(&mut self, i: usize, line: &str, n: usize) -> Option<AgentPorts> {
        match ipc_types::from_line::<AgentEvent>(line) {
            Ok(AgentEvent::Connected(c)) if i < n => {
                let ports = c.ports;
                self.connections[i] = Some(c);
                return Some(ports);
            }
            Ok(AgentEvent::Done {
                links,
                step_us,
                world_delay_us,
                link_us,
                inbox,
                intrusions,
                ..
            }) if i < n => {
                self.links[i] = links;
                self.step_us[i] = step_us;
                self.link_us[i] = link_us;
                self.world_delay_us[i] = world_delay_us;
                self.inbox[i] = inbox;
                for x in intrusions {
                    self.intrusion(x);
                }
            }
            Ok(AgentEvent::Intrusion { intrusion, .. }) => self.intrusion(intrusion),
            Ok(AgentEvent::Note { note, .. }) => self.notes.push(note),
            Ok(AgentEvent::Status { agent, tick, links }) if agent < n => {
                self.link_ages[agent] = Some((tick, links));
            }
            Ok(AgentEvent::Error { agent, message }) => {
                self.errors.push(format!("agent-{agent}: {message}"))
            }
            Ok(_) => {}
            Err(e) => self.errors.push(format!(
                "agent-{i}: unreadable report ({e}): {}",
                line.trim()
            )),
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plant's final report parses whatever its floats hold (issue 15:
    /// an infinite minimum used to lose the whole summary).
    #[test]
    fn a_final_report_with_non_finite_values_is_read() {
        let mut metrics = RunMetrics {
            t_last: f64::INFINITY,
            ..RunMetrics::default()
        };
        metrics.safety.min_h_per_agent_obstacle = vec![vec![Some(f64::INFINITY)]];
        metrics.tracking.max_error_m = Some(f64::NAN);
        metrics.series.err = vec![vec![f64::NAN, 1.0]];
        let fault = FaultReport {
            kind: "kill".into(),
            source: "scripted".into(),
            start_tick: 1,
            start_s: 0.001,
            end_tick: None,
            end_s: None,
            agents: vec![1],
            links: vec![],
            detected_tick: None,
            detection_ticks: None,
            detection_ms: Some(f64::NAN),
            min_h_live: None,
            min_h_all: Some(f64::NEG_INFINITY),
            max_error_live_m: f64::INFINITY,
            max_error_all_m: f64::NAN,
            resettle_s: None,
            affected_resettle_s: None,
            intruder: None,
        };
        let done = PlantDone {
            metrics,
            ticks_done: 30,
            completed: false,
            stop_cause: "diverged".into(),
            latency_us: Percentiles {
                mean: f64::NAN,
                ..Percentiles::default()
            },
            missed_ticks: 0,
            missed_per_agent: vec![0],
            overruns: 0,
            max_lateness_us: f64::INFINITY,
            dead_agents: vec![],
            loop_wall_s: 0.5,
            faults: vec![fault],
            notes: vec![],
            rejected_commands: 0,
            out_of_order_commands: 0,
            dropped_reports: 0,
            mcap_error: None,
            diverged: Some(state::Divergence {
                tick: 30,
                t: 0.03,
                leader: false,
                followers: vec![1],
            }),
            intrusions: vec![],
        };
        let line = ipc_types::to_line(&PlantEvent::<RunMetrics, FaultReport>::Done(Box::new(done)));
        let mut col = Collected::new(1);
        col.handle_line(None, &line, &mut None, 1);
        assert!(col.errors.is_empty(), "{:?}", col.errors);
        let d = col.done.expect("the final report is read");
        assert_eq!(d.diverged.map(|d| d.tick), Some(30));
        assert!(d.metrics.t_last.is_nan() && d.max_lateness_us.is_nan());
        assert_eq!(d.metrics.safety.min_h_per_agent_obstacle, vec![vec![None]]);
        assert_eq!(d.metrics.tracking.max_error_m, None);
        assert!(d.faults[0].max_error_all_m.is_nan());
        assert_eq!(d.faults[0].min_h_all, None);
    }
}
