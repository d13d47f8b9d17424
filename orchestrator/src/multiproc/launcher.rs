//! How the supervisor starts its children: the plant, the plant host's
//! bridge (a run over several hosts) and the agents, each with its launch
//! configuration.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Result;
use crossbeam_channel::{Receiver, Sender};
use ipc_types::{
    BridgeEvent, BridgeLaunch, LaunchConfig, PlantEvent, RemotePorts, Role, RunIds,
    PROTOCOL_VERSION,
};
use scenario::Scenario;

use super::children::{ChildProc, Line};
use super::{MultiOptions, Placement};

/// How the children are started: the plant's launch configuration and what
/// an agent's differs by.
pub(super) struct Launcher<'a> {
    pub base: LaunchConfig,
    pub placement: Placement,
    n_cpus: usize,
    /// The plant's pid, for the agents (0 until the plant runs).
    pub plant_pid: u32,
    agent_exe: &'a Path,
    log_dir: &'a Path,
    tx: Sender<Line>,
    /// A run over several hosts.
    hosts: Option<BridgeLaunch>,
}

impl<'a> Launcher<'a> {
    pub(super) fn new(
        scenario: &Scenario,
        opts: &MultiOptions,
        run_ids: &RunIds,
        agent_exe: &'a Path,
        log_dir: &'a Path,
        tx: Sender<Line>,
    ) -> Self {
        let n_cpus = std::thread::available_parallelism()
            .map(|x| x.get())
            .unwrap_or(1);
        let placement = opts
            .placement
            .unwrap_or_else(|| Placement::default_for(scenario, n_cpus));
        let out_dir = std::fs::canonicalize(&opts.out_dir).unwrap_or_else(|_| opts.out_dir.clone());
        let base = LaunchConfig {
            protocol: PROTOCOL_VERSION,
            role: Role::Plant,
            scenario: scenario.clone(),
            mode: opts.mode,
            run: run_ids.clone(),
            out_dir,
            orchestrator_pid: std::process::id(),
            plant_pid: 0,
            cpu: placement.cpu(0, scenario.n_followers(), n_cpus),
            rt_priority: opts.rt_priority,
            restart: false,
            law: opts.law,
            series: opts.series,
            plant_ports: ipc_types::PlantPorts::default(),
            // The plant learns which followers are remote (never signalled).
            bridge: opts.hosts.clone(),
        };
        Launcher {
            base,
            placement,
            n_cpus,
            plant_pid: 0,
            agent_exe,
            log_dir,
            tx,
            hosts: opts.hosts.clone(),
        }
    }

    /// The plant, in slot 0.
    pub(super) fn spawn_plant(&mut self, plant_exe: &Path) -> Result<ChildProc> {
        let p = ChildProc::spawn(
            "plant",
            plant_exe,
            &self.base,
            self.log_dir,
            0,
            self.tx.clone(),
        )?;
        self.plant_pid = p.pid;
        Ok(p)
    }

    /// Wait (bounded) for the plant's publisher ids, its first report, for
    /// the agents' launch configurations. Returns the other lines that
    /// arrived meanwhile (e.g. the plant's error and end when it failed).
    pub(super) fn await_plant_ports(&mut self, rx: &Receiver<Line>) -> Vec<Line> {
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut other = Vec::new();
        while Instant::now() < deadline {
            let Ok(line) = rx.recv_timeout(Duration::from_millis(20)) else {
                continue;
            };
            if let Line::Text(0, text) = &line {
                if let Ok(PlantEvent::Ports(ports)) =
                    ipc_types::from_line::<PlantEvent<serde_json::Value>>(text)
                {
                    self.base.plant_ports = ports;
                    return other;
                }
            }
            let eof = matches!(line, Line::Eof);
            other.push(line);
            if eof {
                break;
            }
        }
        other
    }

    /// The agents of the followers on this host, in order, after the
    /// plant (and the bridge); `slot_agent` gets which follower each runs.
    pub(super) fn spawn_agents(
        &mut self,
        procs: &mut Vec<ChildProc>,
        slot_agent: &mut Vec<Option<usize>>,
        n: usize,
    ) -> Result<()> {
        let deployment = self.hosts.as_ref().map(|h| &h.deployment);
        for i in 0..n {
            if deployment.is_some_and(|d| !d.on_plant_host(i)) {
                continue;
            }
            let name = ipc_types::agent_node_name(i);
            // On error, `procs` drop kills and reaps what was started.
            procs.push(self.agent(&name, i, false, procs.len())?);
            slot_agent.push(Some(i));
        }
        Ok(())
    }

    /// The plant host's bridge to the other hosts (`bridge::serve`).
    pub(super) fn bridge(
        &self,
        exe: &Path,
        hosts: &BridgeLaunch,
        slot: usize,
    ) -> Result<ChildProc> {
        let cfg = LaunchConfig {
            role: Role::Bridge,
            plant_pid: self.plant_pid,
            cpu: None,
            bridge: Some(hosts.clone()),
            ..self.base.clone()
        };
        ChildProc::spawn("bridge", exe, &cfg, self.log_dir, slot, self.tx.clone())
    }

    /// A process `name` for follower `i` in `slot` of the supervisor's list.
    pub(super) fn agent(
        &self,
        name: &str,
        i: usize,
        restart: bool,
        slot: usize,
    ) -> Result<ChildProc> {
        let cfg = LaunchConfig {
            role: Role::Agent(i as u32),
            plant_pid: self.plant_pid,
            cpu: self
                .placement
                .cpu(i + 1, self.base.scenario.n_followers(), self.n_cpus),
            restart,
            ..self.base.clone()
        };
        ChildProc::spawn(
            name,
            self.agent_exe,
            &cfg,
            self.log_dir,
            slot,
            self.tx.clone(),
        )
    }
}

/// Wait (bounded) for the publishers of the bridge in `slot`, its first
/// report. Returns them (none if it failed) and the other lines meanwhile.
pub(super) fn await_bridge_ports(
    rx: &Receiver<Line>,
    slot: usize,
) -> (Vec<RemotePorts>, Vec<Line>) {
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut other = Vec::new();
    while Instant::now() < deadline {
        let Ok(line) = rx.recv_timeout(Duration::from_millis(20)) else {
            continue;
        };
        if let Line::Text(s, text) = &line {
            if *s == slot {
                if let Ok(BridgeEvent::Ports(ports)) = ipc_types::from_line::<BridgeEvent>(text) {
                    return (ports, other);
                }
            }
        }
        let eof = matches!(line, Line::Eof);
        other.push(line);
        if eof {
            break;
        }
    }
    (Vec::new(), other)
}

/// The plant host's bridge: its slot and its publishers for the remote
/// followers (what the plant and the local agents accept for them).
pub(super) struct BridgeSlot {
    pub slot: usize,
    pub ports: Vec<RemotePorts>,
}
