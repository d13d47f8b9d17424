//! Nothing of a run is open to another user, whatever the umask: a real
//! `orchestrator up` started under `umask 000`, looked at from outside.
//!
//! Run with `cargo build --workspace && cargo test --workspace`. The test is
//! bounded in time and cleans up when it fails (see `common::Orch`). The
//! checks as another user (uid 65534, nobody) run only as root.

mod common;

use std::fs::Permissions;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use common::*;
use ipc_types::root::{base_dir, euid, LOCK_NAME};
use serde_json::Value;

const NOBODY: u32 = 65534;

fn mode_of(p: &Path) -> u32 {
    std::fs::symlink_metadata(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .mode()
        & 0o7777
}

/// Every path under `dir` (itself included).
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut v = vec![dir.to_path_buf()];
    if dir.is_dir() && !dir.is_symlink() {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                v.extend(walk(&e.path()));
            }
        }
    }
    v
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

/// `orchestrator <args>` as user nobody.
fn as_nobody(args: &[&str], run: &Path) -> Output {
    Command::new(orchestrator_bin())
        .args(args)
        .arg(run)
        .arg("2")
        .uid(NOBODY)
        .gid(NOBODY)
        .output()
        .expect("starting the orchestrator as nobody")
}

#[test]
fn under_umask_000_another_user_can_neither_reach_nor_command_a_run() {
    let _g = serial();
    let d = tempfile::Builder::new()
        .prefix("safeswarm-test-")
        .tempdir_in("/tmp")
        .expect("temp dir");
    // Let other users reach the run directory: only the socket stops them.
    std::fs::set_permissions(d.path(), Permissions::from_mode(0o755)).expect("chmod");
    let mut o = Orch::up_with(
        &paper(),
        &d.path().join("run"),
        &["--mode", "lockstep"],
        Some(ProcessSetting::Umask(0)),
    );
    o.expect_children(4);
    let run = o.out.clone();
    assert!(
        wait_until(Duration::from_secs(20), || status_json(&run).is_some()),
        "the run never answered status:\n{}",
        o.output()
    );
    assert_eq!(
        mode_of(&run),
        0o777,
        "the orchestrator runs under umask 000"
    );

    let base = base_dir();
    assert_eq!(mode_of(&base), 0o700, "{}", base.display());
    let files = run_files(o.pid);
    let roots: Vec<&PathBuf> = files.iter().filter(|p| p.starts_with(&base)).collect();
    assert_eq!(roots.len(), 1, "one iceoryx2 root: {files:?}");
    assert_eq!(mode_of(roots[0]), 0o700, "{}", roots[0].display());
    assert!(roots[0].join(LOCK_NAME).exists());
    assert!(
        files.len() > 1,
        "the run has shared memory in /dev/shm: {files:?}"
    );
    for p in files.iter().flat_map(|f| walk(f)) {
        let m = mode_of(&p);
        assert_eq!(
            m & 0o022,
            0,
            "{} is group/world writable ({m:04o})",
            p.display()
        );
        assert_eq!(
            std::fs::symlink_metadata(&p).expect("metadata").uid(),
            euid(),
            "{}",
            p.display()
        );
    }
    let sock = run.join("control.sock");
    assert_eq!(mode_of(&sock), 0o600, "control.sock");

    if euid() == 0 {
        // The socket's mode stops another user.
        let out = as_nobody(&["kill"], &run);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "nobody's kill succeeded: {err}");
        assert!(err.contains("Permission denied"), "{err}");
        // With the mode opened up, the orchestrator itself refuses.
        std::fs::set_permissions(&sock, Permissions::from_mode(0o666)).expect("chmod");
        let out = as_nobody(&["kill"], &run);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "nobody's kill succeeded: {err}");
        assert!(
            err.contains(&format!("refused: uid {NOBODY} is not the owner")),
            "{err}"
        );
        let s = status_json(&run).expect("the owner's status");
        let agents = s["agents"].as_array().expect("agents");
        assert!(
            agents.iter().all(|a| a["process"] == "alive"),
            "an agent is gone: {s}"
        );
    } else {
        eprintln!("skipped the checks as another user: they need root");
    }

    let kids = o.note_children();
    o.signal(libc::SIGINT);
    o.wait(Duration::from_secs(20));
    o.assert_clean(&kids);
}
