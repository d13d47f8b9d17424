//! The plant host's bridge: a child of `orchestrator up` (the `bridge`
//! executable) when the deployment puts followers on other hosts.
//!
//! It listens as a Zenoh router on the endpoint of `up --listen`, answers
//! joins (refusing another version, another scenario, an unknown or
//! repeated host), carries the plan of the plant's host
//! ([`crate::plan::Plan`]), and relays the remote agents' report lines on
//! its own stdout, so the orchestrator reads them as it reads a local
//! agent's. Its first report is its own publishers for the remote
//! followers ([`ipc_types::BridgeEvent::Ports`]): on this host they publish
//! those followers' estimates and commands, so they are what the plant and
//! the local agents accept for them. The orchestrator gives the plant this
//! process's pid for a remote agent: to the plant, a remote agent lives as
//! long as its bridge does.

use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::prelude::{ipc, NodeBuilder, NodeName, SignalHandlingMode};
use ipc_types::{AgentPorts, BridgeEvent, LaunchConfig, RemotePorts, ServiceNames};
use runtime::child::{self, EventWriter, Liveness};
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::flight::Flight;
use crate::keys::Keys;
use crate::plan::{Plan, Service};
use crate::pump::{subscribe, Bells, Pump, BRIDGE_NODE};
use crate::signal::Forward;
use crate::{refusal, scenario_digest, BridgeError, Grant, Hello};

/// After the plant has gone: how long the bridge still relays the remote
/// agents' final reports.
const GRACE: Duration = Duration::from_secs(2);

/// The `bridge` executable. Exit status: 0 done, 1 error, 2 no launch
/// configuration.
pub fn main() -> ExitCode {
    let (cfg, mut events) = match child::start() {
        Ok(x) => x,
        Err(e) => {
            runtime::log::init();
            tracing::error!("cannot start: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&cfg, &mut events) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::from(1)
        }
    }
}

fn run(cfg: &LaunchConfig, events: &mut EventWriter) -> Result<(), BridgeError> {
    let Some(b) = &cfg.bridge else {
        return Err(BridgeError::Protocol(
            "launched without a deployment".into(),
        ));
    };
    let sc = &cfg.scenario;
    let keys = Keys::new(&cfg.run.run_id);
    let session = crate::zconfig::open_router(&b.listen)?;
    tracing::info!("listening on {}", b.listen);
    let _alive = session
        .liveliness()
        .declare_token(keys.alive())
        .wait()
        .map_err(BridgeError::zenoh)?;
    let joined = Arc::new(Mutex::new(Vec::<String>::new()));
    let _joins = answer_joins(&session, &keys, cfg, Arc::clone(&joined))?;
    let (line_tx, line_rx) = crossbeam_channel::unbounded();
    let _lines = subscribe(&session, keys.event(), 0, line_tx)?;
    let (done_tx, done_rx) = crossbeam_channel::unbounded();
    let _done = subscribe(&session, keys.any_done(), 0, done_tx)?;
    let (gone_tx, gone_rx) = crossbeam_channel::unbounded();
    let _gone = watch_hosts(&session, &keys, gone_tx)?;

    let node = NodeBuilder::new()
        .name(&NodeName::new(BRIDGE_NODE).map_err(|e| BridgeError::iox("node name", e))?)
        .config(&cfg.run.iox_config()?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| BridgeError::iox("node", e))?;
    let names = ServiceNames::for_scenario(&cfg.run.run_id, sc);
    let plan = Plan::new(sc, &b.deployment, &b.deployment.plant_host);
    let here = &b.deployment.plant_host;
    let flight = Flight::start(&session, &keys, &b.deployment, here, &plan)?;
    let bells = Bells::of_host(cfg.mode, &cfg.run.iox_root, false)?;
    let mut pump = Pump::open(&node, &names, &session, &keys, &plan, flight, bells)?;
    let signals = Forward::open(&session, &keys, &b.deployment)?;
    events.send(&BridgeEvent::Ports(remote_ports(
        &pump,
        &plan,
        sc.n_followers(),
    )));

    let remote_hosts = b.deployment.remote_hosts().count();
    let mut done_hosts: Vec<String> = Vec::new();
    let mut live = Liveness::new(cfg);
    let mut ending: Option<Instant> = None;
    loop {
        let requests = signals.take();
        let mut moved = requests.len();
        moved += pump.step()?;
        signals.send(requests)?;
        for a in signals.answers() {
            moved += 1;
            events.send(&BridgeEvent::Signalled(a));
        }
        while let Ok((_, line)) = line_rx.try_recv() {
            relay_line(events, &line);
        }
        while let Ok((_, host)) = done_rx.try_recv() {
            done_hosts.push(String::from_utf8_lossy(&host).into_owned());
        }
        while let Ok(host) = gone_rx.try_recv() {
            if !done_hosts.contains(&host) {
                tracing::warn!("host `{host}` left the run before its agents were done");
                events.send(&BridgeEvent::HostLost { host: host.clone() });
                done_hosts.push(host);
            }
        }
        if ending.is_none() && live.check().is_err() {
            ending = Some(Instant::now());
        }
        if let Some(t) = ending {
            if done_hosts.len() >= remote_hosts || t.elapsed() > GRACE {
                break;
            }
        }
        pump.pace(moved, cfg);
    }
    drop(pump);
    drop(node);
    let _ = session.close().wait();
    Ok(())
}

/// This bridge's publishers of the remote followers' estimates and commands.
fn remote_ports(pump: &Pump, plan: &Plan, n: usize) -> Vec<RemotePorts> {
    (0..n)
        .filter(|i| !plan.local.contains(i))
        .map(|i| RemotePorts {
            agent: i,
            ports: AgentPorts {
                estimate: pump.publisher_of(Service::Estimate(i)).unwrap_or_default(),
                command: pump.publisher_of(Service::Command(i)).unwrap_or_default(),
            },
        })
        .collect()
}

/// The id of each joined host whose liveliness token goes away (its daemon
/// ended or its link broke), on `tx`.
fn watch_hosts(
    session: &Session,
    keys: &Keys,
    tx: crossbeam_channel::Sender<String>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    session
        .liveliness()
        .declare_subscriber(keys.any_host())
        .callback(move |s| {
            if s.kind() == SampleKind::Delete {
                if let Some(host) = s.key_expr().as_str().rsplit('/').next() {
                    let _ = tx.send(host.to_string());
                }
            }
        })
        .wait()
        .map_err(BridgeError::zenoh)
}

/// A remote agent's report line, on this process's report channel.
fn relay_line(events: &mut EventWriter, line: &[u8]) {
    match serde_json::from_slice::<serde_json::Value>(line) {
        Ok(v) => events.send(&v),
        Err(e) => tracing::warn!("unreadable relayed report: {e}"),
    }
}

/// The queryable that admits (or refuses) joining hosts.
fn answer_joins(
    session: &Session,
    keys: &Keys,
    cfg: &LaunchConfig,
    joined: Arc<Mutex<Vec<String>>>,
) -> Result<zenoh::query::Queryable<()>, BridgeError> {
    let digest = scenario_digest(&cfg.scenario)?;
    let grant = Grant {
        run_id: cfg.run.run_id.clone(),
        launch: cfg.encode()?,
    };
    let grant = bincode::serde::encode_to_vec(&grant, bincode::config::standard())
        .map_err(|e| BridgeError::Protocol(format!("encoding the grant: {e}")))?;
    let deployment = cfg
        .bridge
        .as_ref()
        .map(|b| b.deployment.clone())
        .ok_or_else(|| BridgeError::Protocol("no deployment".into()))?;
    let key = keys.join();
    session
        .declare_queryable(key.clone())
        .callback(move |q: Query| {
            let hello = q
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .and_then(|b| serde_json::from_slice::<Hello>(&b).ok());
            let answer = match hello {
                None => Err("not a safeswarm hello (another program, or a far older build)".into()),
                Some(h) => {
                    let mut list = joined.lock().unwrap_or_else(|e| e.into_inner());
                    match refusal(&h, &digest, &deployment, &list) {
                        Some(why) => Err(why),
                        None => {
                            list.push(h.host.clone());
                            tracing::info!("host `{}` joined", h.host);
                            Ok(())
                        }
                    }
                }
            };
            let sent = match answer {
                Ok(()) => q.reply(key.clone(), grant.clone()).wait(),
                Err(why) => {
                    tracing::warn!("join refused: {why}");
                    q.reply_err(why.into_bytes()).wait()
                }
            };
            if let Err(e) = sent {
                tracing::warn!("cannot answer a join: {e}");
            }
        })
        .wait()
        .map_err(BridgeError::zenoh)
}
