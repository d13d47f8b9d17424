//! `run.mcap` (issue 14): `orchestrator up scenarios/link-drop.toml` writes
//! it beside `trajectory.csv`, an MCAP reader (the `mcap` crate's) finds the
//! channels, schemas and message counts of the recorded ticks, the lockstep
//! trajectory is byte-identical with recording on and off (and to
//! `--in-process`), and the in-process run records the neighbour estimates
//! with their age. The link-drop fault is moved to 0.5 s and the runs last 3 s.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use common::*;
use serde_json::Value;

const RUN_TIMEOUT: Duration = Duration::from_secs(60);

/// Run to completion; check nothing is left; the summary.
fn finish(o: &mut Orch) -> Value {
    let st = o.wait(RUN_TIMEOUT);
    assert!(
        st.success(),
        "orchestrator failed ({st}):\n{}",
        o.failure_report()
    );
    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    if s["mode"] != "in-process" {
        let (plant, mut pids) = pids(&s);
        pids.push(plant);
        o.assert_clean(&pids);
    }
    s
}

/// topic → (schema name, schema encoding, message encoding, messages) and
/// every message's (topic, log time, JSON), read with the mcap crate.
type Channels = BTreeMap<String, (String, String, String, u64)>;

fn read(path: &Path) -> (Channels, Vec<(String, u64, Value)>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let summary = mcap::Summary::read(&bytes)
        .expect("summary section")
        .expect("a summary");
    let mut ch: Channels = summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("every channel has a schema");
            (
                c.topic.clone(),
                (
                    s.name.clone(),
                    s.encoding.clone(),
                    c.message_encoding.clone(),
                    0,
                ),
            )
        })
        .collect();
    let mut msgs = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("message stream") {
        let m = m.expect("message");
        ch.get_mut(&m.channel.topic).expect("known channel").3 += 1;
        let v: Value = serde_json::from_slice(&m.data).expect("JSON message");
        msgs.push((m.channel.topic.clone(), m.log_time, v));
    }
    (ch, msgs)
}

fn topic<'a>(msgs: &'a [(String, u64, Value)], t: &str) -> Vec<&'a Value> {
    msgs.iter().filter(|m| m.0 == t).map(|m| &m.2).collect()
}

#[test]
fn link_drop_writes_run_mcap_and_the_same_trajectory_with_recording_off() {
    let _g = serial();
    let dir = tempfile::Builder::new()
        .prefix("safeswarm-mcap-")
        .tempdir()
        .expect("temp dir");
    let src = repo().join("scenarios/link-drop.toml");
    let sc = edited_scenario(&src, dir.path(), "link-drop.toml", "at = 10.0", "at = 0.5");
    let args = ["--duration", "3"];
    let mut on = Orch::up(&sc, &dir.path().join("on"), &args);
    let s_on = finish(&mut on);
    let mut off = Orch::up(
        &sc,
        &dir.path().join("off"),
        &[&args[..], &["--no-mcap"]].concat(),
    );
    finish(&mut off);
    let mut ip = Orch::up(
        &sc,
        &dir.path().join("ip"),
        &[&args[..], &["--in-process"]].concat(),
    );
    finish(&mut ip);

    // Recording changes no byte of the lockstep trajectory.
    let csv = on.trajectory();
    assert!(csv.len() > 1000);
    assert!(
        csv == off.trajectory(),
        "lockstep trajectory.csv differs with run.mcap off"
    );
    assert!(
        csv == ip.trajectory(),
        "lockstep trajectory.csv differs from --in-process"
    );
    assert!(
        !off.out.join("run.mcap").exists(),
        "--no-mcap wrote run.mcap"
    );

    // Channels, schemas, counts: one message per channel per recorded tick
    // (default decimation: every 0.1 s = 100 ticks).
    let ticks = s_on["ticks"]["count"].as_u64().expect("ticks.count");
    assert_eq!(ticks, 3000);
    let frames = ticks.div_ceil(100);
    let (ch, msgs) = read(&on.out.join("run.mcap"));
    let mut want: Vec<String> = vec!["/scene".into(), "/log".into()];
    for i in 1..=4 {
        want.push(format!("/follower/{i}"));
        want.push(format!("/agent/{i}/estimates"));
    }
    want.sort();
    assert_eq!(ch.keys().cloned().collect::<Vec<_>>(), want);
    for (t, (schema, enc, menc, n)) in &ch {
        assert_eq!((enc.as_str(), menc.as_str()), ("jsonschema", "json"), "{t}");
        let expected = match t.as_str() {
            "/scene" => "foxglove.SceneUpdate",
            "/log" => "foxglove.Log",
            t if t.starts_with("/follower/") => "safeswarm.Follower",
            _ => "safeswarm.AgentEstimates",
        };
        assert_eq!(schema, expected, "{t}");
        if t != "/log" {
            assert_eq!(*n, frames, "{t}: one message per recorded tick");
        }
    }
    // The scene: 4 UAVs, 4 targets, the leader, 6 obstacles, and every
    // 5th scene 5 trails.
    let scene = topic(&msgs, "/scene");
    let ents = scene[25]["entities"].as_array().expect("entities");
    assert_eq!(ents.len(), 4 + 4 + 1 + 6 + 5);
    let plain = scene[26]["entities"].as_array().expect("entities");
    assert_eq!(plain.len(), 4 + 4 + 1 + 6);
    let trail = ents.iter().find(|e| e["id"] == "trail/1").expect("trail/1");
    assert!(
        trail["lines"][0]["points"]
            .as_array()
            .expect("points")
            .len()
            > 20
    );
    // The fault is logged at its tick (t = 0.5 s).
    let logs: Vec<&(String, u64, Value)> = msgs.iter().filter(|m| m.0 == "/log").collect();
    assert!(
        logs.iter().any(|(_, ns, v)| *ns == 500_000_000
            && v["message"]
                .as_str()
                .is_some_and(|m| m.contains("drop") && m.contains("starts"))),
        "no fault start in /log: {logs:?}"
    );
    // Multi-process: the plant does not see the inboxes.
    let est = topic(&msgs, "/agent/3/estimates");
    assert_eq!(est[1]["source"], "plant");
    assert!(est[1]["neighbours"].is_null() && est[1]["own"]["chi"]["x"].is_number());

    // In-process: the same follower records, and the estimates held, with
    // their age: link 1 → 3 loses half its messages from 0.5 s.
    let (ch_ip, msgs_ip) = read(&ip.out.join("run.mcap"));
    assert_eq!(
        ch_ip.keys().collect::<Vec<_>>(),
        ch.keys().collect::<Vec<_>>()
    );
    // Equal but for the QP's wall time.
    let plain = |v: &Value| {
        let mut v = v.clone();
        v["qp"]["solve_us"] = Value::Null;
        v
    };
    for i in 1..=4 {
        let t = format!("/follower/{i}");
        let (a, b) = (topic(&msgs_ip, &t), topic(&msgs, &t));
        assert_eq!(a.len(), b.len(), "{t}");
        for (x, y) in a.iter().zip(&b) {
            assert!(plain(x) == plain(y), "{t}: in-process {x} vs lockstep {y}");
        }
    }
    let est = topic(&msgs_ip, "/agent/3/estimates");
    assert_eq!(est.len() as u64, frames);
    let ages_from_1: Vec<u64> = est
        .iter()
        .filter(|e| e["tick"].as_u64().is_some_and(|k| k > 500))
        .flat_map(|e| e["neighbours"].as_array().cloned().unwrap_or_default())
        .filter(|n| n["from"] == 1)
        .filter_map(|n| n["age_ticks"].as_u64())
        .collect();
    assert!(
        !ages_from_1.is_empty(),
        "no estimates of follower 1 at follower 3"
    );
    assert!(ages_from_1.iter().all(|&a| a >= 1));
    assert!(
        ages_from_1.iter().any(|&a| a > 1),
        "no dropped estimate: {ages_from_1:?}"
    );
    assert_eq!(est[1]["source"], "inbox");
}
