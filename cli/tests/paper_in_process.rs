//! Acceptance of the control core (issue 2), run through the real CLI in
//! `--in-process` mode: the paper's Section 5 experiment is safe, settles,
//! and is unsafe without the filter; the swap scenario needs follower–
//! follower avoidance. Each run is a child process with a time limit.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// Run `orchestrator up <scenario> --in-process` with extra args; return
/// the parsed summary.json. Kills the child if it exceeds `limit`.
fn run(scenario: &str, extra: &[&str], limit: Duration) -> (Value, tempfile::TempDir) {
    let out = tempfile::tempdir().expect("temp dir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .current_dir(repo())
        .args(["up", scenario, "--in-process", "--quiet", "--out"])
        .arg(out.path())
        .args(extra)
        .spawn()
        .expect("start orchestrator");
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{scenario} {extra:?}: still running after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{scenario} {extra:?}: exit {status}");
    let text = std::fs::read_to_string(out.path().join("summary.json")).expect("summary.json");
    (serde_json::from_str(&text).expect("summary is JSON"), out)
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number: {cur}"))
}

#[test]
fn paper_section5_is_safe_and_settles() {
    let (s, dir) = run("scenarios/paper.toml", &[], Duration::from_secs(240));
    assert_eq!(s["complete"], true);
    assert_eq!(s["ticks"]["count"], 300_000);
    let per = s["safety"]["min_h_per_agent_obstacle"]
        .as_array()
        .expect("per agent");
    assert_eq!(per.len(), 4);
    for (i, row) in per.iter().enumerate() {
        let row = row.as_array().expect("per obstacle");
        assert_eq!(row.len(), 6, "all six obstacles");
        for (j, h) in row.iter().enumerate() {
            let h = h.as_f64().expect("number");
            assert!(h > 0.0, "UAV {} hit obstacle {}: min h = {h}", i + 1, j + 1);
        }
    }
    assert_eq!(s["safety"]["violations"], 0);
    assert_eq!(s["qp"]["infeasible"], 0);
    for key in ["tracking", "observer", "disturbance_observer"] {
        let t = f(&s, &[key, "settle_time_s"]);
        assert!(t < 10.0, "{key} settles at {t} s");
    }
    // The avoidance episodes of the paper's Figs. 3-5: each obstacle's
    // closest approach falls in the window the paper reports.
    let windows = [
        (15.0, 35.0),
        (15.0, 35.0),
        (115.0, 137.0),
        (117.0, 134.0),
        (167.0, 182.0),
        (240.0, 268.0),
    ];
    let times = s["safety"]["min_h_time_s"].as_array().expect("times");
    for (j, (a, b)) in windows.iter().enumerate() {
        let t = times
            .iter()
            .zip(per)
            .map(|(t, h)| {
                (
                    h[j].as_f64().unwrap_or(f64::MAX),
                    t[j].as_f64().unwrap_or(-1.0),
                )
            })
            .fold((f64::MAX, -1.0), |acc, x| if x.0 < acc.0 { x } else { acc })
            .1;
        assert!(
            (*a..=*b).contains(&t),
            "obstacle {}: closest approach at {t} s, outside {a}..{b}",
            j + 1
        );
    }
    for fig in [
        "fig2_trajectories.png",
        "fig3_avoidance.png",
        "fig4_tracking_error.png",
        "fig5_barrier_h.png",
        "fig6_control_input.png",
    ] {
        let meta = std::fs::metadata(dir.path().join("figures").join(fig)).expect(fig);
        assert!(meta.len() > 10_000, "{fig} is suspiciously small");
    }
}

#[test]
fn paper_without_the_filter_hits_an_obstacle() {
    let (s, _dir) = run(
        "scenarios/paper.toml",
        &["--set", "safety.enabled=false", "--no-figures"],
        Duration::from_secs(240),
    );
    assert!(
        f(&s, &["safety", "min_h"]) < 0.0,
        "unfiltered run stayed safe"
    );
    assert!(s["safety"]["violations"].as_u64().expect("count") > 0);
    assert_eq!(
        s["qp"]["disabled"], 1_200_000,
        "filter off on every tick of every UAV"
    );
}

#[test]
fn swap_needs_follower_avoidance() {
    let radius = 1.5; // scenarios/swap.toml, safety.follower_radius
    let (on, _d1) = run(
        "scenarios/swap.toml",
        &["--no-figures"],
        Duration::from_secs(240),
    );
    let d_on = f(&on, &["safety", "min_inter_agent_distance"]);
    assert!(d_on >= radius, "with avoidance: {d_on} m < {radius} m");
    let (off, _d2) = run(
        "scenarios/swap.toml",
        &["--no-figures", "--set", "safety.follower_avoidance=false"],
        Duration::from_secs(240),
    );
    let d_off = f(&off, &["safety", "min_inter_agent_distance"]);
    assert!(
        d_off < radius,
        "without avoidance they stay {d_off} m apart"
    );
}

/// The shipped fault scenarios run to completion; no follower with a live
/// controller comes near an obstacle; the restarted follower of
/// kill-restart.toml is back in formation within the fixed-time bounds of
/// Theorem 1 (29) (ω = 1/2) plus the distributed observer's (17).
#[test]
fn shipped_fault_scenarios_degrade_gracefully() {
    let root = repo();
    let s = scenario::load(&root.join("scenarios/kill-restart.toml")).expect("kill-restart.toml");
    let bound = control::formation::fixed_time_bound(&s.control, 0.5).expect("(29)")
        + control::distributed_observer::fixed_time_bound(&s.observer, &s.graph, s.n_followers())
            .expect("(17)");
    for name in ["kill-restart", "link-delay", "link-drop"] {
        let (sum, _dir) = run(
            &format!("scenarios/{name}.toml"),
            &["--no-figures"],
            Duration::from_secs(240),
        );
        assert_eq!(sum["complete"], true, "{name}");
        assert!(
            f(&sum, &["safety", "min_h"]) > 0.0,
            "{name}: an obstacle was hit"
        );
        let faults = sum["faults"].as_array().expect("faults");
        assert_eq!(faults.len(), 1, "{name}: one scripted fault");
        let fault = &faults[0];
        assert!(f(fault, &["min_h_live"]) > 0.0, "{name}: {fault}");
        if name == "kill-restart" {
            assert_eq!(fault["kind"], "kill");
            assert_eq!(fault["agents"], serde_json::json!([2]));
            assert_eq!(fault["detection_ticks"], 0);
            let back = f(fault, &["affected_resettle_s"]);
            assert!(
                back < bound,
                "restarted follower needs {back} s, bound (29)+(17) = {bound} s"
            );
            let events: Vec<&str> = sum["events"]
                .as_array()
                .expect("events")
                .iter()
                .filter_map(|e| e.as_str())
                .collect();
            assert!(
                events
                    .iter()
                    .any(|e| e.contains("follower 4: no path to the leader")),
                "follower 4 must report being cut off: {events:?}"
            );
        }
    }
}
