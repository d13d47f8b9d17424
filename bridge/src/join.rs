//! The daemon of a host that runs some of a run's followers
//! (`orchestrator join`): it connects to the plant host's router,
//! introduces itself ([`Hello`]: host id, version, scenario digest),
//! creates its own iceoryx2 root, starts its followers' agents (the same
//! `agent` executable, as children with the usual launch configuration)
//! and bridges them until they have all exited.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::{ipc, NodeBuilder, NodeName, SignalHandlingMode};
use ipc_types::root::{base_dir, sweep_dead_runs};
use ipc_types::{AgentEvent, LaunchConfig, Role, RunRoot, ServiceNames, PROTOCOL_VERSION};
use orchestrator::multiproc::children::{ChildProc, Line};
use scenario::Scenario;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::flight::Flight;
use crate::keys::{Keys, ANY_JOIN};
use crate::plan::Plan;
use crate::pump::{publisher, Bells, Pump, BRIDGE_NODE};
use crate::signal::Signaller;
use crate::{scenario_digest, BridgeError, Grant, Hello, VERSION};

/// How a join is made.
#[derive(Debug, Clone)]
pub struct JoinOptions {
    /// The plant host's endpoint, e.g. `tcp/127.0.0.1:7447`.
    pub connect: String,
    /// This host's id in the deployment.
    pub host: String,
    /// Where the agents' logs go (`<out>/logs/agent-<i>.log`).
    pub out_dir: PathBuf,
    /// Where the `agent` executable is (default: beside this one).
    pub bin_dir: Option<PathBuf>,
    /// How long to keep trying to reach the run.
    pub wait: Duration,
}

/// What a join did.
#[derive(Debug, Clone, PartialEq)]
pub struct JoinOutcome {
    pub run_id: String,
    /// Per local follower (0-based): how its agent process ended.
    pub agents: Vec<(usize, String)>,
    /// Files of this host's iceoryx2 root still present (should be none).
    pub leftovers: Vec<PathBuf>,
    /// The plant host went away before the agents were done.
    pub run_lost: bool,
}

/// Join the run at `opts.connect` with scenario `sc`; returns when every
/// local agent has exited. `stop` (Ctrl-C) stops the agents early.
pub fn run(
    sc: &Scenario,
    opts: &JoinOptions,
    stop: &AtomicBool,
) -> Result<JoinOutcome, BridgeError> {
    let hello = Hello {
        host: opts.host.clone(),
        version: VERSION.into(),
        protocol: PROTOCOL_VERSION,
        scenario_digest: scenario_digest(sc)?,
    };
    let (session, grant, launch) = register(opts, &hello)?;
    let Some(b) = &launch.bridge else {
        return Err(BridgeError::Protocol("the run sent no deployment".into()));
    };
    let keys = Keys::new(&grant.run_id);
    let plan = Plan::new(sc, &b.deployment, &opts.host);
    let run_lost = Arc::new(AtomicBool::new(false));
    let _watch = watch_run(&session, &keys, Arc::clone(&run_lost))?;
    // Withdrawn when this process ends, however: the run then knows.
    let _here = session
        .liveliness()
        .declare_token(keys.host(&opts.host))
        .wait()
        .map_err(BridgeError::zenoh)?;

    let base = base_dir();
    let _ = sweep_dead_runs(&base);
    let root = RunRoot::create(&base, std::process::id())?;
    let ids = root.ids().clone();
    let node = NodeBuilder::new()
        .name(&NodeName::new(BRIDGE_NODE).map_err(|e| BridgeError::iox("node name", e))?)
        .config(&ids.iox_config()?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| BridgeError::iox("node", e))?;
    let names = ServiceNames::for_scenario(&ids.run_id, sc);
    let flight = Flight::start(&session, &keys, &b.deployment, &opts.host, &plan)?;
    let bells = Bells::of_host(launch.mode, &ids.iox_root, true)?;
    let mut pump = Pump::open(&node, &names, &session, &keys, &plan, flight, bells)?;

    // This host's agents accept the plant's services from this bridge.
    let local = LaunchConfig {
        run: ids.clone(),
        plant_ports: pump.plant_ports(),
        out_dir: opts.out_dir.clone(),
        orchestrator_pid: std::process::id(),
        plant_pid: std::process::id(),
        cpu: None,
        restart: false,
        bridge: None,
        ..launch.clone()
    };
    let (tx, rx) = crossbeam_channel::unbounded::<Line>();
    let mut agents = spawn_agents(&local, &plan.local, opts, &tx)?;

    let lines = publisher(&session, keys.event())?;
    let mut signaller = Signaller::open(&session, &keys, &opts.host)?;
    let mut stopping: Option<Instant> = None;
    let mut signalled = 0;
    loop {
        let requests = signaller.take();
        let mut moved = requests.len() + pump.step()?;
        signaller.act(requests, &agents)?;
        while let Ok(l) = rx.try_recv() {
            if let Line::Text(slot, text) = l {
                moved += 1;
                learn_peer(&mut pump, plan.local.get(slot).copied(), &text);
                lines
                    .put(text.trim_end().as_bytes().to_vec())
                    .wait()
                    .map_err(BridgeError::zenoh)?;
            }
        }
        for (_, p) in agents.iter_mut() {
            if p.try_reap() {
                p.join_reader();
            }
        }
        moved += signaller.answer_pending(&agents)?;
        if agents.iter().all(|(_, p)| p.reaped.is_some()) && signaller.is_idle() {
            break;
        }
        let lost = run_lost.load(Ordering::Relaxed);
        if stopping.is_none() && (stop.load(Ordering::Relaxed) || lost) {
            stopping = Some(Instant::now());
            agents.iter_mut().for_each(|(_, p)| p.request_stop());
        }
        if let Some(t) = stopping {
            signalled = escalate(&agents, t.elapsed(), signalled);
        }
        pump.pace(moved, &local);
    }
    // Reports still in the pipes, then the host is done.
    while let Ok(l) = rx.try_recv() {
        if let Line::Text(_, text) = l {
            let _ = lines.put(text.trim_end().as_bytes().to_vec()).wait();
        }
    }
    let _ = session
        .put(keys.done(&opts.host), opts.host.as_bytes().to_vec())
        .wait();
    std::thread::sleep(Duration::from_millis(100));
    let outcome = JoinOutcome {
        run_id: grant.run_id.clone(),
        agents: agents
            .iter()
            .map(|(i, p)| (*i, p.reaped.map(|r| r.exit.to_string()).unwrap_or_default()))
            .collect(),
        leftovers: Vec::new(),
        run_lost: run_lost.load(Ordering::Relaxed) && stopping.is_some(),
    };
    drop(pump);
    drop(node);
    drop(root);
    let _ = session.close().wait();
    Ok(JoinOutcome {
        leftovers: ids.leftovers(),
        ..outcome
    })
}

/// A local agent's report of its publishers: its neighbours here accept
/// its estimates from that publisher. `agent` is the follower the process
/// was started as (what it says of its index is not trusted).
fn learn_peer(pump: &mut Pump, agent: Option<usize>, line: &str) {
    if let (Some(i), Ok(AgentEvent::Connected(c))) =
        (agent, ipc_types::from_line::<AgentEvent>(line))
    {
        pump.set_peer(i, c.ports.estimate);
    }
}

/// Connect (retrying until `opts.wait` has passed) and ask to join.
fn register(
    opts: &JoinOptions,
    hello: &Hello,
) -> Result<(Session, Grant, LaunchConfig), BridgeError> {
    let deadline = Instant::now() + opts.wait;
    let payload = serde_json::to_vec(hello).map_err(|e| BridgeError::Protocol(e.to_string()))?;
    let session = loop {
        match crate::zconfig::open_client(&opts.connect) {
            Ok(s) => break s,
            Err(e) if Instant::now() > deadline => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    };
    loop {
        let replies = session
            .get(ANY_JOIN)
            .payload(payload.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(BridgeError::zenoh)?;
        if let Ok(reply) = replies.recv() {
            let bytes = match reply.result() {
                Ok(sample) => sample.payload().to_bytes().into_owned(),
                Err(e) => {
                    let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                    return Err(BridgeError::Refused(format!(
                        "the run refused this host: {why}"
                    )));
                }
            };
            let (grant, _): (Grant, usize) =
                bincode::serde::decode_from_slice(&bytes, bincode::config::standard())
                    .map_err(|e| BridgeError::Protocol(format!("the run's grant: {e}")))?;
            let launch = LaunchConfig::read_from(&mut grant.launch.as_slice())?;
            return Ok((session, grant, launch));
        }
        if Instant::now() > deadline {
            return Err(BridgeError::Refused(format!(
                "no run answered at {} within {} s",
                opts.connect,
                opts.wait.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Set `lost` when the plant host's bridge goes away (its liveliness
/// token is withdrawn, or the link to it is gone).
fn watch_run(
    session: &Session,
    keys: &Keys,
    lost: Arc<AtomicBool>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    session
        .liveliness()
        .declare_subscriber(keys.alive())
        .callback(move |s| {
            if s.kind() == SampleKind::Delete {
                lost.store(true, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(BridgeError::zenoh)
}

fn spawn_agents(
    base: &LaunchConfig,
    followers: &[usize],
    opts: &JoinOptions,
    tx: &crossbeam_channel::Sender<Line>,
) -> Result<Vec<(usize, ChildProc)>, BridgeError> {
    let spawn_err = |e: anyhow::Error| BridgeError::Protocol(format!("{e:#}"));
    let (_, agent_exe) =
        orchestrator::multiproc::find_binaries(opts.bin_dir.as_deref()).map_err(spawn_err)?;
    let log_dir = opts.out_dir.join("logs");
    std::fs::create_dir_all(&log_dir)
        .map_err(|e| BridgeError::Protocol(format!("creating {}: {e}", log_dir.display())))?;
    let mut out = Vec::new();
    for (slot, &i) in followers.iter().enumerate() {
        let cfg = LaunchConfig {
            role: Role::Agent(i as u32),
            ..base.clone()
        };
        let name = ipc_types::agent_node_name(i);
        let p = ChildProc::spawn(&name, &agent_exe, &cfg, &log_dir, slot, tx.clone())
            .map_err(spawn_err)?;
        out.push((i, p));
    }
    Ok(out)
}

/// SIGTERM 3 s after the stop request, SIGKILL after 5 s; each once.
/// Returns the signal sent last (`sent` before).
fn escalate(agents: &[(usize, ChildProc)], since: Duration, sent: i32) -> i32 {
    let sig = if since > Duration::from_secs(5) {
        libc::SIGKILL
    } else if since > Duration::from_secs(3) {
        libc::SIGTERM
    } else {
        return sent;
    };
    if sig != sent {
        for (_, p) in agents {
            p.signal(libc::SIGCONT);
            p.signal(sig);
        }
    }
    sig
}
