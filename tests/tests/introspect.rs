//! `orchestrator list|echo|hz|logs` against a real realtime run: the run is
//! listed while it goes and not after, observers read its topics, its logs
//! are printed, and it still ends cleanly.

mod common;

use std::fs::File;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::*;
use serde_json::Value;

/// `orchestrator <args>` started in `cwd`, its stderr into `err`.
fn start(cwd: &Path, args: &[&str], stdout: Stdio, err: &Path) -> Child {
    Command::new(orchestrator_bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(Stdio::from(File::create(err).expect("stderr")))
        .spawn()
        .expect("starting orchestrator")
}

/// Wait for `child` (`orchestrator <args>`); killed after `timeout`, and
/// the test fails with its stderr (`err`).
fn wait_within(child: &mut Child, args: &[&str], timeout: Duration, err: &Path) -> ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            return s;
        }
        if t.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "orchestrator {args:?} did not finish within {timeout:?}; stderr:\n{}",
                std::fs::read_to_string(err).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Run `orchestrator <args>` in `cwd`, killed after `timeout`; (status,
/// stdout, stderr).
fn orch(cwd: &Path, args: &[&str], timeout: Duration) -> (ExitStatus, String, String) {
    let out = tempfile::NamedTempFile::new().expect("stdout file");
    let err = tempfile::NamedTempFile::new().expect("stderr file");
    let stdout = Stdio::from(File::create(out.path()).expect("stdout"));
    let mut child = start(cwd, args, stdout, err.path());
    let status = wait_within(&mut child, args, timeout, err.path());
    let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    (status, read(out.path()), read(err.path()))
}

/// Run `orchestrator <args>` in `cwd` into a pipe that is closed after its
/// first line (as `| head -1` does), killed after `timeout`; (status,
/// that line, stderr).
fn first_line_then_close(
    cwd: &Path,
    args: &[&str],
    timeout: Duration,
) -> (ExitStatus, String, String) {
    use std::io::BufRead;
    let err = tempfile::NamedTempFile::new().expect("stderr file");
    let mut child = start(cwd, args, Stdio::piped(), err.path());
    let mut line = String::new();
    if let Some(out) = child.stdout.take() {
        let _ = std::io::BufReader::new(out).read_line(&mut line);
    }
    let status = wait_within(&mut child, args, timeout, err.path());
    let err = std::fs::read_to_string(err.path()).unwrap_or_default();
    (status, line, err)
}

/// The runs `list --json` shows.
fn listed(cwd: &Path) -> Vec<Value> {
    let (st, out, err) = orch(cwd, &["list", "--json"], Duration::from_secs(10));
    assert!(st.success(), "list failed: {err}");
    out.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

#[test]
fn a_running_run_is_listed_observed_and_logged() {
    let _g = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let cwd = tmp.path();
    let mut o = Orch::up_in(cwd, &paper(), &["--mode", "realtime", "--duration", "8"]);
    o.expect_children(4);

    // `list` shows it, with its default directory (runs/latest).
    let mut run = None;
    wait_until(Duration::from_secs(10), || {
        let dir = std::fs::canonicalize(cwd.join("runs/latest")).ok();
        run = listed(cwd)
            .into_iter()
            .find(|r| dir.is_some() && r["out_dir"].as_str().map(Path::new) == dir.as_deref());
        run.is_some()
    });
    let run = run.unwrap_or_else(|| panic!("the run is not listed:\n{}", o.output()));
    assert_eq!(run["mode"], "realtime");
    assert_eq!(run["agents"], 4);
    let id = run["run_id"].as_str().expect("run id").to_string();
    let dir = run["out_dir"].as_str().expect("out dir").to_string();

    // echo: three worlds as JSON objects, ticks ascending.
    let (st, out, err) = orch(
        cwd,
        &["echo", "latest", "world", "--json", "--count", "3"],
        Duration::from_secs(20),
    );
    assert!(st.success(), "echo failed: {err}");
    let worlds: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(worlds.len(), 3, "{out}");
    assert!(worlds
        .windows(2)
        .all(|w| w[0]["tick"].as_u64() < w[1]["tick"].as_u64()));
    assert_eq!(worlds[0]["followers"].as_array().map(Vec::len), Some(4));
    // Written when tick 0 started, not only at the end.
    let wiring = std::fs::read_to_string(Path::new(&dir).join("connections.json"))
        .expect("connections.json while the run goes");
    let wiring: Value = serde_json::from_str(&wiring).expect("connections.json is JSON");
    assert_eq!(wiring["connections"].as_array().map(Vec::len), Some(4));

    // Follower 2's estimates, by run id (followers 1-based).
    let (st, out, err) = orch(
        cwd,
        &["echo", &id, "estimate/2", "--json", "--count", "2"],
        Duration::from_secs(20),
    );
    assert!(st.success(), "echo estimate failed: {err}");
    let est: Value = serde_json::from_str(out.lines().next().unwrap_or_default())
        .unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(est["agent"], 2, "{est}");
    assert_eq!(est["chi"].as_array().map(Vec::len), Some(3));

    // hz over the run directory: a positive rate.
    let (st, out, err) = orch(
        cwd,
        &["hz", &dir, "world", "--window", "0.5", "--count", "1"],
        Duration::from_secs(20),
    );
    assert!(st.success(), "hz failed: {err}");
    let hz: f64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {out:?}"));
    assert!(hz > 0.0, "{out}");
    // Into a pipe that closes (`| head -1`): the first line, then a quiet end.
    for (args, starts) in [
        (&["hz", &dir, "world", "--window", "0.2"][..], "world: "),
        (&["echo", &dir, "world"][..], "tick "),
    ] {
        let (st, line, err) = first_line_then_close(cwd, args, Duration::from_secs(20));
        assert!(line.starts_with(starts), "{args:?}: first line {line:?}");
        assert!(
            st.success() && err.is_empty(),
            "{args:?} after the pipe closed: {st}, stderr:\n{err}"
        );
    }

    // logs: the plant's and follower 2's (agent-1.log).
    let (st, out, err) = orch(cwd, &["logs", "latest", "plant"], Duration::from_secs(10));
    assert!(st.success() && out.contains("started"), "{out}{err}");
    let (st, out, err) = orch(cwd, &["logs", &id, "2"], Duration::from_secs(10));
    assert!(st.success() && out.contains("[agent-1 "), "{out}{err}");
    // A topic of a follower the run does not have is refused.
    let (st, _, err) = orch(cwd, &["echo", &id, "estimate/5"], Duration::from_secs(10));
    assert!(!st.success() && err.contains("1..=4"), "{err}");

    // logs -f follows until the run ends; then the run is gone from the list.
    let (st, out, err) = orch(cwd, &["logs", "-f", &id, "plant"], Duration::from_secs(30));
    assert!(st.success() && out.contains("started"), "{out}{err}");
    let status = o.wait(Duration::from_secs(20));
    assert!(status.success(), "the run failed:\n{}", o.output());
    assert!(
        listed(cwd).iter().all(|r| r["run_id"] != id.as_str()),
        "an ended run is still listed"
    );
    let s = o.summary();
    assert_eq!(s["ticks"]["count"], 8000, "{s}");
    assert!(
        Path::new(&dir).join("connections.json").is_file(),
        "no connections.json"
    );
    let (plant, agents) = pids(&s);
    let mut all = agents;
    all.push(plant);
    o.assert_clean(&all);
}
