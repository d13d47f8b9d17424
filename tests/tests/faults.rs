//! Faults against real processes (issue 4): scripted kill/restart, stall,
//! delay, drop, partition and corrupt in lockstep (each byte-identical to
//! `--in-process`), a user's `kill -9` during a realtime run, and live
//! commands (`orchestrator stall|status RUN`) against a running run.
//!
//! Scenarios are `paper.toml` with `[[faults]]` tables appended, a few
//! seconds long (`--duration`). Every run is bounded in time and cleaned up
//! on failure (`common::Orch`); each test checks that nothing is left.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::*;
use serde_json::Value;

const RUN_TIMEOUT: Duration = Duration::from_secs(60);

fn tmp() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("safeswarm-faults-")
        .tempdir()
        .expect("temp dir")
}

/// paper.toml with `faults` (TOML `[[faults]]` tables) appended.
fn with_faults(dir: &Path, name: &str, faults: &str) -> PathBuf {
    let text = std::fs::read_to_string(paper()).expect("paper.toml");
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, format!("{text}\n{faults}\n")).expect("write scenario");
    p
}

/// Run to completion (exit 0), check nothing is left, return the summary.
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
        let (plant, mut agents) = pids(&s);
        agents.push(plant);
        if let Some(r) = s["restarts"].as_array() {
            agents.extend(r.iter().filter_map(|x| x["pid"].as_u64()).map(|p| p as u32));
        }
        o.assert_clean(&agents);
        assert!(
            !o.out.join("control.sock").exists(),
            "control socket left behind"
        );
    }
    s
}

/// In-process and lockstep runs of `scenario`; asserts equal trajectories.
/// Returns (in-process summary, lockstep summary, lockstep trajectory).
fn reference_and_lockstep(dir: &Path, scenario: &Path, duration: &str) -> (Value, Value, Vec<u8>) {
    let name = scenario.file_stem().unwrap().to_string_lossy().to_string();
    let mut i = Orch::up(
        scenario,
        &dir.join(format!("{name}-inproc")),
        &["--in-process", "--duration", duration],
    );
    let si = finish(&mut i);
    let mut m = Orch::up(
        scenario,
        &dir.join(format!("{name}-lockstep")),
        &["--mode", "lockstep", "--duration", duration],
    );
    let sm = finish(&mut m);
    let (a, b) = (i.trajectory(), m.trajectory());
    assert_same(&a, &b, &format!("{name}: lockstep vs --in-process"));
    assert_eq!(
        si["faults"].as_array().map(Vec::len),
        sm["faults"].as_array().map(Vec::len)
    );
    assert_eq!(si["events"], sm["events"], "{name}: run logs differ");
    (si, sm, b)
}

fn assert_same(a: &[u8], b: &[u8], what: &str) {
    assert!(
        a.len() > 1000,
        "{what}: trajectory too short ({} bytes)",
        a.len()
    );
    if a != b {
        let first = a
            .iter()
            .zip(b)
            .position(|(x, y)| x != y)
            .unwrap_or(a.len().min(b.len()));
        let line = a[..first].iter().filter(|&&c| c == b'\n').count() + 1;
        let show = |t: &[u8]| {
            String::from_utf8_lossy(t)
                .lines()
                .nth(line - 1)
                .unwrap_or("")
                .to_string()
        };
        panic!(
            "{what}: trajectory.csv differs (sizes {} vs {}), first at line {line}:\n{}\n{}",
            a.len(),
            b.len(),
            show(a),
            show(b)
        );
    }
}

/// (tick, agent 1-based, px, py, pz, status) of every row.
fn rows(csv: &[u8]) -> Vec<(u64, usize, [f64; 3], String)> {
    let text = String::from_utf8_lossy(csv);
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).expect(n);
    let (ct, ca, cx, cs) = (col("tick"), col("agent"), col("px"), col("status"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| f[i].parse::<f64>().unwrap_or(f64::NAN);
            (
                f[ct].parse().expect("tick"),
                f[ca].parse().expect("agent"),
                [num(cx), num(cx + 1), num(cx + 2)],
                f[cs].to_string(),
            )
        })
        .collect()
}

fn statuses_of(csv: &[u8], agent: usize, ticks: std::ops::Range<u64>) -> Vec<String> {
    rows(csv)
        .into_iter()
        .filter(|r| r.1 == agent && ticks.contains(&r.0))
        .map(|r| r.3)
        .collect()
}

fn fault<'a>(s: &'a Value, kind: &str) -> &'a Value {
    s["faults"]
        .as_array()
        .and_then(|f| f.iter().find(|x| x["kind"] == kind))
        .unwrap_or_else(|| panic!("no {kind} fault in {}", s["faults"]))
}

#[test]
fn kill_and_restart_in_lockstep_equal_in_process_and_repeat() {
    let _g = serial();
    let d = tmp();
    let sc = with_faults(
        d.path(),
        "kill",
        "[[faults]]\nkind = \"kill\"\nagent = 2\nat = 1.0\nduration = 1.0\n",
    );
    let (_si, sm, traj) = reference_and_lockstep(d.path(), &sc, "3");
    // A second lockstep run: the same trajectory.
    let mut again = Orch::up(
        &sc,
        &d.path().join("again"),
        &["--mode", "lockstep", "--duration", "3"],
    );
    finish(&mut again);
    assert_same(&traj, &again.trajectory(), "two lockstep runs");

    let f = fault(&sm, "kill");
    assert_eq!(f["source"], "scripted");
    assert_eq!(
        (f["start_tick"].as_u64(), f["end_tick"].as_u64()),
        (Some(1000), Some(2000))
    );
    assert_eq!(f["detection_ticks"], 0, "{f}");
    assert!(f["detection_ms"].as_f64().is_some_and(|x| x >= 0.0), "{f}");
    assert!(f["min_h_live"].as_f64().is_some_and(|h| h > 0.0), "{f}");
    // Dead while killed, back with a fresh controller afterwards.
    let during = statuses_of(&traj, 2, 1000..2000);
    assert!(
        !during.is_empty() && during.iter().all(|s| s == "dead"),
        "{during:?}"
    );
    let after = statuses_of(&traj, 2, 2000..3000);
    assert!(after.iter().all(|s| s == "ok" || s == "stale"), "{after:?}");
    let restarts = sm["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    assert_eq!(restarts[0]["agent"], 2);
    let exits = sm["agent_exits"].as_array().expect("agent_exits");
    assert!(
        exits
            .iter()
            .any(|x| x["agent"] == 1 && x["exit"].as_str().is_some_and(|e| e.contains("SIGKILL"))),
        "the scripted kill is a real SIGKILL: {exits:?}"
    );
    let ev: Vec<&str> = sm["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        ev.iter().any(|e| e.contains("follower 2: killed")),
        "{ev:?}"
    );
    assert!(
        ev.iter().any(|e| e.contains("follower 2: restarted")),
        "{ev:?}"
    );
    // Follower 4 hears only follower 2: cut off from the leader while it is dead.
    assert!(
        ev.iter()
            .any(|e| e.contains("follower 4: no path to the leader")),
        "{ev:?}"
    );
}

#[test]
fn stall_holds_then_brakes_and_resumes_identically() {
    let _g = serial();
    let d = tmp();
    let sc = with_faults(
        d.path(),
        "stall",
        "[[faults]]\nkind = \"stall\"\nagent = 3\nat = 1.0\nduration = 0.5\n",
    );
    let (_si, sm, traj) = reference_and_lockstep(d.path(), &sc, "2.5");
    let during = statuses_of(&traj, 3, 1000..1500);
    assert!(during.iter().any(|s| s == "hold"), "{during:?}");
    assert!(during.iter().any(|s| s == "brake"), "{during:?}");
    let after = statuses_of(&traj, 3, 1510..2500);
    assert!(after.iter().all(|s| s == "ok" || s == "stale"), "{after:?}");
    let f = fault(&sm, "stall");
    assert_eq!(f["detection_ticks"], 0, "{f}");
    assert!(
        sm["agent_exits"].as_array().is_some_and(Vec::is_empty),
        "a stall kills nobody: {}",
        sm["agent_exits"]
    );
}

/// A stall shorter than the world queue (8 samples): on SIGCONT the agent
/// finds the world after its last one still queued and must read on to the
/// newest (runtime::agent `newest_world`), as the reference does. It
/// failed about 1 run in 25 while SIGCONT's handler could run on the stdin
/// thread (ipc_types::child::start now blocks SIGCONT there).
#[test]
fn a_short_stall_resumes_at_the_newest_world() {
    let _g = serial();
    let d = tmp();
    let sc = with_faults(
        d.path(),
        "short-stall",
        "[[faults]]\nkind = \"stall\"\nagent = 3\nat = 1.0\nduration = 0.004\n",
    );
    let (_si, _sm, traj) = reference_and_lockstep(d.path(), &sc, "1.5");
    let during = statuses_of(&traj, 3, 1000..1010);
    assert!(during.iter().any(|s| s == "hold"), "{during:?}");
}

#[test]
fn delay_drop_and_partition_act_in_the_receivers() {
    let _g = serial();
    let d = tmp();
    for (name, text) in [
        (
            "delay",
            "[[faults]]\nkind = \"delay\"\nagent = 2\nat = 0.5\nduration = 1.0\ndelay = 0.15\n",
        ),
        (
            "drop",
            "[[faults]]\nkind = \"drop\"\nlinks = [[1, 3], [2, 4]]\nat = 0.5\nduration = 1.0\nprobability = 0.5\nseed = 42\n",
        ),
        (
            "partition",
            "[[faults]]\nkind = \"partition\"\nlinks = [[2, 4]]\nat = 0.5\nduration = 1.0\n",
        ),
    ] {
        let sc = with_faults(d.path(), name, text);
        let (_si, sm, traj) = reference_and_lockstep(d.path(), &sc, "2");
        let f = fault(&sm, name);
        let inbox = sm["inbox"].as_array().expect("inbox");
        let sum = |k: &str| inbox.iter().filter_map(|x| x[k].as_u64()).sum::<u64>();
        match name {
            // 150 ms > the 100-tick staleness: the receivers see a silent neighbour.
            "delay" => {
                assert!(sum("delayed_by_fault") > 0, "{inbox:?}");
                assert_eq!(f["detection_ticks"], 100, "{f}");
            }
            "drop" => assert!(sum("dropped_by_fault") > 500, "{inbox:?}"),
            _ => {
                assert!(sum("dropped_by_fault") >= 1000, "{inbox:?}");
                assert_eq!(f["detection_ticks"], 100, "{f}");
                // Follower 4 hears only follower 2: it reports the silence.
                let st = statuses_of(&traj, 4, 700..1500);
                assert!(st.iter().all(|s| s == "stale"), "{st:?}");
            }
        }
    }
}

#[test]
fn corrupt_agents_are_rejected_counted_and_never_integrated() {
    let _g = serial();
    let d = tmp();
    for how in ["non_finite", "out_of_bounds", "out_of_order"] {
        let sc = with_faults(
            d.path(),
            &format!("corrupt-{how}"),
            &format!(
                "[[faults]]\nkind = \"corrupt\"\nagent = 3\nat = 1.0\nduration = 0.5\ncorrupt = \"{how}\"\n"
            ),
        );
        let (si, sm, traj) = reference_and_lockstep(d.path(), &sc, "2");
        let rows = rows(&traj);
        assert!(
            rows.iter().all(|r| r.2.iter().all(|x| x.is_finite())),
            "{how}: a non-finite position in trajectory.csv"
        );
        let st = statuses_of(&traj, 3, 1000..1500);
        assert!(
            st.iter().all(|s| s == "hold" || s == "brake"),
            "{how}: {st:?}"
        );
        let rejected = sm["rejected_commands"].as_u64().unwrap_or(0);
        let inbox_rej: u64 = sm["inbox"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|x| x["rejected"].as_u64())
            .sum();
        match how {
            "out_of_order" => {
                assert!(
                    sm["out_of_order_commands"].as_u64().unwrap_or(0) >= 500,
                    "{sm}"
                );
                assert!(inbox_rej > 0, "stale estimates rejected by the neighbours");
            }
            _ => {
                assert_eq!(
                    rejected, 500,
                    "{how}: every command of the 500 ticks rejected"
                );
                assert_eq!(si["rejected_commands"], rejected);
                if how == "non_finite" {
                    // Follower 3's neighbours (1 and 2) reject its NaN estimates.
                    assert_eq!(inbox_rej, 1000, "{}", sm["inbox"]);
                }
            }
        }
    }
}

/// `status --json` of a run (None if it is not answering yet).
fn status_json(run: &Path) -> Option<Value> {
    let out = Command::new(orchestrator_bin())
        .args(["status", "--json"])
        .arg(run)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

#[test]
fn a_user_kill_9_during_a_realtime_run_is_a_reported_loss() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(
        &paper(),
        &d.path().join("rt"),
        &["--mode", "realtime", "--duration", "3"],
    );
    o.expect_children(4);
    let run = o.out.clone();
    assert!(
        wait_until(Duration::from_secs(10), || status_json(&run)
            .is_some_and(|s| s["tick"].as_u64().is_some_and(|t| t > 300))),
        "the run never reached tick 300:\n{}",
        o.output()
    );
    let kids = o.note_children();
    let victim = *kids
        .iter()
        .rfind(|&&k| comm(k) == "agent")
        .expect("an agent");
    // SAFETY: an agent process of this test's run.
    unsafe {
        libc::kill(victim as libc::pid_t, libc::SIGKILL);
    }
    let s = finish(&mut o);
    assert_eq!(s["ticks"]["count"], 3000);
    let (_, agents) = pids(&s);
    let idx = agents
        .iter()
        .position(|&p| p == victim)
        .expect("victim pid");
    let f = fault(&s, "kill");
    assert_eq!(f["source"], "live");
    assert_eq!(f["agents"][0], idx + 1);
    assert!(
        f["detection_ms"]
            .as_f64()
            .is_some_and(|ms| ms > 0.0 && ms < 1000.0),
        "detection latency {f}"
    );
    assert!(
        s["dead_agents"]
            .as_array()
            .unwrap()
            .iter()
            .any(|x| x["agent"] == idx),
        "{}",
        s["dead_agents"]
    );
    let traj = o.trajectory();
    let last = rows(&traj)
        .into_iter()
        .rfind(|r| r.1 == idx + 1)
        .expect("rows");
    assert_eq!(last.3, "dead", "the killed follower ends dead: {last:?}");
}

#[test]
fn live_stall_and_status_against_a_running_realtime_run() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(
        &paper(),
        &d.path().join("live"),
        &["--mode", "realtime", "--duration", "3"],
    );
    o.expect_children(4);
    let run = o.out.clone();
    let mut st = None;
    assert!(
        wait_until(Duration::from_secs(10), || {
            st = status_json(&run).filter(|s| s["tick"].as_u64().is_some_and(|t| t > 200));
            st.is_some()
        }),
        "no status:\n{}",
        o.output()
    );
    let st = st.unwrap();
    let agents = st["agents"].as_array().expect("agents");
    assert_eq!(agents.len(), 4, "{st}");
    assert!(
        agents
            .iter()
            .all(|a| a["process"] == "alive" && a["pid"].as_u64() > Some(0)),
        "{st}"
    );
    assert_eq!(st["links"].as_array().map(Vec::len), Some(6), "{st}");
    // The human form too.
    let human = Command::new(orchestrator_bin())
        .arg("status")
        .arg(&run)
        .output()
        .expect("status");
    assert!(human.status.success());
    assert!(
        String::from_utf8_lossy(&human.stdout).contains("tick"),
        "{human:?}"
    );

    let out = Command::new(orchestrator_bin())
        .arg("stall")
        .arg(&run)
        .args(["2", "200ms"])
        .output()
        .expect("stall");
    assert!(out.status.success(), "stall refused: {out:?}");
    // A bad request is refused with a clear error and a non-zero status.
    let bad = Command::new(orchestrator_bin())
        .arg("stall")
        .arg(&run)
        .args(["9", "200ms"])
        .output()
        .expect("stall");
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("no follower 9"),
        "{bad:?}"
    );

    // A live link fault travels plant → agents on `<run>/faults` (the
    // world counts what was sent, so agents read that queue only then).
    let cut = Command::new(orchestrator_bin())
        .arg("partition")
        .arg(&run)
        .args(["2", "4", "--for", "1s"])
        .output()
        .expect("partition");
    assert!(cut.status.success(), "partition refused: {cut:?}");

    let s = finish(&mut o);
    let p = fault(&s, "partition");
    assert_eq!(p["source"], "live", "{p}");
    let inbox = s["inbox"].as_array().expect("inbox");
    let dropped: u64 = inbox
        .iter()
        .filter_map(|x| x["dropped_by_fault"].as_u64())
        .sum();
    // 1 s at 1 kHz of follower 2's estimates, cut before follower 4's inbox.
    assert!(dropped >= 500, "{inbox:?}");
    let f = fault(&s, "stall");
    assert_eq!(f["source"], "live");
    assert_eq!(f["agents"][0], 2);
    let (start, end) = (
        f["start_tick"].as_u64().unwrap(),
        f["end_tick"].as_u64().unwrap(),
    );
    assert_eq!(end - start, 200, "{f}");
    let traj = o.trajectory();
    let during = statuses_of(&traj, 2, start + 5..end);
    assert!(
        during.iter().any(|s| s == "hold" || s == "brake"),
        "{during:?}"
    );
    assert!(
        s["agent_exits"].as_array().is_some_and(Vec::is_empty),
        "{}",
        s["agent_exits"]
    );
}
