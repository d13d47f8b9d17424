//! The multi-process runtime behind `orchestrator up`: one `plant` process
//! (the tick master) and one `agent` process per follower, talking over
//! iceoryx2 shared memory (docs/ARCHITECTURE.md "One tick, step by step").
//!
//! [`run`]:
//! 1. removes what dead orchestrators left (the iceoryx2 roots in the user's
//!    base directory whose lock nobody holds, and their shared memory:
//!    [`ipc_types::root`]);
//! 2. creates a private iceoryx2 prefix and root for this run, owner-only,
//!    and holds its lock for the whole run ([`ipc_types::RunRoot`]), so
//!    concurrent runs never see each other and no sweep removes this one;
//! 3. spawns the plant, then the agents (launch configuration on stdin);
//!    the plant starts tick 0 once every agent reports its ports connected;
//! 4. supervises: progress from the plant, Ctrl-C/SIGTERM (or the caller's
//!    stop flag) and a failed plant stop the run — the plant is asked to
//!    stop (it finishes `trajectory.csv` and reports partial metrics), then
//!    the agents stop on the plant's stop message; stragglers get SIGTERM,
//!    then SIGKILL. Once the plant has started tick 0, the death of an agent
//!    (a scripted kill, `kill -9` by a user, `orchestrator kill`, a crash) is
//!    a fault, not a failure: the child is reaped, the plant flies its UAV
//!    with the failsafe, and the run goes on (exit status 0 at the end). The
//!    plant asks for restarts ([`PlantEvent::Respawn`]); a fresh agent
//!    process is spawned for them. Live commands are served on
//!    `<run>/control.sock` ([`crate::live`]);
//! 5. reaps every child, removes the run's shared memory and iceoryx2 root,
//!    writes `connections.json` (who opened which service; a first version
//!    is written when tick 0 starts) and returns what `summary.json` needs.
//!
//! The root also holds `run.json` ([`crate::introspect::RunRecord`]): where
//! the run directory is, for `orchestrator list|echo|hz|logs`.

pub mod children;
mod collect;
mod control;
mod intrusion;
mod launcher;
mod supervisor;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use ipc_types::root::{base_dir, sweep_dead_runs};
use ipc_types::{
    AgentConnections, AgentExit, DeadAgent, InboxCounts, LinkStaleness, Percentiles, RunIds,
    RunRoot, ServiceWiring, MAX_FOLLOWERS, MAX_OBSTACLES,
};
use scenario::{Mode, Scenario};
use swarm::faultlog::FaultReport;
use swarm::record::RunMetrics;

use supervisor::supervise;

#[cfg(doc)]
use ipc_types::PlantEvent;

pub use ipc_types::{AgentConnections as Connections, LinkStaleness as Link};

/// Options of a multi-process run.
pub struct MultiOptions {
    /// Lockstep or realtime (the scenario's own mode is ignored).
    pub mode: Mode,
    /// The run directory (must exist or be creatable); the plant writes
    /// `trajectory.csv` into it, children's logs go to `logs/`.
    pub out_dir: PathBuf,
    /// Where the `plant` and `agent` executables are; default: the
    /// directory of the current executable (or its parent, for test
    /// binaries in `target/<profile>/deps`).
    pub bin_dir: Option<PathBuf>,
    /// Called with (ticks done, total ticks) as the plant progresses.
    pub progress: Option<Box<dyn FnMut(u64, u64) + Send>>,
    /// An extra stop flag (e.g. the CLI's own signal flag); SIGINT/SIGTERM
    /// are caught by [`run`] itself as well.
    pub stop: Option<Arc<AtomicBool>>,
    /// Where the processes run; `None`: [`Placement::default_for`] the
    /// scenario. `SAFESWARM_PIN_CPUS` (free, spread or one; 1 = spread,
    /// 0 = free) sets it too.
    pub placement: Option<Placement>,
    /// The realtime priority of the run's processes (`runtime::sched`:
    /// lockstep SCHED_RR, realtime SCHED_FIFO with the plant one above);
    /// default `runtime::sched::default_priority` of the mode (1 lockstep,
    /// 10 realtime); `None`: the normal policy.
    pub rt_priority: Option<i32>,
    /// The agents' control law (the paper's; the bench's trivial one).
    pub law: ipc_types::LawChoice,
    /// The plant keeps the figures' series (`RunMetrics::series`); false
    /// for a run whose figures are not drawn (its final report is ~8 MB
    /// lighter at 64 followers, ~0.1 s less after the tick loop).
    pub series: bool,
    /// A run over several hosts: the deployment and the endpoint of the
    /// plant host's bridge (the `bridge` executable, started beside the
    /// plant; the other hosts join with `orchestrator join`).
    pub hosts: Option<ipc_types::BridgeLaunch>,
}

impl MultiOptions {
    pub fn new(mode: Mode, out_dir: impl Into<PathBuf>) -> Self {
        Self {
            mode,
            out_dir: out_dir.into(),
            bin_dir: None,
            progress: None,
            stop: None,
            placement: std::env::var("SAFESWARM_PIN_CPUS")
                .ok()
                .and_then(|v| Placement::parse(&v)),
            rt_priority: Some(runtime::sched::default_priority(mode)),
            law: ipc_types::LawChoice::Paper,
            series: true,
            hosts: None,
        }
    }
}

/// Why the run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// Every tick ran.
    Completed,
    /// SIGINT/SIGTERM (or the caller's stop flag).
    Interrupted,
    /// A child process failed (which and why).
    ChildFailed(String),
    /// The plant ended without its final report (killed, crashed): how.
    /// What the orchestrator knows is reported instead: the ticks from its
    /// last reports and `trajectory.csv`, the faults it was last told of.
    PlantDied(String),
    /// The plant found a non-finite state and ended the run (`swarm::diverge`).
    Diverged,
}

/// CPU use of one child over the whole run (from `wait4`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProcessUsage {
    /// `plant` or `agent-<i>`.
    pub name: String,
    pub pid: u32,
    pub user_s: f64,
    pub sys_s: f64,
    /// (user + sys) / wall time of the run, in % of one core.
    pub cpu_percent: f64,
    pub max_rss_kb: u64,
    /// How it ended ("exited with status 0", "killed by signal 9 (SIGKILL)").
    pub exit: String,
}

/// Everything a multi-process run produced (what `summary.json` needs).
#[derive(Debug, Clone)]
pub struct MultiOutcome {
    /// A run over several hosts: the plant host's bridge's publishers for
    /// each remote follower (what the plant and the local agents accepted
    /// for it).
    pub bridge_ports: Vec<ipc_types::RemotePorts>,
    /// The plant's metrics; `None` only if the plant died before reporting
    /// (then `trajectory.csv` ends at the plant's last flush and `stop`
    /// says why).
    pub metrics: Option<RunMetrics>,
    pub plant_pid: u32,
    pub agent_pids: Vec<u32>,
    pub ticks_done: u64,
    pub stop: StopReason,
    /// Round trip per tick: plant publishes world → last command of that tick received.
    pub latency_us: Percentiles,
    /// Realtime: ticks where a live agent's command of that tick missed its deadline.
    pub missed_ticks: u64,
    /// Realtime: per agent, ticks whose command missed the deadline.
    pub missed_per_agent: Vec<u64>,
    /// Realtime: ticks the plant started more than one tick late.
    pub overruns: u64,
    /// Realtime: largest lateness of a tick start behind its deadline, µs.
    pub max_lateness_us: f64,
    /// Where the processes ran.
    pub placement: Placement,
    /// Their realtime priority once the tick loop began (`runtime::sched`;
    /// `None`: the normal policy). A process the system refused says so
    /// in its log.
    pub rt_priority: Option<i32>,
    /// Per directed link j → i: ticks where the estimate used was older than k−1.
    pub link_staleness: Vec<LinkStaleness>,
    /// What each agent opened, in its own words (sorted by agent).
    pub connections: Vec<AgentConnections>,
    /// iceoryx2's own listing of the run's services and the nodes that had
    /// them open just before tick 0.
    pub wiring: Vec<ServiceWiring>,
    /// Agents the plant stopped waiting for.
    pub dead_agents: Vec<DeadAgent>,
    /// Controller step time per agent, µs (sorted by agent).
    pub agent_step_us: Vec<Percentiles>,
    /// Per agent: estimate links into it (sent → taken in).
    pub agent_link_us: Vec<Percentiles>,
    /// Per agent: plant publishes the world → the agent has it, µs.
    pub agent_world_delay_us: Vec<Percentiles>,
    /// CPU use per process.
    pub processes: Vec<ProcessUsage>,
    /// Spawn to first tick, ms.
    pub setup_ms: f64,
    /// Wall time of the plant's tick loop, s.
    pub loop_wall_s: f64,
    /// Wall time of the whole run (spawn to clean-up), s.
    pub wall_s: f64,
    /// The run's iceoryx2 ids (prefix, root).
    pub run: RunIds,
    /// Stale runs of dead orchestrators removed at start-up.
    pub swept_stale_runs: Vec<String>,
    /// Files of this run still present after clean-up (should be empty).
    pub leftovers: Vec<PathBuf>,
    /// Output files that could not be written at the end (e.g. a full
    /// disk), each naming its file; the summary is written all the same.
    pub output_errors: Vec<String>,
    /// One report per fault (scripted, then live), from the plant's fault log.
    pub faults: Vec<FaultReport>,
    /// The run's log: kills, restarts, losses, followers cut off (in tick order).
    pub events: Vec<String>,
    /// Commands the plant rejected (non-finite or outside U).
    pub rejected_commands: u64,
    /// Who diverged, when the run ended on a divergence.
    pub diverged: Option<state::Divergence>,
    /// Commands stamped with a tick other than the current one.
    pub out_of_order_commands: u64,
    /// Agent processes that ended during the run.
    pub agent_exits: Vec<AgentExit>,
    /// Agent processes started again (restarts): (follower 0-based, pid, plant tick).
    pub restarts: Vec<(usize, u32, u64)>,
    /// The plant's progress and status reports it dropped because the
    /// orchestrator was not reading.
    pub dropped_reports: u64,
    /// Per agent: what its inbox accepted and rejected (the last process of each agent).
    pub inbox: Vec<InboxCounts>,
}

impl MultiOutcome {
    /// Extra top-level keys for `summary.json` (everything of the outcome
    /// the common summary does not already hold): `connections` (each
    /// agent's own report of what it opened), `iceoryx2_services`
    /// (iceoryx2's listing: service → nodes that had it open at tick 0),
    /// `link_staleness` (per directed link), `realtime` (missed deadlines per
    /// agent, overruns, lateness), `dead_agents`, `process_usage` (CPU per
    /// process), `agent_step_us`, `latency_us_detail` (with count and mean),
    /// `setup_ms`, `loop_wall_s`, `leftovers`, `output_errors`, and `iceoryx2` (prefix, root,
    /// stale runs swept at start-up).
    pub fn summary_extra(&self) -> serde_json::Map<String, serde_json::Value> {
        use serde_json::{json, to_value, Value};
        let mut m = serde_json::Map::new();
        let v = |x: Result<Value, serde_json::Error>| x.unwrap_or(Value::Null);
        m.insert(
            "realtime".into(),
            json!({
                "missed_per_agent": self.missed_per_agent,
                "overruns": self.overruns,
                "max_lateness_us": self.max_lateness_us,
            }),
        );
        m.insert("placement".into(), self.placement.label().into());
        m.insert("rt_priority".into(), json!(self.rt_priority));
        m.insert("link_staleness".into(), v(to_value(&self.link_staleness)));
        m.insert("connections".into(), v(to_value(&self.connections)));
        m.insert("iceoryx2_services".into(), v(to_value(&self.wiring)));
        m.insert("dead_agents".into(), v(to_value(&self.dead_agents)));
        m.insert("agent_step_us".into(), v(to_value(&self.agent_step_us)));
        m.insert("agent_link_us".into(), v(to_value(&self.agent_link_us)));
        m.insert(
            "agent_world_delay_us".into(),
            v(to_value(&self.agent_world_delay_us)),
        );
        m.insert("process_usage".into(), v(to_value(&self.processes)));
        m.insert("latency_us_detail".into(), v(to_value(self.latency_us)));
        m.insert("setup_ms".into(), json!(self.setup_ms));
        m.insert("loop_wall_s".into(), json!(self.loop_wall_s));
        m.insert("leftovers".into(), v(to_value(&self.leftovers)));
        m.insert("output_errors".into(), v(to_value(&self.output_errors)));
        m.insert("faults".into(), v(to_value(&self.faults)));
        m.insert("events".into(), v(to_value(&self.events)));
        m.insert("rejected_commands".into(), json!(self.rejected_commands));
        m.insert(
            "out_of_order_commands".into(),
            json!(self.out_of_order_commands),
        );
        m.insert("agent_exits".into(), v(to_value(&self.agent_exits)));
        m.insert(
            "restarts".into(),
            Value::Array(
                self.restarts
                    .iter()
                    .map(|(a, pid, tick)| json!({ "agent": a + 1, "pid": pid, "tick": tick }))
                    .collect(),
            ),
        );
        m.insert("inbox".into(), v(to_value(&self.inbox)));
        m.insert("dropped_reports".into(), json!(self.dropped_reports));
        m.insert(
            "iceoryx2".into(),
            json!({
                "prefix": self.run.iox_prefix,
                "root": self.run.iox_root,
                "swept_stale_runs": self.swept_stale_runs,
            }),
        );
        m
    }
}

/// Locate the `plant` and `agent` executables.
pub fn find_binaries(bin_dir: Option<&Path>) -> Result<(PathBuf, PathBuf)> {
    let mut dirs = Vec::new();
    match bin_dir {
        Some(d) => dirs.push(d.to_path_buf()),
        None => {
            let exe = std::env::current_exe().context("locating the current executable")?;
            if let Some(d) = exe.parent() {
                dirs.push(d.to_path_buf());
                if d.file_name().is_some_and(|n| n == "deps") {
                    if let Some(p) = d.parent() {
                        dirs.push(p.to_path_buf());
                    }
                }
            }
        }
    }
    for d in &dirs {
        let (p, a) = (d.join("plant"), d.join("agent"));
        if p.is_file() && a.is_file() {
            return Ok((p, a));
        }
    }
    bail!(
        "the plant and agent executables were not found in {} (build them: cargo build --workspace)",
        dirs.iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Check what the runtime itself requires of a scenario (the scenario crate
/// validates the physics).
pub fn check_scenario(s: &Scenario) -> Result<()> {
    let n = s.n_followers();
    if n == 0 || n > MAX_FOLLOWERS {
        bail!("{n} followers: the multi-process runtime supports 1..={MAX_FOLLOWERS}");
    }
    if s.obstacles.len() > MAX_OBSTACLES {
        bail!(
            "{} obstacles: the multi-process runtime supports at most {MAX_OBSTACLES}",
            s.obstacles.len()
        );
    }
    if s.ticks() == 0 {
        bail!(
            "the scenario has no ticks (duration {} s, dt {} s)",
            s.duration,
            s.dt
        );
    }
    Ok(())
}

/// Where the plant and the agents run.
///
/// Measured on this machine class (2 vCPUs of a VM):
/// - lockstep: under the normal policy a loaded machine (a compiler on one
///   core) made pinned yield-polling processes take 272 s for the paper run
///   instead of 6 s; under SCHED_RR (`runtime::sched`) the run's processes
///   come before any ordinary load, and the 64-follower swarm (5 s) took
///   4.5–4.9 s pinned in blocks while three compilers ran at idle
///   priority, 12.8–18.7 s for the build before (normal policy);
/// - realtime at 1 kHz: a sleeping process on this VM wakes more than 1 ms
///   late on ~0.1 % of its wake-ups (a bare C `clock_nanosleep` loop,
///   SCHED_FIFO, pinned: 24–33 of 30 000), and every agent on a second vCPU
///   adds its own late wake-ups: 13–106 missed ticks in 30 s with the
///   kernel placing the processes, 0–1 in six runs with every process on
///   CPU 0, where the plant's wake-up is the only one that matters (a late
///   plant is an overrun, not a miss).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// The kernel places every process.
    Free,
    /// Plant on CPU 0, agent i on CPU (i + 1) mod cpus.
    Spread,
    /// As many processes per CPU as `Spread`, but graph neighbours in
    /// index order side by side: agents 0, 1, … fill CPU 1, then CPU 2, …,
    /// then CPU 0 (with the plant), so that most estimate links of a ring
    /// or grid stay on one core.
    Blocks,
    /// Every process on CPU 0.
    One,
}

impl Placement {
    pub const NAMES: &'static str = "free, spread, blocks or one";

    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "free" | "0" | "false" | "no" => Some(Placement::Free),
            "spread" | "1" | "true" | "yes" => Some(Placement::Spread),
            "blocks" => Some(Placement::Blocks),
            "one" => Some(Placement::One),
            _ => None,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Placement::Free => "free",
            Placement::Spread => "spread",
            Placement::Blocks => "blocks",
            Placement::One => "one",
        }
    }

    /// Realtime: one CPU while every agent's worst-case step (~30 µs with
    /// an active barrier) fits a quarter of the tick (at 1 kHz: up to 8
    /// agents), else `Spread`: graph neighbours near an obstacle engage
    /// their barriers together, and alternating CPUs shares that load
    /// (swarm64, 10 s at 1 kHz: 2.1 % of ticks missed spread, 3.0 %
    /// blocks). Lockstep: a CPU of its own for every process when there
    /// are enough (`Spread`), else graph neighbours side by side
    /// (`Blocks`), so that each core's round of turns (`runtime::sched`)
    /// holds a fixed share of the swarm.
    pub fn default_for(scenario: &Scenario, n_cpus: usize) -> Self {
        let n = scenario.n_followers();
        let worst_tick_s = n as f64 * 30e-6;
        match scenario.mode {
            Mode::Realtime if worst_tick_s <= scenario.dt / 4.0 => Placement::One,
            Mode::Realtime => Placement::Spread,
            _ if n < n_cpus => Placement::Spread,
            _ => Placement::Blocks,
        }
    }

    /// The CPU of process `slot` (0 = the plant, 1 + i = agent i) of a run
    /// with `n` agents on a machine with `n_cpus` CPUs.
    pub fn cpu(self, slot: usize, n: usize, n_cpus: usize) -> Option<usize> {
        match self {
            Placement::Free => None,
            Placement::One => Some(0),
            Placement::Spread | Placement::Blocks if n_cpus <= 1 => None,
            Placement::Spread => Some(slot % n_cpus),
            Placement::Blocks if slot == 0 => Some(0),
            Placement::Blocks => {
                // Spread's count per CPU (the plant is one of CPU 0's).
                let count = |c: usize| (0..=n).filter(|s| s % n_cpus == c).count();
                let mut first = 0; // first agent of the CPU being filled
                for c in (1..n_cpus).chain(std::iter::once(0)) {
                    let take = if c == 0 { count(0) - 1 } else { count(c) };
                    if slot - 1 < first + take {
                        return Some(c);
                    }
                    first += take;
                }
                Some(0)
            }
        }
    }
}

/// Run `scenario` as 1 plant + N agent processes.
pub fn run(scenario: &Scenario, mut opts: MultiOptions) -> Result<MultiOutcome> {
    check_scenario(scenario)?;
    let (plant_exe, agent_exe) = find_binaries(opts.bin_dir.as_deref())?;
    let n = scenario.n_followers();
    let bridge_exe = match &opts.hosts {
        Some(h) if h.deployment.remote_hosts().next().is_some() => {
            let p = plant_exe.with_file_name("bridge");
            if !p.is_file() {
                bail!(
                    "{} not found (build it: cargo build --workspace)",
                    p.display()
                );
            }
            Some(p)
        }
        _ => None,
    };
    let base = base_dir();
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating {}", opts.out_dir.display()))?;
    let log_dir = opts.out_dir.join("logs");
    std::fs::create_dir(&log_dir).with_context(|| format!("creating {}", log_dir.display()))?;

    let swept = sweep_dead_runs(&base).context("removing what dead runs left")?;
    let root = RunRoot::create(&base, std::process::id()).context("the run's iceoryx2 root")?;
    let run_ids = root.ids().clone();
    let record = crate::introspect::RunRecord::new(&run_ids, scenario, opts.mode, &opts.out_dir);
    if let Err(e) = record.write(&run_ids) {
        eprintln!("warning: `orchestrator list` will not show this run: {e:#}");
    }

    // Signals set a flag; the run then shuts down in order.
    let interrupted = Arc::new(AtomicBool::new(false));
    let signals = crate::signals::StopSignals::register(&interrupted)
        .context("installing the signal handlers")?;
    let result = supervise(
        scenario,
        &mut opts,
        &run_ids,
        &plant_exe,
        &agent_exe,
        bridge_exe.as_deref(),
        &log_dir,
        &interrupted,
        n,
    );
    drop(signals);
    // Whatever happened: every child is reaped by now (ChildProc's Drop kills
    // stragglers); remove the run's files, then let go of its lock.
    drop(root);
    let leftovers = run_ids.leftovers();
    let mut out = result?;
    out.swept_stale_runs = swept;
    out.leftovers = leftovers;
    let bridged = bridged_links(scenario, opts.hosts.as_ref(), &out.bridge_ports);
    // A file that cannot be written must not cost the summary.
    if let Err(e) = write_connections(
        &opts.out_dir,
        &out.connections,
        &out.wiring,
        &out.run,
        &bridged,
    ) {
        out.output_errors.push(format!("{e:#}"));
    }
    Ok(out)
}

/// The file with the run's wiring, in the run directory.
pub const CONNECTIONS_FILE: &str = "connections.json";

/// `connections.json`'s `zenoh`: a run over several hosts, each follower's
/// host, the estimate links (1-based) that go over Zenoh and, per remote
/// follower, the publishers the plant's host accepted for it (`stand_ins`,
/// its bridge's); `null` on one host.
fn bridged_links(
    scenario: &Scenario,
    hosts: Option<&ipc_types::BridgeLaunch>,
    stand_ins: &[ipc_types::RemotePorts],
) -> serde_json::Value {
    let Some(h) = hosts else {
        return serde_json::Value::Null;
    };
    let d = &h.deployment;
    let n = scenario.n_followers();
    let links: Vec<_> = d
        .crossing_links(&scenario.graph, n)
        .into_iter()
        .map(|(from, to)| serde_json::json!({ "from": from + 1, "to": to + 1 }))
        .collect();
    let hosts: serde_json::Map<String, serde_json::Value> = (0..n)
        .map(|i| ((i + 1).to_string(), d.host_of(i).into()))
        .collect();
    let stand_ins: serde_json::Map<String, serde_json::Value> = stand_ins
        .iter()
        .map(|r| ((r.agent + 1).to_string(), serde_json::json!(r.ports)))
        .collect();
    serde_json::json!({
        "listen": h.listen,
        "plant_host": d.plant_host,
        "follower_hosts": hosts,
        "estimate_links": links,
        "stand_ins": stand_ins,
    })
}

/// `connections.json` in the run directory: the agents' own reports of what
/// they opened, iceoryx2's listing of the run's services on the plant's host
/// (the topology as it was really wired) and what went over Zenoh
/// ([`bridged_links`]). Written atomically (readers see a whole file).
fn write_connections(
    dir: &Path,
    connections: &[AgentConnections],
    wiring: &[ServiceWiring],
    run: &RunIds,
    bridged: &serde_json::Value,
) -> Result<()> {
    let v = serde_json::json!({
        "connections": connections,
        "iceoryx2_services": wiring,
        "iceoryx2": { "prefix": run.iox_prefix, "root": run.iox_root },
        "zenoh": bridged,
    });
    let p = dir.join(CONNECTIONS_FILE);
    let tmp = dir.join(format!(".{CONNECTIONS_FILE}.tmp"));
    let text = serde_json::to_string_pretty(&v).context("serialising connections.json")?;
    // A temporary file that is not this run's (it exists already) is left alone.
    let mut f =
        swarm::outfile::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
    let written = f
        .write_all((text + "\n").as_bytes())
        .and_then(|()| std::fs::rename(&tmp, &p))
        .with_context(|| format!("writing {}", p.display()));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_placement() {
        assert_eq!(Placement::Spread.cpu(0, 4, 1), None);
        assert_eq!(Placement::Spread.cpu(0, 4, 2), Some(0));
        assert_eq!(Placement::Spread.cpu(3, 4, 2), Some(1));
        assert_eq!(Placement::One.cpu(3, 4, 2), Some(0));
        assert_eq!(Placement::Free.cpu(3, 4, 2), None);
        // 4 agents on 2 CPUs: agents 0, 1 on CPU 1, agents 2, 3 with the plant.
        let blocks: Vec<_> = (0..5).map(|s| Placement::Blocks.cpu(s, 4, 2)).collect();
        assert_eq!(blocks, [Some(0), Some(1), Some(1), Some(0), Some(0)]);
        assert_eq!(Placement::parse("1"), Some(Placement::Spread));
        assert_eq!(Placement::parse(" one"), Some(Placement::One));
        assert_eq!(Placement::parse("all"), None);
        // Defaults: lockstep blocks on 2 CPUs, spread on 8; realtime one
        // CPU for the paper's 4 agents at 1 kHz, spread for 32
        // (32 × 30 µs > dt / 4).
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        let mut s = scenario::load(&path).expect("paper scenario");
        s.mode = Mode::Lockstep;
        assert_eq!(Placement::default_for(&s, 2), Placement::Blocks);
        assert_eq!(Placement::default_for(&s, 8), Placement::Spread);
        s.mode = Mode::Realtime;
        assert_eq!(Placement::default_for(&s, 2), Placement::One);
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/swarm32.toml");
        let mut s = scenario::load(&path).expect("swarm32 scenario");
        s.mode = Mode::Realtime;
        assert_eq!(Placement::default_for(&s, 2), Placement::Spread);
    }

    #[test]
    fn scenario_limits_are_checked() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        let mut s = scenario::load(&path).expect("paper scenario");
        assert!(check_scenario(&s).is_ok());
        let f = s.followers[0].clone();
        s.followers = vec![f; MAX_FOLLOWERS + 1];
        assert!(check_scenario(&s).is_err());
    }

    /// Manual end-to-end driver (needs `cargo build -p safeswarm-plant -p safeswarm-agent`):
    /// `SS_DURATION=2 cargo test -p safeswarm-orchestrator --lib multiproc::tests::drive -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn drive() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        let mut s = scenario::load(&path).expect("paper scenario");
        s.duration = std::env::var("SS_DURATION")
            .ok()
            .and_then(|d| d.parse().ok())
            .unwrap_or(2.0);
        let mode = match std::env::var("SS_MODE").as_deref() {
            Ok("realtime") => Mode::Realtime,
            _ => Mode::Lockstep,
        };
        let out = std::env::var("SS_OUT").unwrap_or_else(|_| "/tmp/ss-drive".into());
        let mut o = MultiOptions::new(mode, &out);
        if std::env::var("SS_PIN").is_ok() {
            o.placement = Some(Placement::Spread);
        }
        let r = run(&s, o).expect("run");
        println!(
            "stop {:?} ticks {} wall {:.3} loop {:.3} setup {:.1} ms latency {:?} missed {} overruns {} lateness {:.0} us",
            r.stop, r.ticks_done, r.wall_s, r.loop_wall_s, r.setup_ms, r.latency_us, r.missed_ticks, r.overruns, r.max_lateness_us
        );
        println!("processes {:#?}", r.processes);
        println!("connections {:#?}", r.connections);
        println!("wiring {:#?}", r.wiring);
        println!("links {:?}", r.link_staleness);
        println!("world delay {:?}", r.agent_world_delay_us);
        println!("step {:?}", r.agent_step_us);
        println!("leftovers {:?} swept {:?}", r.leftovers, r.swept_stale_runs);
    }
}
