//! The command line itself: help texts, usage errors, completions,
//! `check --print` and scenario diagnostics. Nothing here runs a
//! simulation, so it is quick.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn orchestrator(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .args(args)
        .env("NO_COLOR", "1")
        .output()
        .expect("run orchestrator")
}

/// [`orchestrator`], killed (with its run) if it has not ended within
/// `limit`: a command that should be refused at once must not hang a test.
fn orchestrator_within(args: &[&str], limit: std::time::Duration) -> Output {
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_orchestrator"))
        .args(args)
        .env("NO_COLOR", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run orchestrator");
    let t = std::time::Instant::now();
    while child.try_wait().expect("try_wait").is_none() {
        if t.elapsed() > limit {
            // Its children follow it (PR_SET_PDEATHSIG).
            let _ = child.kill();
            let out = child.wait_with_output().expect("wait");
            panic!("orchestrator {args:?} still running after {limit:?}: {out:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.wait_with_output().expect("wait")
}

fn paper() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn help_shows_examples_and_exit_codes() {
    for args in [
        &["--help"][..],
        &["up", "--help"],
        &["check", "--help"],
        &["bench", "--help"],
    ] {
        let out = orchestrator(args);
        assert!(out.status.success(), "{args:?}: {out:?}");
        let help = text(&out.stdout);
        assert!(help.contains("Examples:"), "{args:?}: {help}");
        for code in ["0 ", "1 ", "2 ", "3 ", "4 ", "130 "] {
            assert!(
                help.contains(&format!("  {code}")),
                "{args:?} lacks exit {code}: {help}"
            );
        }
        assert!(help.contains("diverged"), "{help}");
    }
    let help = text(&orchestrator(&["up", "--help"]).stdout);
    for v in [
        "free",
        "spread",
        "blocks",
        "one",
        "lockstep",
        "realtime",
        "followers[2]",
    ] {
        assert!(help.contains(v), "up --help lacks {v}: {help}");
    }
    let help = text(&orchestrator(&["stall", "--help"]).stdout);
    assert!(
        help.contains("200ms") && help.contains("Follower 1..N"),
        "{help}"
    );
}

#[test]
fn bad_values_are_usage_errors_that_list_the_valid_ones() {
    let p = paper();
    let p = p.to_str().expect("UTF-8 path");
    let out = orchestrator(&["up", p, "--pin", "sprea"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = text(&out.stderr);
    for v in ["free", "spread", "blocks", "one"] {
        assert!(err.contains(v), "{err}");
    }
    let out = orchestrator(&["up", p, "--mode", "fast"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(text(&out.stderr).contains("lockstep"), "{out:?}");
    for args in [
        &["stall", "/nonexistent", "2", "soon"][..],
        &["stall", "/nonexistent", "0", "1s"],
        &["delay", "/nonexistent", "1", "everyone", "30ms"],
        &["drop", "/nonexistent", "1", "2", "1.5"],
        &["partition", "/nonexistent", "1", "2", "--for", "later"],
        &["completions", "tcsh"],
    ] {
        let out = orchestrator(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
    }
}

#[test]
fn completions_generate_for_bash_zsh_and_fish() {
    for shell in ["bash", "zsh", "fish"] {
        let out = orchestrator(&["completions", shell]);
        assert!(out.status.success(), "{shell}: {out:?}");
        let script = text(&out.stdout);
        assert!(script.contains("orchestrator"), "{shell}: {script}");
        assert!(script.contains("--in-process"), "{shell}: {script}");
    }
}

#[test]
fn check_print_is_the_resolved_scenario() {
    let p = paper();
    let out = orchestrator(&[
        "check",
        p.to_str().expect("UTF-8 path"),
        "--print",
        "--set",
        "followers[4].mass=2.5",
    ]);
    assert!(out.status.success(), "{out:?}");
    let printed: scenario::Scenario =
        toml::from_str(&text(&out.stdout)).expect("check --print is a TOML scenario");
    let set = ["followers[4].mass=2.5".parse().expect("override")];
    let resolved = scenario::load_with(&p, &set).expect("paper.toml");
    assert_eq!(printed, resolved);
    // 1-based: followers[4] is follower 4, the last one.
    assert_eq!(printed.followers[3].mass, 2.5);
    assert_eq!(printed.followers[0].mass, 1.0);
}

#[test]
fn a_file_with_two_errors_prints_both_with_carets() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bad = dir.path().join("bad.toml");
    let text_in = std::fs::read_to_string(paper())
        .expect("paper.toml")
        .replacen("[safety]", "[safty]", 1)
        .replacen("dt = 0.001", "dt = \"fast\"", 1);
    std::fs::write(&bad, text_in).expect("write");
    let out = orchestrator(&["check", bad.to_str().expect("UTF-8 path")]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = text(&out.stderr);
    assert!(err.contains("scenario.dt: invalid type"), "{err}");
    assert!(err.contains("unknown field `safty`"), "{err}");
    assert!(err.contains("| [safty]"), "{err}");
    assert!(err.contains("|  ^^^^^"), "{err}");
    assert!(err.contains("help: did you mean `safety`?"), "{err}");
    assert!(err.contains("bad.toml: 2 errors"), "{err}");
}

#[test]
fn set_errors_name_the_override() {
    let p = paper();
    let p = p.to_str().expect("UTF-8 path");
    let out = orchestrator(&["check", p, "--set", "followers[1].mass=abc"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = text(&out.stderr);
    assert!(err.contains("in --set followers[1].mass=abc:"), "{err}");
    assert!(!err.contains(":1:1:"), "{err}");
    let out = orchestrator(&["check", p, "--set", "followers[0].mass=1"]);
    assert!(text(&out.stderr).contains("numbered from 1"), "{out:?}");
    let out = orchestrator(&["check", p, "--set", "followers[5].mass=1"]);
    assert!(text(&out.stderr).contains("no follower 5"), "{out:?}");
}

/// `--duration` is the override `scenario.duration`: the file's rules
/// check it (before, only "positive" was: `--duration 1e308` started a run
/// of 2^64 ticks), and its errors name the flag. A refused duration
/// starts nothing (no run directory).
#[test]
fn duration_is_checked_by_the_rules_of_the_file() {
    let p = paper();
    let p = p.to_str().expect("UTF-8 path");
    let d = std::env::temp_dir().join(format!("safeswarm-cli-duration-{}", std::process::id()));
    for (value, says) in [
        ("1e308", "must be at most 1e6 s"),
        ("0.0001", "must be at least one tick"),
    ] {
        let out_dir = d.join(value);
        let o = out_dir.to_str().expect("UTF-8 path");
        let out = orchestrator_within(
            &["up", p, "--duration", value, "--out", o, "-q"],
            std::time::Duration::from_secs(20),
        );
        assert_eq!(out.status.code(), Some(1), "{out:?}");
        let err = text(&out.stderr);
        assert!(
            err.contains("in --duration ") && err.contains(says),
            "{err}"
        );
        assert!(!out_dir.exists(), "{} was made", out_dir.display());
    }
    let _ = std::fs::remove_dir_all(&d);
}
