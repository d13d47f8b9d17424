//! One measurement: spawn the plant and agent `bench-node` processes (or the
//! in-process threads), supervise them with a timeout, collect their reports,
//! reap every child and remove the measurement's shared memory.
//!
//! Every child gets `PR_SET_PDEATHSIG = SIGKILL` (it dies with the
//! orchestrator), its configuration on stdin, and writes one JSON report line
//! on stdout; stderr is collected for error messages.

use std::io::{Read, Write};
use std::os::fd::{AsRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use ipc_types::{RunIds, RunRoot};

use super::proto::{self, BenchMode, NodeConfig, NodeReport, NodeRole, Transport, UdsFds};
use super::{floor, inproc, iox, uds, BenchResult, Pcts, Pin};

/// What to measure.
pub struct Measure<'a> {
    pub exe: &'a Path,
    pub transport: Transport,
    pub mode: BenchMode,
    pub n: usize,
    pub ticks: u64,
    pub warmup: u64,
    pub pin: Pin,
    pub interrupted: &'a AtomicBool,
}

/// Realtime tick period: 1 kHz.
pub const DT_NS: u64 = 1_000_000;

pub use runtime::wait::online_cpus;

fn cpu_for(pin: Pin, slot: usize, n: usize) -> Option<usize> {
    pin.cpu(slot, n, online_cpus())
}

/// Why a measurement has no round trip: realtime, no measured tick had
/// every command in before its deadline.
fn no_round_trip(r: &BenchResult) -> String {
    if r.mode == BenchMode::Realtime.label() {
        format!(
            "no tick had all {} commands in before its deadline ({} of {} ticks missed)",
            r.agents, r.missed_deadlines, r.ticks
        )
    } else {
        "no round trip was recorded".into()
    }
}

/// Run one measurement; failures become a failed entry, never a panic.
pub fn measure(m: &Measure) -> BenchResult {
    let mut r = BenchResult {
        transport: m.transport.label(),
        mode: m.mode.label(),
        agents: m.n,
        ticks: m.ticks - m.warmup,
        warmup_ticks: m.warmup,
        status: "failed",
        error: None,
        round_trip_us: None,
        link_us: None,
        compute_us: None,
        missed_deadlines: 0,
        overruns: 0,
        loop_wall_s: 0.0,
        round_trip_p50_us_runs: vec![],
        leftover_files: vec![],
    };
    if matches!(m.transport, Transport::Iceoryx2 | Transport::Zenoh) {
        match iox::measure(m, &mut r) {
            Ok(()) if r.round_trip_us.is_some() => r.status = "ok",
            Ok(()) => r.error = Some(no_round_trip(&r)),
            Err(e) => r.error = Some(format!("{e:#}")),
        }
        return r;
    }
    let out = match m.transport {
        Transport::InProcess => {
            let cpus: Vec<Option<usize>> = (0..=m.n).map(|s| cpu_for(m.pin, s, m.n)).collect();
            inproc::run(m.n, m.mode, m.ticks, m.warmup, DT_NS, &cpus, m.interrupted)
        }
        _ => {
            let root = RunRoot::create(&ipc_types::root::base_dir(), std::process::id());
            let root = match root {
                Ok(root) => root,
                Err(e) => {
                    r.error = Some(format!("the iceoryx2 root: {e}"));
                    return r;
                }
            };
            let run = root.ids().clone();
            let o = processes(m, &run);
            drop(root);
            r.leftover_files = run
                .leftovers()
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            o
        }
    };
    match out {
        Ok((plant, agents)) => {
            let mut rt = proto::histogram();
            plant.round_trip.add_to(&mut rt);
            let mut link = proto::histogram();
            let mut compute = proto::histogram();
            for a in &agents {
                a.link.add_to(&mut link);
                a.compute.add_to(&mut compute);
            }
            r.round_trip_us = Pcts::of(&rt);
            r.link_us = Pcts::of(&link);
            r.compute_us = Pcts::of(&compute);
            r.missed_deadlines = plant.missed;
            r.overruns = plant.overruns;
            r.loop_wall_s = plant.loop_s;
            if r.round_trip_us.is_none() {
                r.error = Some(no_round_trip(&r));
            } else if !r.leftover_files.is_empty() {
                r.error = Some(format!(
                    "shared-memory files left behind: {:?}",
                    r.leftover_files
                ));
            } else {
                r.status = "ok";
            }
        }
        Err(e) => r.error = Some(format!("{e:#}")),
    }
    r
}

struct Node {
    name: String,
    child: Child,
    stdout: Option<JoinHandle<String>>,
    stderr: Option<JoinHandle<String>>,
    exit: Option<std::process::ExitStatus>,
}

impl Node {
    fn kill(&mut self) {
        if self.exit.is_none() {
            let _ = self.child.kill();
            self.exit = self.child.wait().ok();
        }
    }
    fn stderr_tail(&mut self) -> String {
        let s = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let lines: Vec<&str> = s.lines().filter(|l| !l.trim().is_empty()).collect();
        lines[lines.len().saturating_sub(4)..].join(" | ")
    }
}

impl Drop for Node {
    /// Never leave a child behind.
    fn drop(&mut self) {
        self.kill();
    }
}

fn spawn(exe: &Path, name: &str, cfg: &NodeConfig, keep: Vec<i32>) -> Result<Node> {
    let parent = std::process::id();
    let mut cmd = Command::new(exe);
    cmd.arg("bench-node")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // SAFETY: only async-signal-safe calls (prctl, getppid, fcntl, _exit)
    // between fork and exec; `keep` was allocated before the fork.
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGKILL as libc::c_ulong,
                0,
                0,
                0,
            );
            if libc::getppid() as u32 != parent {
                libc::_exit(111);
            }
            for &fd in &keep {
                let fl = libc::fcntl(fd, libc::F_GETFD);
                if fl >= 0 {
                    libc::fcntl(fd, libc::F_SETFD, fl & !libc::FD_CLOEXEC);
                }
            }
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("starting {} bench-node ({name})", exe.display()))?;
    let mut stdin = child.stdin.take();
    let stdout = child.stdout.take();
    let stderr = child.stderr.take();
    let reader = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let node = Node {
        name: name.to_string(),
        child,
        stdout: stdout.map(|s| reader(Box::new(s))),
        stderr: stderr.map(|s| reader(Box::new(s))),
        exit: None,
    };
    if let Some(s) = stdin.as_mut() {
        proto::write_config(s, cfg).with_context(|| format!("configuring {name}"))?;
    }
    // Closing stdin is fine: the node has read its configuration.
    drop(stdin);
    let _ = node.child.id();
    Ok(node)
}

fn timeout(m: &Measure) -> Duration {
    let per_tick_us = match m.mode {
        BenchMode::Lockstep => 100 + 40 * m.n as u64,
        BenchMode::Realtime => 2000,
    };
    Duration::from_secs(30) + Duration::from_micros(per_tick_us * m.ticks)
}

type Reports = (NodeReport, Vec<NodeReport>);

fn processes(m: &Measure, run: &RunIds) -> Result<Reports> {
    let n = m.n;
    // Unix socket pairs (uds only): plant <-> agent i, and one per ring edge.
    let mut plant_ends: Vec<OwnedFd> = Vec::new();
    let mut agent_ends: Vec<OwnedFd> = Vec::new();
    let mut edge_ends: Vec<Vec<(u32, OwnedFd)>> = (0..n).map(|_| Vec::new()).collect();
    if m.transport == Transport::Uds {
        for _ in 0..n {
            let (a, b) = uds::socket_pair()?;
            plant_ends.push(a);
            agent_ends.push(b);
        }
        for (a, b) in proto::edges(n) {
            let (fa, fb) = uds::socket_pair()?;
            edge_ends[a].push((b as u32, fa));
            edge_ends[b].push((a as u32, fb));
        }
    }
    // The floor's shared page (floor only), inherited by every node.
    let page = (m.transport == Transport::Floor)
        .then(floor::create_page)
        .transpose()?;
    let page_fd = page.as_ref().map(|f| f.as_raw_fd());
    let base = NodeConfig {
        role: NodeRole::Plant,
        transport: m.transport,
        mode: m.mode,
        n: n as u32,
        ticks: m.ticks,
        warmup: m.warmup,
        dt_ns: DT_NS,
        run: run.clone(),
        orchestrator_pid: std::process::id(),
        plant_pid: 0,
        uds: None,
        page_fd,
        cpu: cpu_for(m.pin, 0, m.n),
    };
    let mut nodes: Vec<Node> = Vec::with_capacity(n + 1);
    let plant_fds: Vec<i32> = plant_ends.iter().map(|f| f.as_raw_fd()).collect();
    let cfg = NodeConfig {
        uds: (m.transport == Transport::Uds).then(|| UdsFds {
            agents: plant_fds.clone(),
            ..Default::default()
        }),
        ..base.clone()
    };
    let mut keep = plant_fds;
    keep.extend(page_fd);
    nodes.push(spawn(m.exe, "plant", &cfg, keep)?);
    let plant_pid = nodes[0].child.id();
    for i in 0..n {
        let mut keep: Vec<i32> = page_fd.into_iter().collect();
        let uds = (m.transport == Transport::Uds).then(|| {
            let plant = agent_ends[i].as_raw_fd();
            let edges: Vec<(u32, i32)> = edge_ends[i]
                .iter()
                .map(|(j, f)| (*j, f.as_raw_fd()))
                .collect();
            keep.push(plant);
            keep.extend(edges.iter().map(|e| e.1));
            UdsFds {
                agents: vec![],
                plant,
                edges,
            }
        });
        let cfg = NodeConfig {
            role: NodeRole::Agent(i as u32),
            plant_pid,
            uds,
            cpu: cpu_for(m.pin, i + 1, m.n),
            ..base.clone()
        };
        nodes.push(spawn(m.exe, &format!("agent-{i}"), &cfg, keep)?);
    }
    // The children hold their ends now.
    drop(plant_ends);
    drop(agent_ends);
    drop(edge_ends);
    drop(page);

    let limit = timeout(m);
    let started = Instant::now();
    let mut failure: Option<String> = None;
    loop {
        for nd in nodes.iter_mut().filter(|nd| nd.exit.is_none()) {
            if let Ok(Some(st)) = nd.child.try_wait() {
                nd.exit = Some(st);
                if !st.success() && failure.is_none() {
                    let tail = nd.stderr_tail();
                    failure = Some(format!("{} {st}: {tail}", nd.name));
                }
            }
        }
        if failure.is_some() || nodes.iter().all(|nd| nd.exit.is_some()) {
            break;
        }
        if m.interrupted.load(Ordering::Relaxed) {
            failure = Some("interrupted".into());
            break;
        }
        if started.elapsed() > limit {
            failure = Some(format!("timed out after {:.0} s", limit.as_secs_f64()));
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for nd in &mut nodes {
        nd.kill();
    }
    if let Some(f) = failure {
        bail!(f);
    }
    let mut reports = Vec::with_capacity(n + 1);
    for nd in &mut nodes {
        let out = nd
            .stdout
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let line = out
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        let rep: NodeReport = serde_json::from_str(line)
            .map_err(|e| anyhow!("{}: unreadable report ({e}): {:.200}", nd.name, line))?;
        reports.push(rep);
    }
    let plant = reports.remove(0);
    Ok((plant, reports))
}

/// The `bench-node` process.
pub fn node_main() -> Result<()> {
    let cfg = {
        let stdin = std::io::stdin();
        let mut lock = stdin.lock();
        proto::read_config(&mut lock)?
    };
    if let Some(c) = cfg.cpu {
        runtime::child::pin_to_cpu(c);
    }
    let seat = match cfg.role {
        NodeRole::Plant => runtime::sched::Seat::Plant,
        NodeRole::Agent(_) => runtime::sched::Seat::Agent,
    };
    super::schedule_like_the_runtime(cfg.mode, seat);
    let report = match (cfg.role, cfg.transport) {
        (_, Transport::Iceoryx2 | Transport::Zenoh) => {
            bail!("the iceoryx2 and zenoh rows run the runtime, not bench-node")
        }
        (NodeRole::Plant, Transport::Uds) => uds::plant(&cfg)?,
        (NodeRole::Agent(i), Transport::Uds) => uds::agent(&cfg, i as usize)?,
        (NodeRole::Plant, Transport::Floor) => floor::plant(&cfg)?,
        (NodeRole::Agent(i), Transport::Floor) => floor::agent(&cfg, i as usize)?,
        (_, Transport::InProcess) => bail!("the in-process baseline has no bench-node"),
    };
    let line = serde_json::to_string(&report).context("encoding the report")?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
}
