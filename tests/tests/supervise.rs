//! Supervision that never blocks and never loses data (issue 15): a
//! SIGKILLed plant leaves whole lines in `trajectory.csv` and a summary of
//! what the orchestrator knew; a SIGSTOPped orchestrator does not hold the
//! realtime plant up.

mod common;

use std::time::Duration;

use common::{
    children_of, comm, edited_scenario, exit_code, paper, pids, repo, serial, stopped, wait_until,
    Orch, ProcessSetting,
};

fn tmp() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("ss-supervise-")
        .tempdir()
        .expect("tempdir")
}

/// The plant of a running orchestrator.
fn plant_of(o: &mut Orch) -> u32 {
    o.note_children();
    children_of(o.pid)
        .into_iter()
        .find(|&k| comm(k) == "plant")
        .unwrap_or_else(|| panic!("no plant:\n{}", o.output()))
}

/// Data rows of a trajectory.csv: (tick, t) of each, checking that every
/// line is whole (18 fields, the file ends with a newline).
fn whole_rows(bytes: &[u8]) -> Vec<(u64, f64)> {
    let text = std::str::from_utf8(bytes).expect("trajectory.csv is UTF-8");
    assert!(
        text.ends_with('\n'),
        "the file ends in a half line: {:?}",
        &text[text.len().saturating_sub(200)..]
    );
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    assert!(header.starts_with("tick,t,agent,"), "header {header:?}");
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 18, "not a whole row: {l:?}");
            for x in &f[3..17] {
                x.parse::<f64>()
                    .unwrap_or_else(|e| panic!("{x:?} in {l:?}: {e}"));
            }
            (f[0].parse().expect("tick"), f[1].parse().expect("t"))
        })
        .collect()
}

/// Sends SIGCONT to a process on drop: a test never leaves it stopped.
struct Resume(u32);

impl Drop for Resume {
    fn drop(&mut self) {
        // SAFETY: kill(2) with plain integers, on the test's own child.
        unsafe {
            libc::kill(self.0 as libc::pid_t, libc::SIGCONT);
        }
    }
}

/// Rows of the run's trajectory.csv so far (0 while only the header is there).
fn rows_so_far(o: &Orch) -> usize {
    std::fs::read(o.out.join("trajectory.csv"))
        .map(|b| b.iter().filter(|&&c| c == b'\n').count().saturating_sub(1))
        .unwrap_or(0)
}

/// SIGKILL of the plant ~2 s into a realtime run (follower 2 killed by the
/// scenario at 0.5 s): `trajectory.csv` holds whole rows up to about a
/// second before the kill (it is flushed at least once a second, in whole
/// lines; a row the kill tore is cut off once the plant is reaped), and
/// `summary.json` says the plant died, with the ticks that were
/// done and the fault it had reported; the exit status says the plant
/// failed.
#[test]
fn a_killed_plant_leaves_whole_rows_and_a_summary_of_what_was_known() {
    let _g = serial();
    let d = tmp();
    let sc = edited_scenario(
        &repo().join("scenarios/kill-restart.toml"),
        d.path(),
        "early-kill.toml",
        "at = 60.0",
        "at = 0.5",
    );
    let mut o = Orch::up(
        &sc,
        &d.path().join("run"),
        &["--mode", "realtime", "--duration", "60s", "--no-mcap"],
    );
    o.expect_children(4);
    let plant = plant_of(&mut o);
    // The first rows reach the file within about a second of tick 0.
    assert!(
        wait_until(Duration::from_secs(20), || rows_so_far(&o) > 0),
        "no row in trajectory.csv:\n{}",
        o.output()
    );
    std::thread::sleep(Duration::from_secs(2));
    // A SIGKILL can cut a write short in the middle of a row: stop the
    // plant (its writes done), tear the file's end as such a kill does,
    // then kill it.
    let _resume = Resume(plant);
    // SAFETY: kill(2) on the plant this test's orchestrator started.
    unsafe {
        libc::kill(plant as libc::pid_t, libc::SIGSTOP);
    }
    assert!(
        wait_until(Duration::from_secs(10), || stopped(plant)),
        "the plant did not stop"
    );
    let torn = "2121,2.121000,1,38.2";
    std::fs::OpenOptions::new()
        .append(true)
        .open(o.out.join("trajectory.csv"))
        .and_then(|mut f| std::io::Write::write_all(&mut f, torn.as_bytes()))
        .expect("tearing the last row");
    // SAFETY: as above.
    unsafe {
        libc::kill(plant as libc::pid_t, libc::SIGKILL);
    }
    let st = o.wait(Duration::from_secs(30));
    assert_eq!(exit_code(&st), Some(3), "exit status {st}:\n{}", o.output());
    assert!(
        o.output()
            .contains(&format!("torn last row ({} bytes) was cut off", torn.len())),
        "{}",
        o.output()
    );

    let rows = whole_rows(&o.trajectory());
    let (first, last) = (rows[0], rows[rows.len() - 1]);
    assert_eq!(first.0, 0, "rows from tick 0");
    assert!(
        last.1 >= 0.9,
        "rows up to t = {} s only: a flush a second should cover more of the 2 s run",
        last.1
    );
    let s = o.summary();
    assert_eq!(s["ending"], "plant-died", "{s}");
    assert_eq!(s["complete"], false);
    assert!(
        s["failure"].as_str().is_some_and(|f| f.contains("SIGKILL")),
        "failure {}",
        s["failure"]
    );
    let ticks = s["ticks"]["count"].as_u64().expect("ticks.count");
    assert!(
        ticks > last.0,
        "ticks.count {ticks}, last row at tick {}",
        last.0
    );
    let kill = &s["faults"][0];
    assert_eq!(kill["kind"], "kill", "{s}");
    assert_eq!(kill["agents"], serde_json::json!([2]), "{s}");
    assert_eq!(kill["start_tick"], 500, "{s}");
    assert!(kill["detected_tick"].is_u64(), "the kill was seen: {kill}");
    // The plant's metrics died with it: none are made up.
    assert!(s["metrics"].is_null() && s.get("safety").is_none(), "{s}");
    let mut ps = common::pids(&s).1;
    ps.push(plant);
    o.assert_clean(&ps);
}

/// An orchestrator stopped (SIGSTOP) for 30 s during a realtime run does
/// not hold the plant up: the plant's reports go to a pipe nobody reads
/// then, and it drops its progress reports instead of waiting. The build
/// before this one blocked once the pipe was full, ~20 s into the stop
/// (measured on this machine class, this test's timing: 12 896 overruns,
/// 10.2 s late; this build: 116 overruns, 5 ms; a quiet run has 8-330
/// overruns in 30 s, docs/performance.md).
#[test]
fn a_stopped_orchestrator_does_not_stall_the_realtime_plant() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(
        &paper(),
        &d.path().join("run"),
        &["--mode", "realtime", "--duration", "45s", "--no-mcap"],
    );
    o.expect_children(4);
    // Stopped early, so that a plant that blocks on the full pipe (~20 s
    // into the stop) would still have most of the run to catch up on.
    std::thread::sleep(Duration::from_secs(2));
    {
        let _resume = Resume(o.pid);
        o.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_secs(30));
    }
    let st = o.wait(Duration::from_secs(60));
    assert!(
        st.success(),
        "orchestrator failed ({st}):\n{}",
        o.failure_report()
    );
    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    let overruns = s["realtime"]["overruns"]
        .as_u64()
        .expect("realtime.overruns");
    let lateness_ms = s["realtime"]["max_lateness_us"]
        .as_f64()
        .unwrap_or(f64::NAN)
        / 1e3;
    // A plant that blocks on the full pipe is seconds late at once (10.2 s
    // in the build that did); a busy host makes many short overruns (a
    // loaded VM here: 17 000-19 000 of at most 74 ms, and 2 900 in 10 s
    // without any stop), so the largest lateness is what tells them apart.
    assert!(
        lateness_ms < 1000.0,
        "{overruns} plant overruns, the largest {lateness_ms:.0} ms late: the plant waited on the stopped orchestrator"
    );
    assert!(
        s["dropped_reports"].as_u64().is_some_and(|n| n > 0),
        "no progress report dropped while the orchestrator was stopped: {}",
        s["dropped_reports"]
    );
    let (plant, agents) = common::pids(&s);
    let mut ps = agents;
    ps.push(plant);
    o.assert_clean(&ps);
}

/// The terminal going away (an ssh connection that drops: the terminal's
/// ends closed, then SIGHUP) stops a realtime run in order, as Ctrl-C
/// does: exit status 130, `summary.json` written (`"interrupted"`), the
/// report that no terminal takes any more lost without a failure, nothing
/// left behind. Before, SIGHUP ended the orchestrator at once: no
/// summary, its control socket left in the run directory.
#[test]
fn a_hang_up_stops_the_run_in_order() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up_with(
        &paper(),
        &d.path().join("run"),
        &["--mode", "realtime", "--duration", "30s", "--no-mcap"],
        Some(ProcessSetting::Terminal),
    );
    o.expect_children(4);
    assert!(
        wait_until(Duration::from_secs(20), || rows_so_far(&o) > 0),
        "no row in trajectory.csv"
    );
    o.hang_up();
    let st = o.wait(Duration::from_secs(30));
    assert_eq!(exit_code(&st), Some(130), "exit status {st}");
    let s = o.summary();
    assert_eq!(s["ending"], "interrupted", "{s}");
    assert_eq!(s["complete"], false, "{s}");
    let ticks = s["ticks"]["count"].as_u64().expect("ticks.count");
    assert!(ticks > 0 && ticks < 30_000, "ticks {ticks}");
    assert!(
        !o.out.join("control.sock").exists(),
        "the control socket left in the run directory"
    );
    let (plant, mut all) = pids(&s);
    all.push(plant);
    o.assert_clean(&all);
}
