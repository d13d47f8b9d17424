//! Issue 15, items 12–14, against real processes: run directories are a
//! run's own (two `up` with one `--out`: one runs, the other is refused;
//! nothing overwritten, no write through a link), live control tells the
//! truth (a refused request is an error with the plant's reason, a kill's
//! detection is measured from its SIGKILL), and the control socket has
//! limits (connections served at once, line length, durations).
//!
//! Every run is bounded in time and cleaned up on failure (`common::Orch`).

mod common;

use std::ffi::OsStr;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use common::*;
use serde_json::Value;

const RUN_TIMEOUT: Duration = Duration::from_secs(90);

fn tmp() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("safeswarm-limits-")
        .tempdir()
        .expect("temp dir")
}

/// `orchestrator ARGS...` to its end (live commands answer within ~10 s).
fn orch(args: &[&OsStr]) -> Output {
    Command::new(orchestrator_bin())
        .args(args)
        .output()
        .expect("running orchestrator")
}

/// A live command against `run`: (exit code, stdout, stderr).
fn live(cmd: &str, run: &Path, rest: &[&str]) -> (Option<i32>, String, String) {
    let mut args: Vec<&OsStr> = vec![OsStr::new(cmd), run.as_os_str()];
    args.extend(rest.iter().map(OsStr::new));
    let o = orch(&args);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `status RUN --json`, if the run answers.
fn status(run: &Path) -> Option<Value> {
    let (code, out, _) = live("status", run, &["--json"]);
    (code == Some(0))
        .then(|| serde_json::from_str(&out).ok())
        .flatten()
}

/// Wait (bounded) until the run's status satisfies `cond`.
fn wait_status(o: &Orch, what: &str, mut cond: impl FnMut(&Value) -> bool) {
    let ok = wait_until(Duration::from_secs(20), || {
        status(&o.out).is_some_and(|s| cond(&s))
    });
    assert!(ok, "{what}: never seen; output:\n{}", o.output());
}

/// Run to its end: exit 0, nothing left; the summary.
fn finish(o: &mut Orch) -> Value {
    let st = o.wait(RUN_TIMEOUT);
    assert!(
        st.success(),
        "orchestrator failed ({st}):\n{}",
        o.failure_report()
    );
    let s = o.summary();
    let (plant, mut all) = pids(&s);
    all.push(plant);
    if let Some(r) = s["restarts"].as_array() {
        all.extend(r.iter().filter_map(|x| x["pid"].as_u64()).map(|p| p as u32));
    }
    o.assert_clean(&all);
    s
}

fn up_out(scenario: &Path, out: &Path, log: &Path, extra: &[&str]) -> Orch {
    let mut args: Vec<&OsStr> = vec![OsStr::new("--out"), out.as_os_str()];
    args.extend(extra.iter().map(OsStr::new));
    Orch::up_args(scenario, &args, None, out, log)
}

#[test]
fn two_runs_never_share_a_directory_and_nothing_is_overwritten() {
    let _g = serial();
    let d = tmp();
    let paper = paper();
    let short = ["--duration", "1", "--no-mcap"];
    // Two `up` with one --out at once: one runs, the other is refused.
    let out = d.path().join("shared");
    let mut a = up_out(&paper, &out, &d.path().join("a.log"), &short);
    let mut b = up_out(&paper, &out, &d.path().join("b.log"), &short);
    let (sa, sb) = (a.wait(RUN_TIMEOUT), b.wait(RUN_TIMEOUT));
    let codes = [sa.code(), sb.code()];
    assert!(
        codes.contains(&Some(0)) && codes.contains(&Some(2)),
        "{codes:?}\na:\n{}\nb:\n{}",
        a.output(),
        b.output()
    );
    let (winner, loser) = if sa.code() == Some(0) {
        (&mut a, &mut b)
    } else {
        (&mut b, &mut a)
    };
    assert!(
        loser.output().contains("belongs to another run"),
        "{}",
        loser.output()
    );
    let s = finish(winner);
    assert_eq!(s["ticks"]["count"], 1000, "the winner's run is whole");

    // A third, after the run: the directory is still that run's.
    let log = d.path().join("c.log");
    let mut c = up_out(&paper, &out, &log, &short);
    assert_eq!(c.wait(RUN_TIMEOUT).code(), Some(2), "{}", c.output());
    assert!(
        c.output().contains("belongs to another run"),
        "{}",
        c.output()
    );

    // A directory with anything in it is refused, its files untouched; a
    // dangling link in it or as --out is refused, never followed.
    let full = d.path().join("full");
    std::fs::create_dir(&full).expect("mkdir");
    std::fs::write(full.join("summary.json"), "mine").expect("write");
    let nowhere = d.path().join("nowhere");
    let linked = d.path().join("linked");
    std::fs::create_dir(&linked).expect("mkdir");
    std::os::unix::fs::symlink(&nowhere, linked.join("trajectory.csv")).expect("symlink");
    let link = d.path().join("link");
    std::os::unix::fs::symlink(&nowhere, &link).expect("symlink");
    for (dir, says) in [
        (&full, "is not empty (summary.json is there)"),
        (&linked, "is not empty (trajectory.csv is there)"),
        (&link, "is a symbolic link"),
    ] {
        let log = dir.with_extension("log");
        let mut o = up_out(&paper, dir, &log, &short);
        assert_eq!(o.wait(RUN_TIMEOUT).code(), Some(2), "{}", o.output());
        assert!(o.output().contains(says), "{}", o.output());
    }
    assert_eq!(
        std::fs::read_to_string(full.join("summary.json")).expect("kept"),
        "mine"
    );
    assert!(!nowhere.exists(), "nothing was written through a link");

    // Two `up` without --out at once (most often in one second): two
    // directories, each with its own whole run.
    let cwd = d.path().join("cwd");
    std::fs::create_dir(&cwd).expect("mkdir");
    let args: Vec<&OsStr> = short.iter().map(OsStr::new).collect();
    let runs = cwd.join("runs");
    let mut x = Orch::up_args(&paper, &args, Some(&cwd), &runs, &d.path().join("x.log"));
    let mut y = Orch::up_args(&paper, &args, Some(&cwd), &runs, &d.path().join("y.log"));
    for o in [&mut x, &mut y] {
        let st = o.wait(RUN_TIMEOUT);
        assert!(st.success(), "{st}:\n{}", o.output());
        o.assert_clean(&[]);
    }
    let dirs: Vec<_> = std::fs::read_dir(&runs)
        .expect("runs/")
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path())
        .collect();
    assert_eq!(dirs.len(), 2, "{dirs:?}");
    for dir in &dirs {
        let s: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"),
        )
        .expect("JSON");
        assert_eq!(s["ticks"]["count"], 1000, "{}", dir.display());
    }
}

#[test]
fn live_control_tells_what_the_plant_did() {
    let _g = serial();
    let d = tmp();
    let mut o = up_out(
        &paper(),
        &d.path().join("truth"),
        &d.path().join("truth.log"),
        &["--mode", "realtime", "--duration", "9", "--no-mcap"],
    );
    o.expect_children(4);
    let run = o.out.clone();
    wait_status(&o, "tick 300", |s| s["tick"].as_u64() > Some(300));

    // Applied: the answer says from which tick.
    let (code, out, err) = live("stall", &run, &["4", "3s"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(
        out.contains("stall of follower 4 for 3000 ticks: from tick"),
        "{out}"
    );

    // Killed during its stall while the plant cannot look (SIGSTOP): the
    // loss is measured from the SIGKILL, so at least the time it was stopped.
    let plant = o.note_children().into_iter().find(|&p| comm(p) == "plant");
    let plant = plant.expect("the plant") as libc::pid_t;
    // SAFETY: the plant process of this test's run.
    unsafe { libc::kill(plant, libc::SIGSTOP) };
    let (code, out, err) = live("kill", &run, &["4"]);
    std::thread::sleep(Duration::from_millis(600));
    // SAFETY: as above.
    unsafe { libc::kill(plant, libc::SIGCONT) };
    assert_eq!(code, Some(0), "{out}{err}");
    wait_status(&o, "follower 4 dead", |s| s["agents"][3]["state"] == "dead");

    // Refused by the plant: an error with its reason, exit 1.
    let (code, out, err) = live("stall", &run, &["4", "1s"]);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(
        err.contains("refused by the plant: follower 4 is dead"),
        "{err}"
    );

    // The stalled and killed follower starts again.
    let (code, out, err) = live("restart", &run, &["4"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(
        out.contains("restart of follower 4: restart from tick"),
        "{out}"
    );
    let s = finish(&mut o);
    let kill = s["faults"]
        .as_array()
        .and_then(|f| f.iter().find(|x| x["kind"] == "kill"))
        .unwrap_or_else(|| panic!("no kill fault: {}", s["faults"]));
    assert_eq!(
        (&kill["source"], &kill["agents"][0]),
        (&"live".into(), &4.into())
    );
    let ms = kill["detection_ms"].as_f64().expect("detection_ms");
    assert!((600.0..20_000.0).contains(&ms), "detection {ms} ms: {kill}");
    assert!(
        s["restarts"]
            .as_array()
            .is_some_and(|r| r.iter().any(|x| x["agent"] == 4)),
        "{}",
        s["restarts"]
    );
    let events = s["events"].to_string();
    assert!(events.contains("follower 4: restarted"), "{events}");
}

/// Threads of process `pid` (`/proc/<pid>/status`).
fn threads(pid: u32) -> usize {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("Threads:"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or(0)
}

/// The first line the run writes to `s`, within 10 s.
fn reply(s: &UnixStream) -> String {
    s.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut line = String::new();
    let _ = BufReader::new(s).read_line(&mut line);
    line
}

#[test]
fn the_control_socket_has_limits() {
    let _g = serial();
    let d = tmp();
    let mut o = up_out(
        &paper(),
        &d.path().join("sock"),
        &d.path().join("sock.log"),
        &["--mode", "realtime", "--duration", "8", "--no-mcap"],
    );
    o.expect_children(4);
    let run = o.out.clone();
    wait_status(&o, "tick 200", |s| s["tick"].as_u64() > Some(200));
    let sock = run.join("control.sock");
    let before = threads(o.pid);

    // 50 idle clients: a few are served (a thread each), the rest refused.
    let idle: Vec<UnixStream> = (0..50)
        .map(|_| UnixStream::connect(&sock).expect("connect"))
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let during = threads(o.pid);
    let refusals: Vec<String> = idle
        .iter()
        .filter_map(|s| {
            s.set_nonblocking(true).ok()?;
            let mut line = String::new();
            BufReader::new(s).read_line(&mut line).ok()?;
            Some(line)
        })
        .filter(|l| l.contains("control connections are open already"))
        .collect();
    let limit: usize = refusals
        .first()
        .and_then(|l| l.split("refused: ").nth(1)?.split(' ').next()?.parse().ok())
        .unwrap_or_else(|| panic!("no refusal among 50 idle clients; threads {before} → {during}"));
    assert_eq!(refusals.len(), 50 - limit, "{refusals:?}");
    assert!(
        during <= before + limit,
        "threads {before} → {during} with 50 idle clients (limit {limit})"
    );
    drop(idle);

    // A 64 MiB line is not read whole: an error once it is too long.
    let mut long = None;
    assert!(
        wait_until(Duration::from_secs(10), || {
            let s = UnixStream::connect(&sock).expect("connect");
            s.set_write_timeout(Some(Duration::from_secs(2)))
                .expect("timeout");
            let writer = s.try_clone().expect("clone");
            let w = std::thread::spawn(move || {
                let mut writer = writer;
                let chunk = vec![b'x'; 1 << 20];
                for _ in 0..64 {
                    if writer.write_all(&chunk).is_err() {
                        break;
                    }
                }
            });
            let r = reply(&s);
            drop(s);
            let _ = w.join();
            let refused_for_length = r.contains("bytes; this one is longer");
            long = Some(r);
            refused_for_length
        }),
        "{long:?}"
    );

    // Durations beyond the longest run are refused with the limit, not cut.
    let (code, out, err) = live("delay", &run, &["1", "3", "2000000000ticks"]);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(err.contains("at most 1000000000 ticks"), "{err}");

    // The run answers as before.
    assert!(status(&run).is_some(), "no status after the limits");
    let s = finish(&mut o);
    assert!(
        s["faults"].as_array().is_some_and(Vec::is_empty),
        "nothing was applied: {}",
        s["faults"]
    );
}

/// The run ends with exit status 1 (a file not written), its output
/// saying `says`; its summary.
fn ends_with_output_error(o: &mut Orch, says: &str) -> Value {
    let st = o.wait(RUN_TIMEOUT);
    assert_eq!(st.code(), Some(1), "{}", o.output());
    assert!(o.output().contains(says), "{}", o.output());
    o.summary()
}

#[test]
fn a_file_that_cannot_be_written_is_named_and_the_summary_still_written() {
    let _g = serial();
    let d = tmp();
    let out = d.path().join("blocked");
    let mut o = up_out(
        &paper(),
        &out,
        &d.path().join("blocked.log"),
        // Realtime: the run lasts its 4 s of wall time, so the final
        // connections.json is written seconds after the first (a lockstep
        // run can end before this test has seen the first).
        &["--mode", "realtime", "--duration", "4", "--no-mcap"],
    );
    o.expect_children(4);
    // Once the first connections.json is in, its temporary file is taken:
    // the final one cannot be created (as on a full disk, one file fails).
    let first = out.join("connections.json");
    assert!(
        wait_until(Duration::from_secs(20), || first.is_file()),
        "no connections.json:\n{}",
        o.output()
    );
    std::fs::write(out.join(".connections.json.tmp"), "taken").expect("block it");
    let s = ends_with_output_error(&mut o, ".connections.json.tmp exists already");
    assert_eq!(s["ticks"]["count"], 4000, "{s}");
    assert!(
        s["output_errors"][0]
            .as_str()
            .is_some_and(|e| e.contains("connections.json")),
        "{}",
        s["output_errors"]
    );
    let (plant, mut all) = pids(&s);
    all.push(plant);
    o.assert_clean(&all);
}

/// A `trajectory.csv` that can no longer grow (as on a full disk) stops at
/// its last whole row and not the run: every tick is run and in the
/// metrics, the summary is written and says from which tick the rows are
/// missing, and the run exits 1 (an output error), leaving nothing behind.
#[test]
fn a_full_disk_stops_the_trajectory_not_the_run() {
    let _g = serial();
    let d = tmp();
    let out = d.path().join("full");
    // 100 s of the paper is ~7.6 MB of rows; 4 MiB is reached half way.
    let limit = 4 << 20;
    let mut o = Orch::up_with(
        &paper(),
        &out,
        &["--duration", "100", "--no-mcap", "--mode", "lockstep"],
        Some(ProcessSetting::FileSizeLimit(limit)),
    );
    o.expect_children(4);
    let s = ends_with_output_error(&mut o, "trajectory.csv: File too large");
    assert_eq!(s["ticks"]["count"], 100_000, "every tick was run: {s}");
    assert_eq!(s["ending"], "completed", "{s}");
    let from = s["trajectory_stopped"]["from_tick"]
        .as_u64()
        .unwrap_or_else(|| panic!("no trajectory_stopped: {}", s["trajectory_stopped"]));
    assert!(from > 10_000 && from < 90_000, "stopped at tick {from}");
    assert!(
        s["output_errors"][0]
            .as_str()
            .is_some_and(|e| e.contains(&format!("rows before tick {from}"))),
        "{}",
        s["output_errors"]
    );
    assert!(
        s["safety"]["min_h"].as_f64().is_some_and(|h| h > 0.0),
        "{s}"
    );
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    assert!(csv.len() as u64 <= limit);
    assert!(csv.ends_with('\n'), "cut back to whole rows");
    let rows = csv.lines().count() as u64 - 1;
    assert_eq!(
        Some(rows),
        s["rows_written"].as_u64(),
        "rows_written counts the file's rows"
    );
    assert_eq!(
        rows,
        from / 10 * 4,
        "every row before tick {from}, none after"
    );
    let hidden: Vec<_> = std::fs::read_dir(&out)
        .expect("run dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "left behind: {hidden:?}");
    let (plant, mut all) = pids(&s);
    all.push(plant);
    o.assert_clean(&all);
}

/// Busy processes beside a run (as a build would be): `sh` loops, three a
/// CPU, killed and reaped on drop.
struct Busy(Vec<std::process::Child>);

impl Busy {
    fn start() -> Busy {
        let n = 3 * std::thread::available_parallelism().map_or(2, |n| n.get());
        Busy(
            (0..n)
                .map(|_| {
                    Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .spawn()
                        .expect("starting a busy loop")
                })
                .collect(),
        )
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A run on a machine with other work ends when its loop does: the
/// plant's end (`run.mcap` finished by its writer thread, which ran below
/// every tick) is not left to the CPU time the other work leaves. Before,
/// that thread ran at SCHED_IDLE and a 1 s loop ended 38–50 s later.
#[test]
fn a_busy_machine_does_not_hold_the_end_of_a_run() {
    let _g = serial();
    let d = tmp();
    let busy = Busy::start();
    let mut o = up_out(
        &paper(),
        &d.path().join("busy"),
        &d.path().join("busy.log"),
        &["--mode", "lockstep", "--duration", "30"],
    );
    let s = finish(&mut o);
    drop(busy);
    assert_eq!(s["ticks"]["count"], 30_000, "{s}");
    assert!(
        s["output_errors"].as_array().is_some_and(Vec::is_empty),
        "{}",
        s["output_errors"]
    );
    let wall = s["wall_s"].as_f64().expect("wall_s");
    let ends = wall
        - s["loop_wall_s"].as_f64().expect("loop_wall_s")
        - s["setup_ms"].as_f64().expect("setup_ms") / 1000.0;
    assert!(
        ends < 10.0,
        "the run ended {ends:.1} s after its loop (wall {wall:.1} s)"
    );
    assert!(
        o.out.join("run.mcap").is_file(),
        "no run.mcap in {}",
        o.out.display()
    );
}
