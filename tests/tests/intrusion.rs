//! A rogue publisher against a live lockstep run (issue 15, items 1 and 2).
//!
//! The test binary attaches to the run with the run's own iceoryx2
//! configuration, as a second process of the same user would. Every
//! service admits only its owner: while the plant and an agent live, the
//! rogue cannot even open a publisher on `control` (a STOP), `world` or a
//! live agent's `command/<i>`. Once follower 2 is killed (a scripted kill,
//! no restart) its slots are free: the rogue takes `command/1` and
//! `estimate/1` and floods them. The plant and follower 2's neighbours
//! drop every sample (wrong sender), the run completes, `trajectory.csv` is
//! byte-identical to the same run without the rogue, and `summary.json`
//! lists each as an `intrusion` fault naming the rogue's publisher id.

mod common;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use iceoryx2::prelude::*;
use ipc_types::{services, CommandMsg, ControlMsg, EstimateMsg, RunIds, ServiceNames};
use serde_json::Value;

const RUN_TIMEOUT: Duration = Duration::from_secs(120);
const DURATION: &str = "300";

fn scenario(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(paper()).expect("paper.toml");
    let p = dir.join("rogue.toml");
    // Follower 2 is killed for good at 0.3 s: its command and estimate
    // services have no owner from then on.
    let kill = "[[faults]]\nkind = \"kill\"\nagent = 2\nat = 0.3\n";
    std::fs::write(&p, format!("{text}\n{kill}\n")).expect("write scenario");
    p
}

/// The ids of the live run of orchestrator `pid` (its root in the base directory).
fn run_ids(pid: u32) -> Option<RunIds> {
    let base = ipc_types::root::base_dir();
    let prefix = format!("ss{pid}x");
    let rd = std::fs::read_dir(&base).ok()?;
    rd.flatten().find_map(|e| {
        let name = e.file_name().to_string_lossy().to_string();
        (name.starts_with(&prefix) && e.path().is_dir()).then(|| RunIds::from_run_id(&base, &name))
    })
}

/// What the rogue managed.
#[derive(Debug, Default)]
struct Rogue {
    /// Publisher creation refused on a service with a live owner: (service, refused).
    refused: Vec<(String, bool)>,
    /// The owners were still there after the attempts (the run had not ended).
    owners_present: bool,
    /// Publisher ids of the rogue's command/1 and estimate/1 publishers.
    command_id: Option<String>,
    estimate_id: Option<String>,
    sent: u64,
}

fn hex(id: iceoryx2::identifiers::UniquePublisherId) -> String {
    format!("{:032x}", id.value())
}

/// Attach to the run as a rogue: try the plant's services and a live
/// agent's command service, then take follower 2's services once they are
/// free and publish until `stop`.
fn rogue(ids: RunIds, sc: scenario::Scenario, stop: Arc<AtomicBool>) -> Rogue {
    let mut out = Rogue::default();
    // A rogue removes the dead agent's ports to take its place, as a
    // restarted agent does.
    let cfg = ids.iox_config_replacing().expect("iceoryx2 config");
    let node = NodeBuilder::new()
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("rogue node");
    // Sized as the run's own processes open them (else an open would ask
    // for more subscriber slots than the services have).
    let names = ServiceNames::for_scenario(&ids.run_id, &sc);
    // Read the world (allowed: an observer) until the run ticks: every
    // agent is connected then, and the rogue stamps its commands with the
    // plant's current tick.
    let t = Instant::now();
    let (world, worlds) = loop {
        if let Ok(w) = services::world(&node, &names) {
            if let Ok(sub) = w.subscriber_builder().create() {
                break (w, sub);
            }
        }
        assert!(t.elapsed() < Duration::from_secs(30), "no world service");
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut tick = None;
    while tick.is_none() {
        assert!(t.elapsed() < Duration::from_secs(60), "no world sample");
        while let Ok(Some(w)) = worlds.receive() {
            tick = Some(w.tick);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut tick = tick.unwrap_or(0);
    // A STOP on control, a world, a command of live follower 1: refused.
    let control = services::control(&node, &names).expect("control service");
    let stop_pub = control.publisher_builder().create();
    if let Ok(p) = &stop_pub {
        let _ = p.send_copy(ControlMsg {
            kind: ipc_types::control::STOP,
            _reserved: 0,
            tick,
        });
    }
    out.refused.push((names.control(), stop_pub.is_err()));
    out.refused
        .push((names.world(), world.publisher_builder().create().is_err()));
    let cmd0 = services::command(&node, &names, 0).expect("command/0");
    out.refused
        .push((names.command(0), cmd0.publisher_builder().create().is_err()));
    // Those owners were all there: the plant, follower 1.
    out.owners_present = world.dynamic_config().number_of_publishers() == 1
        && cmd0.dynamic_config().number_of_publishers() == 1;

    // Follower 2's command and estimate slots free up once it is dead
    // (opening a service removes a dead node's ports).
    let t = Instant::now();
    let mut command = None;
    let mut estimate = None;
    while (command.is_none() || estimate.is_none())
        && !stop.load(Ordering::Relaxed)
        && t.elapsed() < Duration::from_secs(60)
    {
        if command.is_none() {
            if let Ok(svc) = services::command(&node, &names, 1) {
                command = svc.publisher_builder().create().ok();
            }
        }
        if estimate.is_none() {
            if let Ok(svc) = services::estimate(&node, &names, 1) {
                estimate = svc.publisher_builder().create().ok();
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (Some(command), Some(estimate)) = (command, estimate) else {
        return out;
    };
    out.command_id = Some(hex(command.id()));
    out.estimate_id = Some(hex(estimate.id()));
    // Flood: full thrust, stamped with the plant's current tick, and
    // estimates claiming to be follower 2's; until the plant is gone (its
    // control publisher with it).
    while !stop.load(Ordering::Relaxed) && control.dynamic_config().number_of_publishers() > 0 {
        while let Ok(Some(w)) = worlds.receive() {
            tick = w.tick;
        }
        let mut c = CommandMsg {
            tick,
            agent: 1,
            ..CommandMsg::default()
        };
        c.u = [15.0, 15.0, -15.0];
        let _ = command.send_copy(c);
        let e = EstimateMsg {
            tick,
            agent: 1,
            chi: [500.0; 3],
            zeta: [50.0; 3],
            ..EstimateMsg::default()
        };
        let _ = estimate.send_copy(e);
        out.sent += 1;
        std::thread::sleep(Duration::from_micros(200));
    }
    out
}

fn intrusions(s: &Value) -> Vec<&Value> {
    s["faults"]
        .as_array()
        .map(|f| f.iter().filter(|x| x["kind"] == "intrusion").collect())
        .unwrap_or_default()
}

#[test]
fn a_rogue_publisher_changes_nothing_and_is_reported() {
    let _g = serial();
    let dir = tempfile::Builder::new()
        .prefix("safeswarm-rogue-")
        .tempdir()
        .expect("temp dir");
    let sc = scenario(dir.path());
    let args = ["--mode", "lockstep", "--duration", DURATION, "--no-mcap"];

    // Without the rogue.
    let mut clean = Orch::up(&sc, &dir.path().join("clean"), &args);
    let st = clean.wait(RUN_TIMEOUT);
    assert!(
        st.success(),
        "run without the rogue failed ({st}):\n{}",
        clean.failure_report()
    );
    let reference = clean.trajectory();
    assert!(intrusions(&clean.summary()).is_empty());

    // With it.
    let mut o = Orch::up(&sc, &dir.path().join("rogue"), &args);
    let pid = o.pid;
    let mut ids = None;
    assert!(
        wait_until(Duration::from_secs(30), || {
            ids = run_ids(pid);
            ids.is_some()
        }),
        "the run's root did not appear:\n{}",
        o.output()
    );
    let stop = Arc::new(AtomicBool::new(false));
    let rogue_thread = {
        let (ids, stop) = (ids.expect("run ids"), stop.clone());
        let parsed = scenario::load(&sc).expect("the rogue's scenario");
        std::thread::spawn(move || rogue(ids, parsed, stop))
    };
    let st = o.wait(RUN_TIMEOUT);
    stop.store(true, Ordering::Relaxed);
    let r = rogue_thread.join().expect("rogue thread");
    let plant_log = std::fs::read_to_string(o.out.join("logs/plant.log")).unwrap_or_default();
    assert!(
        st.success(),
        "run with the rogue failed ({st}):\n{}\nplant log:\n{plant_log}",
        o.output()
    );

    assert!(
        r.owners_present,
        "the run ended before the rogue tried: {r:?}"
    );
    for (service, refused) in &r.refused {
        assert!(refused, "a second publisher was admitted on {service}");
    }
    let (Some(cmd_id), Some(est_id)) = (&r.command_id, &r.estimate_id) else {
        panic!("the rogue never got follower 2's services: {r:?}");
    };
    assert!(r.sent > 0, "{r:?}");

    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    let got = o.trajectory();
    assert!(got.len() > 1000);
    assert!(
        got == reference,
        "trajectory.csv differs from the run without the rogue"
    );

    let found = intrusions(&s);
    let on = |suffix: &str, id: &str| {
        found.iter().find(|x| {
            x["intruder"]["service"]
                .as_str()
                .is_some_and(|v| v.ends_with(suffix))
                && x["intruder"]["publisher"] == id
        })
    };
    let c = on("/command/1", cmd_id).unwrap_or_else(|| panic!("no command intrusion: {found:?}"));
    assert_eq!(c["intruder"]["receiver"], "plant");
    assert_eq!(c["agents"], serde_json::json!([2]));
    assert!(c["intruder"]["samples"].as_u64().unwrap_or(0) > 0);
    // Follower 2's estimates are read by followers 3 and 4.
    let e = on("/estimate/1", est_id).unwrap_or_else(|| panic!("no estimate intrusion: {found:?}"));
    assert!(
        e["intruder"]["receiver"]
            .as_str()
            .is_some_and(|r| r.starts_with("agent-")),
        "{e}"
    );
    drop(o);
    drop(clean);
}
