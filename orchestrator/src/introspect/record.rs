//! `run.json`: what a live run's root says about the run, the list of live
//! runs and what a user's `RUN` argument names.
//!
//! The orchestrator writes `run.json` into its run's root right after
//! taking the root's lock ([`ipc_types::RunRoot::create`]), so every root
//! with a `run.json` has had its lock taken: whether it is live is then
//! exactly whether the lock is still held ([`ipc_types::root::is_live`]).
//! The root is owner-only and removed with the run: only the user's own
//! live runs are listed.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::{bail, Context, Result};
use ipc_types::launch::run_id_of;
use ipc_types::root::{base_dir, is_live, run_roots};
use ipc_types::RunIds;
use scenario::{Mode, Scenario};
use serde::{Deserialize, Serialize};

use super::latest;

/// The file in a run's root.
pub const RECORD_NAME: &str = "run.json";

/// A live run, as its orchestrator recorded it at start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// `ss<pid>x<nonce>`: the run's iceoryx2 prefix and root name.
    pub run_id: String,
    /// The run directory (absolute).
    pub out_dir: PathBuf,
    pub scenario: String,
    /// `lockstep` or `realtime`.
    pub mode: String,
    /// Followers (one agent process each).
    pub agents: usize,
    /// Ticks of the whole run.
    pub ticks: u64,
    pub orchestrator_pid: u32,
    /// Start, RFC 3339 (UTC).
    pub started: String,
}

impl RunRecord {
    /// The record of a run of `scenario` in `mode` writing to `out_dir`.
    pub fn new(ids: &RunIds, scenario: &Scenario, mode: Mode, out_dir: &Path) -> Self {
        RunRecord {
            run_id: ids.run_id.clone(),
            out_dir: std::fs::canonicalize(out_dir).unwrap_or_else(|_| out_dir.to_path_buf()),
            scenario: scenario.name.clone(),
            mode: mode_name(mode).into(),
            agents: scenario.n_followers(),
            ticks: scenario.ticks(),
            orchestrator_pid: std::process::id(),
            started: humantime::format_rfc3339_seconds(SystemTime::now()).to_string(),
        }
    }

    /// Write it into the run's root (owner-only), atomically.
    pub fn write(&self, ids: &RunIds) -> Result<()> {
        let path = ids.iox_root.join(RECORD_NAME);
        let tmp = ids.iox_root.join(format!(".{RECORD_NAME}.tmp"));
        let text = serde_json::to_string_pretty(self).context("serialising run.json")?;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(&tmp)
            .with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(text.as_bytes())
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
    }

    /// The record in the root of `ids`.
    pub fn read(ids: &RunIds) -> Result<Self> {
        let path = ids.iox_root.join(RECORD_NAME);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run record", path.display()))
    }

    /// The run's iceoryx2 ids (in this user's base directory).
    pub fn ids(&self) -> Result<RunIds> {
        let base = base_dir();
        Ok(RunIds::from_run_id(&base, &self.run_id))
    }

    /// Whether the run is still going.
    pub fn is_live(&self) -> bool {
        self.ids().is_ok_and(|ids| is_live(&ids))
    }
}

/// `lockstep` or `realtime`.
pub fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Lockstep => "lockstep",
        Mode::Realtime => "realtime",
    }
}

/// This user's live runs, oldest first.
pub fn live_runs() -> Result<Vec<RunRecord>> {
    let base = base_dir();
    let mut out = Vec::new();
    for ids in run_roots(&base).context("listing the run roots")? {
        // No record yet: the run is starting (or its orchestrator is older).
        if !ids.iox_root.join(RECORD_NAME).is_file() || !is_live(&ids) {
            continue;
        }
        // A run that ended between the two checks has no record any more.
        if let Ok(r) = RunRecord::read(&ids) {
            out.push(r);
        }
    }
    out.sort_by(|a, b| (&a.started, &a.run_id).cmp(&(&b.started, &b.run_id)));
    Ok(out)
}

/// What a `RUN` argument names: a run directory and, while it runs, its record.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The run directory (absolute).
    pub dir: PathBuf,
    /// The live run writing to it, if any.
    pub live: Option<RunRecord>,
}

impl Resolved {
    /// The live run, or an error saying it is not running.
    pub fn running(&self) -> Result<&RunRecord> {
        self.live.as_ref().with_context(|| {
            format!(
                "{} is not a running multi-process run (it ended, or has not started; \
                 `orchestrator list` shows the running ones)",
                self.dir.display()
            )
        })
    }
}

/// Resolve `run`: `latest` (`runs/latest` under the current directory), a
/// run directory, or the run id `list` shows.
pub fn resolve(run: &str) -> Result<Resolved> {
    let path = if run == latest::LATEST {
        let link = latest::link_in(Path::new("runs"));
        if std::fs::symlink_metadata(&link).is_err() {
            bail!(
                "{} does not exist: no run with a default directory was started here",
                link.display()
            );
        }
        link
    } else {
        PathBuf::from(run)
    };
    if path.is_dir() {
        let dir = std::fs::canonicalize(&path)
            .with_context(|| format!("resolving {}", path.display()))?;
        let live = live_runs()?.into_iter().find(|r| r.out_dir == dir);
        return Ok(Resolved { dir, live });
    }
    if run_id_of(run).as_deref() == Some(run) {
        let r = live_runs()?
            .into_iter()
            .find(|r| r.run_id == run)
            .with_context(|| format!("no running run {run} (`orchestrator list` shows them)"))?;
        return Ok(Resolved {
            dir: r.out_dir.clone(),
            live: Some(r),
        });
    }
    bail!(
        "{run:?} is neither a run directory, a running run's id (`orchestrator list`) nor `latest`"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_round_trips_through_its_root() {
        let d = tempfile::tempdir().expect("tempdir");
        let ids = RunIds::from_run_id(d.path(), "ss1x00000001");
        std::fs::create_dir(&ids.iox_root).expect("root");
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        let s = scenario::load(&path).expect("paper scenario");
        let r = RunRecord::new(&ids, &s, Mode::Realtime, d.path());
        r.write(&ids).expect("write");
        assert_eq!(RunRecord::read(&ids).expect("read"), r);
        assert_eq!(r.mode, "realtime");
        assert_eq!(r.agents, s.n_followers());
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(ids.iox_root.join(RECORD_NAME))
            .expect("metadata")
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
        // Nobody holds this root's lock: not live.
        assert!(!is_live(&ids));
    }

    #[test]
    fn a_run_argument_that_names_nothing_is_refused() {
        let e = resolve("/nonexistent/run/dir").expect_err("nothing there");
        assert!(e.to_string().contains("neither"), "{e}");
    }
}
