//! The multi-process runtime behind `orchestrator up`: one `plant` process
//! (the tick master) and one `agent` process per follower, talking over
//! iceoryx2 shared memory (DESIGN.md "Tick protocol").
//!
//! [`run`]:
//! 1. removes what dead orchestrators left (shared memory and iceoryx2 roots
//!    whose run id encodes a pid that is no longer alive);
//! 2. creates a private iceoryx2 prefix and root for this run
//!    ([`ipc_types::RunIds`]), so concurrent runs never see each other;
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
//!    writes `connections.json` (who opened which service) and returns what
//!    `summary.json` needs.

mod children;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use crossbeam_channel::RecvTimeoutError;
use ipc_types::launch::sweep_stale_runs;
use ipc_types::{
    AgentConnections, AgentEvent, AgentExit, DeadAgent, InboxCounts, LaunchConfig, LinkAge,
    LinkStaleness, Percentiles, PlantCommand, PlantDone, PlantEvent, PlantStatus, Role, RunIds,
    RunNote, ServiceWiring, MAX_FOLLOWERS, MAX_OBSTACLES, PROTOCOL_VERSION,
};
use runtime::child::pid_alive;
use scenario::{FaultKind, Mode, Scenario};
use serde_json::Value;
use swarm::faultlog::FaultReport;
use swarm::record::RunMetrics;

use crate::live::{self, ControlServer, Request};

use children::{ChildProc, Exit, Line};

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
    /// Realtime mode: SCHED_FIFO priority of the plant and the agents
    /// (default 10; `None` = normal scheduling). Ignored in lockstep.
    pub rt_priority: Option<i32>,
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
            rt_priority: Some(10),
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
    /// The plant's metrics; `None` only if the plant died before reporting
    /// (then `trajectory.csv` is incomplete and `stop` says why).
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
    /// One report per fault (scripted, then live), from the plant's fault log.
    pub faults: Vec<FaultReport>,
    /// The run's log: kills, restarts, losses, followers cut off (in tick order).
    pub events: Vec<String>,
    /// Commands the plant rejected (non-finite or outside U).
    pub rejected_commands: u64,
    /// Commands stamped with a tick other than the current one.
    pub out_of_order_commands: u64,
    /// Agent processes that ended during the run.
    pub agent_exits: Vec<AgentExit>,
    /// Agent processes started again (restarts): (follower 0-based, pid, plant tick).
    pub restarts: Vec<(usize, u32, u64)>,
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
    /// `setup_ms`, `loop_wall_s`, `leftovers`, and `iceoryx2` (prefix, root,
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
        m.insert("link_staleness".into(), v(to_value(&self.link_staleness)));
        m.insert("connections".into(), v(to_value(&self.connections)));
        m.insert("iceoryx2_services".into(), v(to_value(&self.wiring)));
        m.insert("dead_agents".into(), v(to_value(&self.dead_agents)));
        m.insert("agent_step_us".into(), v(to_value(&self.agent_step_us)));
        m.insert(
            "agent_world_delay_us".into(),
            v(to_value(&self.agent_world_delay_us)),
        );
        m.insert("process_usage".into(), v(to_value(&self.processes)));
        m.insert("latency_us_detail".into(), v(to_value(self.latency_us)));
        m.insert("setup_ms".into(), json!(self.setup_ms));
        m.insert("loop_wall_s".into(), json!(self.loop_wall_s));
        m.insert("leftovers".into(), v(to_value(&self.leftovers)));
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
/// - lockstep: pinning made ticks ~10 % faster on a quiet machine, but on a
///   loaded one (a compiler on one core) the paper run took 272 s instead of
///   6 s, because pinned yield-polling processes cannot move to the free
///   core: lockstep leaves placement to the kernel;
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
    /// Every process on CPU 0.
    One,
}

impl Placement {
    pub const NAMES: &'static str = "free, spread or one";

    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "free" | "0" | "false" | "no" => Some(Placement::Free),
            "spread" | "1" | "true" | "yes" => Some(Placement::Spread),
            "one" => Some(Placement::One),
            _ => None,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Placement::Free => "free",
            Placement::Spread => "spread",
            Placement::One => "one",
        }
    }

    /// Lockstep: free. Realtime: one CPU while every agent's worst-case
    /// step (~30 µs with an active barrier) fits a quarter of the tick
    /// (at 1 kHz: up to 8 agents), else free.
    pub fn default_for(scenario: &Scenario) -> Self {
        let worst_tick_s = scenario.n_followers() as f64 * 30e-6;
        match scenario.mode {
            Mode::Realtime if worst_tick_s <= scenario.dt / 4.0 => Placement::One,
            _ => Placement::Free,
        }
    }

    /// The CPU of process `slot` (0 = the plant, 1 + i = agent i).
    pub fn cpu(self, slot: usize, n_cpus: usize) -> Option<usize> {
        match self {
            Placement::Free => None,
            Placement::One => Some(0),
            Placement::Spread if n_cpus <= 1 => None,
            Placement::Spread => Some(slot % n_cpus),
        }
    }
}

struct Collected {
    done: Option<PlantDone<RunMetrics, FaultReport>>,
    /// The plant has started tick 0: agent deaths are faults from now on.
    ready: bool,
    respawn: Vec<(usize, u64)>,
    notes: Vec<RunNote>,
    plant_status: Option<PlantStatus>,
    /// Per agent: (tick reported, link ages).
    link_ages: Vec<Option<(u64, Vec<LinkAge>)>>,
    inbox: Vec<InboxCounts>,
    tick: u64,
    wiring: Vec<ServiceWiring>,
    setup_ms: f64,
    connections: Vec<Option<AgentConnections>>,
    links: Vec<Vec<LinkStaleness>>,
    step_us: Vec<Percentiles>,
    world_delay_us: Vec<Percentiles>,
    errors: Vec<String>,
}

/// Run `scenario` as 1 plant + N agent processes.
pub fn run(scenario: &Scenario, mut opts: MultiOptions) -> Result<MultiOutcome> {
    check_scenario(scenario)?;
    let (plant_exe, agent_exe) = find_binaries(opts.bin_dir.as_deref())?;
    let n = scenario.n_followers();
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating {}", opts.out_dir.display()))?;
    let log_dir = opts.out_dir.join("logs");
    std::fs::create_dir_all(&log_dir).with_context(|| format!("creating {}", log_dir.display()))?;

    let swept = sweep_stale_runs(pid_alive);
    let me = std::process::id();
    let run_ids = RunIds::new(me);
    std::fs::create_dir_all(&run_ids.iox_root)
        .with_context(|| format!("creating {}", run_ids.iox_root.display()))?;

    // Signals: SIGINT/SIGTERM set a flag; the run then shuts down in order.
    let interrupted = Arc::new(AtomicBool::new(false));
    let mut sig_ids = Vec::new();
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        sig_ids.push(
            signal_hook::flag::register(sig, Arc::clone(&interrupted))
                .context("installing a signal handler")?,
        );
    }
    let result = supervise(
        scenario,
        &mut opts,
        &run_ids,
        &plant_exe,
        &agent_exe,
        &log_dir,
        &interrupted,
        n,
    );
    for id in sig_ids {
        signal_hook::low_level::unregister(id);
    }
    // Whatever happened: every child is reaped by now (ChildProc's Drop kills
    // stragglers); remove the run's files.
    run_ids.remove_files();
    let leftovers = run_ids.leftovers();
    let mut out = result?;
    out.swept_stale_runs = swept;
    out.leftovers = leftovers;
    write_connections(&opts.out_dir, &out)?;
    Ok(out)
}

/// `connections.json` in the run directory: the agents' own reports of what
/// they opened and iceoryx2's listing of the run's services (the topology as
/// it was really wired).
fn write_connections(dir: &Path, o: &MultiOutcome) -> Result<()> {
    let v = serde_json::json!({
        "connections": o.connections,
        "iceoryx2_services": o.wiring,
        "iceoryx2": { "prefix": o.run.iox_prefix, "root": o.run.iox_root },
    });
    let p = dir.join("connections.json");
    let text = serde_json::to_string_pretty(&v).context("serialising connections.json")?;
    std::fs::write(&p, text + "\n").with_context(|| format!("writing {}", p.display()))
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    scenario: &Scenario,
    opts: &mut MultiOptions,
    run_ids: &RunIds,
    plant_exe: &Path,
    agent_exe: &Path,
    log_dir: &Path,
    interrupted: &AtomicBool,
    n: usize,
) -> Result<MultiOutcome> {
    let started = Instant::now();
    let me = std::process::id();
    let n_cpus = std::thread::available_parallelism()
        .map(|x| x.get())
        .unwrap_or(1);
    let placement = opts
        .placement
        .unwrap_or_else(|| Placement::default_for(scenario));
    let out_dir = std::fs::canonicalize(&opts.out_dir).unwrap_or_else(|_| opts.out_dir.clone());
    let base = LaunchConfig {
        protocol: PROTOCOL_VERSION,
        role: Role::Plant,
        scenario: scenario.clone(),
        mode: opts.mode,
        run: run_ids.clone(),
        out_dir,
        orchestrator_pid: me,
        plant_pid: 0,
        cpu: placement.cpu(0, n_cpus),
        rt_priority: opts.rt_priority,
        restart: false,
    };
    let (tx, rx) = crossbeam_channel::unbounded::<Line>();
    let mut procs: Vec<ChildProc> = Vec::with_capacity(n + 1);
    // Which follower each slot of `procs` runs (None: the plant).
    let mut slot_agent: Vec<Option<usize>> = vec![None];
    procs.push(ChildProc::spawn(
        "plant",
        plant_exe,
        &base,
        log_dir,
        0,
        tx.clone(),
    )?);
    let plant_pid = procs[0].pid;
    let agent_cfg = |i: usize, restart: bool| LaunchConfig {
        role: Role::Agent(i as u32),
        plant_pid,
        cpu: placement.cpu(i + 1, n_cpus),
        restart,
        ..base.clone()
    };
    for i in 0..n {
        let name = ipc_types::agent_node_name(i);
        // On error, `procs` drop kills and reaps what was started.
        let p = ChildProc::spawn(
            &name,
            agent_exe,
            &agent_cfg(i, false),
            log_dir,
            i + 1,
            tx.clone(),
        )?;
        procs.push(p);
        slot_agent.push(Some(i));
    }
    let agent_pids: Vec<u32> = procs[1..].iter().map(|p| p.pid).collect();
    let control = match ControlServer::start(&opts.out_dir) {
        Ok(c) => Some(c),
        Err(e) => {
            eprintln!("warning: no live control for this run: {e:#}");
            None
        }
    };

    let mut col = Collected {
        done: None,
        ready: false,
        respawn: Vec::new(),
        notes: Vec::new(),
        plant_status: None,
        link_ages: vec![None; n],
        inbox: vec![InboxCounts::default(); n],
        tick: 0,
        wiring: Vec::new(),
        setup_ms: 0.0,
        connections: vec![None; n],
        links: vec![Vec::new(); n],
        step_us: vec![Percentiles::default(); n],
        world_delay_us: vec![Percentiles::default(); n],
        errors: Vec::new(),
    };
    let mut stop: Option<StopReason> = None;
    let mut stop_sent: Option<Instant> = None;
    let mut plant_exited_at: Option<Instant> = None;
    let mut termed = false;
    let mut killed = false;
    let mut agent_exits: Vec<AgentExit> = Vec::new();
    let mut restarts: Vec<(usize, u32, u64)> = Vec::new();
    let external = opts.stop.clone();

    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(Line::Text(slot, line)) => handle_line(slot_agent[slot], &line, &mut col, opts, n),
            Ok(Line::Eof) => {}
            Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {}
        }
        while let Ok(l) = rx.try_recv() {
            if let Line::Text(slot, line) = l {
                handle_line(slot_agent[slot], &line, &mut col, opts, n);
            }
        }

        // Restarts the plant asked for: a fresh agent process each.
        for (i, tick) in std::mem::take(&mut col.respawn) {
            if stop.is_some() || i >= n {
                continue;
            }
            let slot = procs.len();
            let name = format!("{}-r{}", ipc_types::agent_node_name(i), restarts.len() + 1);
            match ChildProc::spawn(
                &name,
                agent_exe,
                &agent_cfg(i, true),
                log_dir,
                slot,
                tx.clone(),
            ) {
                Ok(p) => {
                    restarts.push((i, p.pid, tick));
                    procs.push(p);
                    slot_agent.push(Some(i));
                }
                Err(e) => col
                    .errors
                    .push(format!("restart of follower {}: {e:#}", i + 1)),
            }
        }

        // Live commands from other terminals.
        if let Some(c) = &control {
            while let Some(p) = c.try_recv() {
                let reply = match p.request {
                    Ok(req) => {
                        live_request(req, scenario, opts.mode, &mut procs, &slot_agent, &col)
                    }
                    Err(e) => live::error_reply(&format!("bad request: {e}")),
                };
                let _ = p.reply.send(reply);
            }
        }

        // Reap and classify exits.
        for slot in 0..procs.len() {
            let was = procs[slot].reaped.is_some();
            if procs[slot].try_reap() && !was {
                // Read everything the child wrote before judging its exit.
                procs[slot].join_reader();
                while let Ok(l) = rx.try_recv() {
                    if let Line::Text(s, line) = l {
                        handle_line(slot_agent[s], &line, &mut col, opts, n);
                    }
                }
                let r = procs[slot].reaped.map(|r| r.exit);
                let p = &procs[slot];
                let agent = slot_agent[slot];
                // After tick 0 an agent's death is a fault (the plant copes);
                // before it, the run cannot start.
                if let (Some(i), true) = (agent, col.ready) {
                    // Agents exit 0 only when the plant told them to stop.
                    if r != Some(Exit::Code(0)) {
                        agent_exits.push(AgentExit {
                            agent: i,
                            pid: p.pid,
                            exit: r.map(|e| e.to_string()).unwrap_or_default(),
                            near_tick: col.tick,
                        });
                    }
                }
                let ok = match (slot, r) {
                    (0, Some(Exit::Code(0))) => col.done.is_some() || stop.is_some(),
                    (0, _) => false,
                    _ if col.ready => true,
                    (_, Some(Exit::Code(0))) => true,
                    // An agent that exits because the plant is gone is a
                    // consequence, not a cause.
                    (_, Some(Exit::Code(3))) => procs[0].reaped.is_some(),
                    _ => false,
                };
                if slot == 0 {
                    plant_exited_at = Some(Instant::now());
                }
                if !ok && stop.is_none() {
                    let tail = p.log_tail(6);
                    let why = format!(
                        "{} (pid {}) {}{}",
                        p.name,
                        p.pid,
                        r.map(|e| e.to_string()).unwrap_or_default(),
                        if tail.is_empty() {
                            String::new()
                        } else {
                            format!("; last log lines:\n{tail}")
                        }
                    );
                    stop = Some(StopReason::ChildFailed(why));
                }
            }
        }

        let all_reaped = procs.iter().all(|p| p.reaped.is_some());
        if all_reaped && col.respawn.is_empty() {
            break;
        }

        // Stop requests.
        let ext = external.as_ref().is_some_and(|f| f.load(Ordering::Relaxed));
        if stop.is_none() && (interrupted.load(Ordering::Relaxed) || ext) {
            stop = Some(StopReason::Interrupted);
        }
        if stop.is_some() && stop_sent.is_none() {
            procs[0].request_stop();
            stop_sent = Some(Instant::now());
        }

        // Escalation: the plant has ~5 s to finish its files after a stop
        // request; agents ~3 s after the plant is gone.
        let since_stop = stop_sent.map(|t| t.elapsed());
        let since_plant = plant_exited_at.map(|t| t.elapsed());
        let term_due = since_stop.is_some_and(|d| d > Duration::from_secs(5))
            || since_plant.is_some_and(|d| d > Duration::from_secs(3));
        if term_due && !termed {
            termed = true;
            for p in &procs {
                p.signal(libc::SIGCONT);
                p.signal(libc::SIGTERM);
            }
        }
        let kill_due = since_stop.is_some_and(|d| d > Duration::from_secs(8))
            || since_plant.is_some_and(|d| d > Duration::from_secs(5));
        if kill_due && !killed {
            killed = true;
            for p in &procs {
                p.signal(libc::SIGKILL);
            }
        }
    }
    drop(control);
    for p in &mut procs {
        p.join_reader();
    }
    while let Ok(l) = rx.try_recv() {
        if let Line::Text(slot, line) = l {
            handle_line(slot_agent[slot], &line, &mut col, opts, n);
        }
    }
    let wall_s = started.elapsed().as_secs_f64();

    let processes = procs
        .iter()
        .map(|p| {
            let r = p.reaped;
            let (u, s) = r.map(|r| (r.user_s, r.sys_s)).unwrap_or((0.0, 0.0));
            ProcessUsage {
                name: p.name.clone(),
                pid: p.pid,
                user_s: u,
                sys_s: s,
                cpu_percent: if wall_s > 0.0 {
                    100.0 * (u + s) / wall_s
                } else {
                    0.0
                },
                max_rss_kb: r.map(|r| r.max_rss_kb).unwrap_or(0),
                exit: r
                    .map(|r| r.exit.to_string())
                    .unwrap_or_else(|| "unknown".into()),
            }
        })
        .collect();

    let mut done = col.done;
    let stop = match stop {
        Some(s) => s,
        None => match &done {
            Some(d) if d.completed => StopReason::Completed,
            Some(d) => {
                StopReason::ChildFailed(format!("the plant stopped early: {}", d.stop_cause))
            }
            None => StopReason::ChildFailed(format!(
                "the plant exited without reporting{}",
                col.errors
                    .first()
                    .map(|e| format!(": {e}"))
                    .unwrap_or_default()
            )),
        },
    };
    let mut link_staleness: Vec<LinkStaleness> = col.links.into_iter().flatten().collect();
    link_staleness.sort_by_key(|l| (l.to, l.from));
    // The run's log in the reference's order: by tick, the plant's lines
    // first, then each follower's.
    let mut notes = col.notes;
    if let Some(d) = done.as_mut() {
        notes.append(&mut d.notes);
    }
    notes.sort_by_key(|x| (x.tick, x.order));
    let events: Vec<String> = notes.into_iter().map(|x| x.text).collect();
    let d = done.as_ref();
    Ok(MultiOutcome {
        metrics: done.as_ref().map(|d| d.metrics.clone()),
        plant_pid,
        agent_pids,
        ticks_done: d.map(|d| d.ticks_done).unwrap_or(0),
        stop,
        latency_us: d.map(|d| d.latency_us).unwrap_or_default(),
        missed_ticks: d.map(|d| d.missed_ticks).unwrap_or(0),
        missed_per_agent: d.map(|d| d.missed_per_agent.clone()).unwrap_or_default(),
        overruns: d.map(|d| d.overruns).unwrap_or(0),
        max_lateness_us: d.map(|d| d.max_lateness_us).unwrap_or(0.0),
        placement,
        link_staleness,
        connections: col.connections.into_iter().flatten().collect(),
        wiring: col.wiring,
        dead_agents: d.map(|d| d.dead_agents.clone()).unwrap_or_default(),
        agent_step_us: col.step_us,
        agent_world_delay_us: col.world_delay_us,
        processes,
        setup_ms: col.setup_ms,
        loop_wall_s: d.map(|d| d.loop_wall_s).unwrap_or(0.0),
        wall_s,
        run: run_ids.clone(),
        swept_stale_runs: Vec::new(),
        leftovers: Vec::new(),
        faults: d.map(|d| d.faults.clone()).unwrap_or_default(),
        events,
        rejected_commands: d.map(|d| d.rejected_commands).unwrap_or(0),
        out_of_order_commands: d.map(|d| d.out_of_order_commands).unwrap_or(0),
        agent_exits,
        restarts,
        inbox: col.inbox,
    })
}

/// The newest live process of follower `i` (slot index), if any.
fn current_proc(procs: &[ChildProc], slot_agent: &[Option<usize>], i: usize) -> Option<usize> {
    (0..procs.len())
        .rev()
        .find(|&s| slot_agent[s] == Some(i) && procs[s].reaped.is_none())
}

/// One live request (followers 1-based), answered from the supervisor.
fn live_request(
    req: Request,
    sc: &Scenario,
    mode: Mode,
    procs: &mut [ChildProc],
    slot_agent: &[Option<usize>],
    col: &Collected,
) -> Value {
    let n = sc.n_followers();
    if !col.ready && req != Request::Status {
        return live::error_reply("the run has not started its first tick yet");
    }
    if col.done.is_some() || procs[0].reaped.is_some() {
        return live::error_reply("the run is ending");
    }
    let agent_ix = |a: usize| -> Result<usize, Value> {
        if a >= 1 && a <= n {
            Ok(a - 1)
        } else {
            Err(live::error_reply(&format!(
                "no follower {a}: followers are 1..={n}"
            )))
        }
    };
    let ticks = |s: &str| -> Result<u64, Value> {
        live::parse_span(s)
            .map(|sp| live::span_ticks(sp, sc.dt))
            .map_err(|e| live::error_reply(&format!("{e:#}")))
    };
    let links_of = |from: usize, to: Option<usize>| -> Result<Vec<(usize, usize)>, Value> {
        let f = agent_ix(from)?;
        let nb = sc.graph.neighbours(f);
        match to {
            None if nb.is_empty() => {
                Err(live::error_reply(&format!("follower {from} has no links")))
            }
            None => Ok(nb.into_iter().map(|j| (f, j)).collect()),
            Some(t) => {
                let t = agent_ix(t)?;
                if nb.contains(&t) {
                    Ok(vec![(f, t)])
                } else {
                    Err(live::error_reply(&format!(
                        "{from} → {} is not a link of the graph",
                        t + 1
                    )))
                }
            }
        }
    };
    let send_plant = |procs: &mut [ChildProc], cmd: PlantCommand, what: String| -> Value {
        let line = ipc_types::events::to_line(&cmd);
        if procs[0].send_line(&line) {
            live::ok_reply(&what)
        } else {
            live::error_reply("the plant does not take commands (it is ending)")
        }
    };
    let run = || -> Result<Value, Value> {
        Ok(match req {
            Request::Status => status_reply(sc, mode, procs, slot_agent, col),
            Request::Kill { agent } => {
                let i = agent_ix(agent)?;
                let Some(slot) = current_proc(procs, slot_agent, i) else {
                    return Err(live::error_reply(&format!(
                        "follower {agent} has no running process"
                    )));
                };
                let pid = procs[slot].pid;
                procs[slot].signal(libc::SIGKILL);
                let mut v = live::ok_reply(&format!("follower {agent}: SIGKILL sent to pid {pid}"));
                v["pid"] = serde_json::json!(pid);
                v
            }
            Request::Restart { agent } => {
                let i = agent_ix(agent)?;
                if let Some(slot) = current_proc(procs, slot_agent, i) {
                    return Err(live::error_reply(&format!(
                        "follower {agent} is running (pid {}); kill it first",
                        procs[slot].pid
                    )));
                }
                send_plant(
                    procs,
                    PlantCommand::Restart { agent: i },
                    format!("restart of follower {agent} requested"),
                )
            }
            Request::Stall { agent, duration } => {
                let i = agent_ix(agent)?;
                let d = ticks(&duration)?;
                if d == 0 {
                    return Err(live::error_reply("a stall needs a duration > 0"));
                }
                send_plant(
                    procs,
                    PlantCommand::Fault {
                        kind: FaultKind::Stall { agent: i },
                        duration_ticks: Some(d),
                    },
                    format!("stall of follower {agent} for {d} ticks from the plant's next tick"),
                )
            }
            Request::Delay {
                from,
                to,
                delay,
                for_,
            } => {
                let links = links_of(from, to)?;
                let dl = ticks(&delay)?;
                let dur = for_.as_deref().map(ticks).transpose()?;
                let what = format!(
                    "delay of {dl} ticks on {} from the plant's next tick{}",
                    describe(&links),
                    dur.map(|d| format!(" for {d} ticks")).unwrap_or_default()
                );
                send_plant(
                    procs,
                    PlantCommand::Fault {
                        kind: FaultKind::Delay {
                            links,
                            ticks: dl.min(u64::from(u32::MAX)) as u32,
                        },
                        duration_ticks: dur,
                    },
                    what,
                )
            }
            Request::Drop {
                from,
                to,
                probability,
                seed,
                for_,
            } => {
                if !(0.0..=1.0).contains(&probability) {
                    return Err(live::error_reply("probability must be in [0, 1]"));
                }
                let links = links_of(from, to)?;
                let dur = for_.as_deref().map(ticks).transpose()?;
                let what = format!("drop p = {probability} on {}", describe(&links));
                send_plant(
                    procs,
                    PlantCommand::Fault {
                        kind: FaultKind::Drop {
                            links,
                            probability,
                            seed,
                        },
                        duration_ticks: dur,
                    },
                    what,
                )
            }
            Request::Partition { from, to, for_ } => {
                let links = links_of(from, to)?;
                let dur = for_.as_deref().map(ticks).transpose()?;
                let what = format!("partition of {}", describe(&links));
                send_plant(
                    procs,
                    PlantCommand::Fault {
                        kind: FaultKind::Partition { links },
                        duration_ticks: dur,
                    },
                    what,
                )
            }
        })
    };
    run().unwrap_or_else(|e| e)
}

fn describe(links: &[(usize, usize)]) -> String {
    links
        .iter()
        .map(|(a, b)| format!("{}→{}", a + 1, b + 1))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `orchestrator status RUN`: the plant's latest state, each agent's process,
/// each link's staleness as its receiver last reported it.
fn status_reply(
    sc: &Scenario,
    mode: Mode,
    procs: &[ChildProc],
    slot_agent: &[Option<usize>],
    col: &Collected,
) -> Value {
    use serde_json::json;
    let ps = col.plant_status.as_ref();
    let agents: Vec<Value> = (0..sc.n_followers())
        .map(|i| {
            let slot = current_proc(procs, slot_agent, i)
                .or_else(|| (0..procs.len()).rev().find(|&s| slot_agent[s] == Some(i)));
            let (pid, process) = match slot {
                Some(s) => (
                    procs[s].pid,
                    match procs[s].reaped {
                        None if runtime::child::proc_state(procs[s].pid) == Some('T') => {
                            "stopped".to_string()
                        }
                        None => "alive".to_string(),
                        Some(r) => format!("gone ({})", r.exit),
                    },
                ),
                None => (0, "none".into()),
            };
            let live = ps.and_then(|p| p.agents.get(i));
            json!({
                "agent": i + 1,
                "pid": pid,
                "process": process,
                "state": live.map(|l| l.state.clone()).unwrap_or_else(|| "starting".into()),
                "command_age_ticks": live.and_then(|l| l.command_age_ticks),
                "missed": live.map(|l| l.missed).unwrap_or(0),
            })
        })
        .collect();
    let mut links: Vec<Value> = Vec::new();
    for (to, entry) in col.link_ages.iter().enumerate() {
        if let Some((tick, ages)) = entry {
            for a in ages {
                links.push(json!({
                    "from": a.from + 1,
                    "to": to + 1,
                    "age_ticks": a.age_ticks,
                    "silent": a.silent,
                    "reported_tick": tick,
                }));
            }
        } else {
            for j in sc.graph.neighbours(to) {
                links.push(json!({
                    "from": j + 1, "to": to + 1, "age_ticks": null,
                    "silent": null, "reported_tick": null,
                }));
            }
        }
    }
    json!({
        "ok": true,
        "scenario": sc.name,
        "mode": match mode { Mode::Lockstep => "lockstep", Mode::Realtime => "realtime" },
        "tick": ps.map(|p| p.tick).unwrap_or(col.tick),
        "t": ps.map(|p| p.t).unwrap_or(col.tick as f64 * sc.dt),
        "total": sc.ticks(),
        "plant_pid": procs[0].pid,
        "agents": agents,
        "links": links,
        "missed_ticks": ps.map(|p| p.missed_ticks).unwrap_or(0),
        "rejected_commands": ps.map(|p| p.rejected_commands).unwrap_or(0),
    })
}

fn handle_line(
    agent: Option<usize>,
    line: &str,
    col: &mut Collected,
    opts: &mut MultiOptions,
    n: usize,
) {
    let Some(i) = agent else {
        match ipc_types::from_line::<PlantEvent<RunMetrics, FaultReport>>(line) {
            Ok(PlantEvent::Ready { wiring, setup_ms }) => {
                col.wiring = wiring;
                col.setup_ms = setup_ms;
                col.ready = true;
            }
            Ok(PlantEvent::Progress { tick, total }) => {
                col.tick = col.tick.max(tick);
                if let Some(p) = opts.progress.as_mut() {
                    p(tick, total);
                }
            }
            Ok(PlantEvent::AgentDead(_)) => {}
            Ok(PlantEvent::Respawn { agent, tick }) => col.respawn.push((agent, tick)),
            Ok(PlantEvent::Status(st)) => {
                col.tick = col.tick.max(st.tick);
                col.plant_status = Some(st);
            }
            Ok(PlantEvent::Done(d)) => col.done = Some(*d),
            Ok(PlantEvent::Error { message }) => col.errors.push(format!("plant: {message}")),
            Err(e) => col
                .errors
                .push(format!("plant: unreadable report ({e}): {}", line.trim())),
        }
        return;
    };
    match ipc_types::from_line::<AgentEvent>(line) {
        Ok(AgentEvent::Connected(c)) if i < n => col.connections[i] = Some(c),
        Ok(AgentEvent::Done {
            agent,
            links,
            step_us,
            world_delay_us,
            inbox,
            ..
        }) if agent < n => {
            col.links[agent] = links;
            col.step_us[agent] = step_us;
            col.world_delay_us[agent] = world_delay_us;
            col.inbox[agent] = inbox;
        }
        Ok(AgentEvent::Note { note, .. }) => col.notes.push(note),
        Ok(AgentEvent::Status { agent, tick, links }) if agent < n => {
            col.link_ages[agent] = Some((tick, links));
        }
        Ok(AgentEvent::Error { agent, message }) => {
            col.errors.push(format!("agent-{agent}: {message}"))
        }
        Ok(_) => {}
        Err(e) => col.errors.push(format!(
            "agent-{i}: unreadable report ({e}): {}",
            line.trim()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_placement() {
        assert_eq!(Placement::Spread.cpu(0, 1), None);
        assert_eq!(Placement::Spread.cpu(0, 2), Some(0));
        assert_eq!(Placement::Spread.cpu(3, 2), Some(1));
        assert_eq!(Placement::One.cpu(3, 2), Some(0));
        assert_eq!(Placement::Free.cpu(3, 2), None);
        assert_eq!(Placement::parse("1"), Some(Placement::Spread));
        assert_eq!(Placement::parse(" one"), Some(Placement::One));
        assert_eq!(Placement::parse("all"), None);
        // Defaults: lockstep free; realtime one CPU for the paper's 4
        // agents at 1 kHz, free for 32 (32 × 30 µs > dt / 4).
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        let mut s = scenario::load(&path).expect("paper scenario");
        s.mode = Mode::Lockstep;
        assert_eq!(Placement::default_for(&s), Placement::Free);
        s.mode = Mode::Realtime;
        assert_eq!(Placement::default_for(&s), Placement::One);
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/swarm32.toml");
        let mut s = scenario::load(&path).expect("swarm32 scenario");
        s.mode = Mode::Realtime;
        assert_eq!(Placement::default_for(&s), Placement::Free);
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
