//! `orchestrator bench` end to end on a tiny run: 1 and 2 agents, 500
//! lockstep ticks, every transport. Checks bench.json's schema, that every
//! percentile is finite and ordered, and that no shared-memory file of the
//! run remains.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

fn pcts_ok(v: &Value, what: &str) {
    let keys = ["p50", "p90", "p99", "p999", "max"];
    let xs: Vec<f64> = keys
        .iter()
        .map(|k| {
            v[k].as_f64()
                .unwrap_or_else(|| panic!("{what}.{k} missing or not a number: {v}"))
        })
        .collect();
    for (k, x) in keys.iter().zip(&xs) {
        assert!(x.is_finite() && *x > 0.0, "{what}.{k} = {x}");
    }
    for w in xs.windows(2) {
        assert!(w[0] <= w[1], "{what} percentiles not ordered: {xs:?}");
    }
}

fn shm_files_of(pid: u32) -> Vec<String> {
    let prefix = format!("ss{pid}x");
    let base = ipc_types::root::base_dir();
    let mut v = Vec::new();
    for dir in [Path::new("/dev/shm"), &base] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if name.starts_with(&prefix) {
                    v.push(format!("{}/{name}", dir.display()));
                }
            }
        }
    }
    v
}

/// Run `orchestrator <args> --out <out>` to its end (at most 180 s);
/// returns its pid. Panics with its stderr when it fails.
fn run_to_end(args: &[&str], out: &Path) -> u32 {
    let mut child = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .args(args)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start orchestrator bench");
    let pid = child.id();
    let deadline = Instant::now() + Duration::from_secs(180);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("orchestrator {args:?} did not finish within 180 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(
        status.success(),
        "orchestrator {args:?} failed: {status}\n{err}"
    );
    pid
}

/// A bench of one measurement: its entry in bench.json and the
/// orchestrator's pid.
fn the_one_result(args: &[&str], out: &Path) -> (Value, u32) {
    let pid = run_to_end(args, out);
    let text = std::fs::read_to_string(out.join("bench.json")).expect("bench.json");
    let doc: Value = serde_json::from_str(&text).expect("bench.json is JSON");
    let results = doc["results"].as_array().expect("results");
    assert_eq!(results.len(), 1, "{results:#?}");
    (results[0].clone(), pid)
}

#[test]
fn tiny_bench_writes_a_valid_report_and_cleans_up() {
    let out = tempfile::tempdir().expect("temp dir");
    let pid = run_to_end(
        &[
            "bench", "--agents", "1,2", "--ticks", "500", "--modes", "lockstep", "--quiet",
        ],
        out.path(),
    );

    let text = std::fs::read_to_string(out.path().join("bench.json")).expect("bench.json");
    let doc: Value = serde_json::from_str(&text).expect("bench.json is JSON");
    let m = &doc["machine"];
    assert!(
        m["cpus"].as_u64().is_some_and(|c| c >= 1),
        "machine.cpus: {m}"
    );
    assert!(
        m["model"].is_string() && m["kernel"].is_string(),
        "machine: {m}"
    );
    assert!(doc["command"].as_str().is_some_and(|c| c.contains("bench")));
    let p = &doc["payload_bytes"];
    for k in ["world", "estimate", "command"] {
        assert!(
            p[k].as_u64().is_some_and(|b| b > 0),
            "payload_bytes.{k}: {p}"
        );
    }
    let per_tick = p["per_tick"].as_array().expect("payload_bytes.per_tick");
    assert_eq!(per_tick.len(), 2);

    let results = doc["results"].as_array().expect("results");
    // 2 sizes x 1 mode x 4 transports.
    assert_eq!(results.len(), 8, "{results:#?}");
    let mut seen = std::collections::BTreeSet::new();
    for r in results {
        let t = r["transport"].as_str().expect("transport");
        assert!(
            ["iceoryx2", "uds", "in-process", "floor"].contains(&t),
            "{t}"
        );
        assert_eq!(r["mode"], "lockstep");
        let n = r["agents"].as_u64().expect("agents");
        assert!(n == 1 || n == 2);
        assert_eq!(r["status"], "ok", "{r:#}");
        assert!(r["ticks"].as_u64().is_some_and(|k| k > 0 && k <= 500));
        pcts_ok(&r["round_trip_us"], &format!("{t}/{n} round_trip_us"));
        if t == "floor" {
            // Nothing is sent and nothing computed: only the round trip.
            assert!(r["compute_us"].is_null() && r["link_us"].is_null(), "{r:#}");
        } else {
            pcts_ok(&r["compute_us"], &format!("{t}/{n} compute_us"));
            if n == 2 {
                pcts_ok(&r["link_us"], &format!("{t}/{n} link_us"));
            } else {
                assert!(
                    r["link_us"].is_null(),
                    "one agent has no neighbour link: {r:#}"
                );
            }
        }
        assert_eq!(r["leftover_files"].as_array().map(|v| v.len()), Some(0));
        seen.insert((t.to_string(), n));
    }
    assert_eq!(seen.len(), 8, "every (transport, size) once");

    let md = std::fs::read_to_string(out.path().join("bench.md")).expect("bench.md");
    assert!(md.contains("| iceoryx2 | lockstep | 2 |"), "{md}");
    let png = std::fs::read(out.path().join("bench.png")).expect("bench.png");
    assert!(png.len() > 1000 && png.starts_with(b"\x89PNG"));

    let left = shm_files_of(pid);
    assert!(left.is_empty(), "files of the run left behind: {left:?}");
    assert!(Path::new("/dev/shm").exists());
}

/// `bench --scenario`: three short whole runs of the paper scenario (in
/// process, lockstep, lockstep with the trivial law), compared; the runs'
/// directories are removed, nothing of the lockstep runs is left in
/// shared memory.
#[test]
fn whole_run_comparison_of_a_short_paper_run() {
    let out = tempfile::tempdir().expect("temp dir");
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let pid = run_to_end(
        &[
            "bench",
            "--scenario",
            paper,
            "--duration",
            "0.5",
            "--repeat",
            "1",
            "--quiet",
        ],
        out.path(),
    );
    let text = std::fs::read_to_string(out.path().join("whole.json")).expect("whole.json");
    let doc: Value = serde_json::from_str(&text).expect("whole.json is JSON");
    assert_eq!(doc["scenario"], "paper");
    assert_eq!(doc["ticks"], 500);
    assert_eq!(doc["identical"], true, "{doc:#}");
    let runs = doc["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 3, "{doc:#}");
    let modes: Vec<&str> = runs.iter().filter_map(|r| r["mode"].as_str()).collect();
    assert_eq!(modes, ["in-process", "lockstep", "lockstep-trivial"]);
    // Only the lockstep run with the scenario's controller is compared
    // with the in-process trajectory.
    assert!(runs[0]["identical_to_in_process"].is_null(), "{doc:#}");
    assert!(runs[2]["identical_to_in_process"].is_null(), "{doc:#}");
    for r in runs {
        assert!(r["wall_s"].as_f64().is_some_and(|w| w > 0.0), "{r}");
    }
    // The lockstep run's wall time split: set-up and tick loop within it,
    // the tick loop per tick its loop time over the 500 ticks.
    assert!(runs[0]["lockstep"].is_null(), "{doc:#}");
    let split = &runs[1]["lockstep"];
    let f = |k: &str| {
        split[k]
            .as_f64()
            .unwrap_or_else(|| panic!("no lockstep.{k} in {doc:#}"))
    };
    let wall = runs[1]["wall_s"].as_f64().unwrap_or(0.0);
    assert!(f("setup_s") > 0.0 && f("tick_loop_s") > 0.0, "{split}");
    assert!(
        f("setup_s") + f("tick_loop_s") <= wall,
        "{split} in {wall} s"
    );
    assert!(
        (f("per_tick_us") - f("tick_loop_s") * 1e6 / 500.0).abs() < 1e-6 * f("per_tick_us"),
        "{split}"
    );
    assert!(f("round_trip_p50_us") > 0.0, "{split}");
    // The agents' step is inside their turn, so inside a tick of the loop.
    assert!(
        f("agent_step_p50_us") > 0.0 && f("agent_step_p50_us") < f("per_tick_us"),
        "{split}"
    );
    // The trivial-law run is split like the lockstep one; the
    // controller's share is the difference of the two ticks (one
    // repetition: the medians are the runs' own figures).
    let tick = |r: &Value| r["lockstep"]["per_tick_us"].as_f64().unwrap_or(f64::NAN);
    let (ls_tick, tr_tick) = (tick(&runs[1]), tick(&runs[2]));
    assert!(tr_tick > 0.0, "{doc:#}");
    assert!(
        runs[2]["lockstep"]["round_trip_p50_us"]
            .as_f64()
            .is_some_and(|x| x > 0.0),
        "{doc:#}"
    );
    assert_eq!(doc["median_tick_us"].as_f64(), Some(ls_tick), "{doc:#}");
    assert_eq!(
        doc["median_trivial_tick_us"].as_f64(),
        Some(tr_tick),
        "{doc:#}"
    );
    let controller = doc["controller_tick_us"]
        .as_f64()
        .expect("controller_tick_us");
    assert!(
        (controller - (ls_tick - tr_tick)).abs() < 1e-9 * ls_tick,
        "{doc:#}"
    );
    let ratio = doc["ratio"].as_f64().expect("ratio");
    let expect =
        runs[1]["wall_s"].as_f64().unwrap_or(0.0) / runs[0]["wall_s"].as_f64().unwrap_or(1.0);
    assert!(
        (ratio - expect).abs() < 1e-9 * expect,
        "{ratio} vs {expect}"
    );
    let md = std::fs::read_to_string(out.path().join("whole.md")).expect("whole.md");
    assert!(md.contains("| 1 |") && md.contains("identical"), "{md}");
    assert!(md.contains("the controller accounts for"), "{md}");
    assert!(!out.path().join("runs").exists(), "run directories kept");
    let left = shm_files_of(pid);
    assert!(left.is_empty(), "files of the run left behind: {left:?}");
}

/// A bad enumerated value is a usage error (exit 2) that lists the valid
/// values; durations take units.
#[test]
fn bad_values_exit_2_with_the_valid_ones_and_durations_take_units() {
    let out = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .args(["bench", "--pin", "sprea"])
        .output()
        .expect("run orchestrator");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for v in ["none", "spread", "blocks", "one"] {
        assert!(err.contains(v), "{err}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .args(["bench", "--modes", "fast"])
        .output()
        .expect("run orchestrator");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .arg("up")
        .arg(&scenario)
        .args([
            "--in-process",
            "--quiet",
            "--no-figures",
            "--duration",
            "250ms",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .expect("run orchestrator");
    assert!(out.status.success(), "{out:?}");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    assert_eq!(summary["t_end"].as_f64(), Some(0.25), "{summary}");
    let out = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .arg("up")
        .arg(&scenario)
        .args(["--in-process", "--duration", "30x"])
        .output()
        .expect("run orchestrator");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
}

#[test]
fn the_zenoh_row_is_the_runtime_over_a_second_host_on_loopback() {
    let out = tempfile::tempdir().expect("temp dir");
    let (r, pid) = the_one_result(
        &[
            "bench",
            "--agents",
            "2",
            "--ticks",
            "300",
            "--modes",
            "lockstep",
            "--transports",
            "zenoh",
            "--quiet",
        ],
        out.path(),
    );
    assert_eq!(r["transport"], "zenoh");
    assert_eq!(r["status"], "ok", "{r:#}");
    assert_eq!(r["ticks"].as_u64(), Some(300), "every tick done: {r:#}");
    pcts_ok(&r["round_trip_us"], "zenoh round_trip_us");
    // Both agents on the second host: their estimates stay on its shared memory.
    pcts_ok(&r["link_us"], "zenoh link_us");
    let md = std::fs::read_to_string(out.path().join("bench.md")).expect("bench.md");
    assert!(md.contains("| zenoh | lockstep | 2 |"), "{md}");
    let left = shm_files_of(pid);
    assert!(left.is_empty(), "files of the run left behind: {left:?}");
}

/// The floor row in realtime: every tick of 3 agents at 1 kHz is released
/// on the wall clock and done by every agent (a 0.3 s run: the ticks are
/// counted, not timed), nothing is left behind.
#[test]
fn the_floor_row_runs_the_realtime_schedule_with_nothing_sent() {
    let out = tempfile::tempdir().expect("temp dir");
    let (r, pid) = the_one_result(
        &[
            "bench",
            "--agents",
            "3",
            "--ticks",
            "300",
            "--realtime-ticks",
            "300",
            "--modes",
            "realtime",
            "--transports",
            "floor",
            "--quiet",
        ],
        out.path(),
    );
    assert_eq!(
        (&r["transport"], &r["mode"]),
        (&json!("floor"), &json!("realtime"))
    );
    assert_eq!(r["status"], "ok", "{r:#}");
    let ticks = r["ticks"].as_u64().expect("ticks");
    let missed = r["missed_deadlines"].as_u64().expect("missed_deadlines");
    let timed = r["round_trip_us"]["count"].as_u64().expect("round trips");
    // A tick is either timed (every agent done before the next deadline) or missed.
    assert_eq!(timed + missed, ticks, "{r:#}");
    assert!(timed > 0, "{r:#}");
    // At 1 kHz the whole loop takes about 0.3 s of wall time.
    let loop_s = r["loop_wall_s"].as_f64().expect("loop_wall_s");
    assert!((0.25..30.0).contains(&loop_s), "loop {loop_s} s");
    let left = shm_files_of(pid);
    assert!(left.is_empty(), "files of the run left behind: {left:?}");
}
