//! `summary.json` (docs/ARCHITECTURE.md "Run outputs") and the short human summary
//! printed at the end of a run.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::{json, Map, Value};

use scenario::Scenario;

pub use ipc_types::Percentiles;

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Ending {
    Completed,
    Interrupted,
    ChildFailed(String),
    /// The plant ended without its final report (killed, crashed): the
    /// summary holds what the orchestrator knew.
    PlantDied(String),
    /// A state diverged (`swarm::diverge`): a failure, never safe.
    Diverged(state::Divergence),
}

impl Ending {
    pub fn as_str(&self) -> &'static str {
        match self {
            Ending::Completed => "completed",
            Ending::Interrupted => "interrupted",
            Ending::ChildFailed(_) => "child-failed",
            Ending::PlantDied(_) => "plant-died",
            Ending::Diverged(_) => "diverged",
        }
    }

    /// The exit status of `orchestrator up` (README "Exit status").
    pub fn exit_code(&self) -> u8 {
        match self {
            Ending::Completed => 0,
            Ending::ChildFailed(_) | Ending::PlantDied(_) => 3,
            Ending::Diverged(_) => 4,
            Ending::Interrupted => 130,
        }
    }
}

/// Everything about a run that is not in the plant's metrics.
#[derive(Debug, Clone)]
pub struct RunInfo<'a> {
    pub scenario: &'a Scenario,
    /// `lockstep` | `realtime` | `in-process`.
    pub mode: &'a str,
    pub ticks_done: u64,
    pub wall_s: f64,
    pub ending: Ending,
    pub plant_pid: Option<u32>,
    pub agent_pids: Vec<u32>,
    pub missed_ticks: u64,
    pub latency_us: Percentiles,
    /// Extra top-level keys (e.g. per-link staleness, connection reports).
    pub extra: Map<String, Value>,
}

/// Build the summary object: the plant's metrics (safety, tracking,
/// observer, disturbance_observer, qp, ...) plus the run information.
/// The metrics' `series` (figure data) is left out.
///
/// `ticks` is an object (`missed`, `latency_us`, …) that carries the tick
/// count as `ticks.count`.
pub fn summary<M: Serialize>(metrics: &M, info: &RunInfo<'_>) -> Result<Value> {
    let mut root = match serde_json::to_value(metrics).context("serialising run metrics")? {
        Value::Object(m) => m,
        other => {
            let mut m = Map::new();
            m.insert("metrics".into(), other);
            m
        }
    };
    root.remove("series");
    let s = info.scenario;
    let completed = info.ending == Ending::Completed;
    let mut head = Map::new();
    head.insert("scenario".into(), json!(s.name));
    head.insert("mode".into(), json!(info.mode));
    head.insert("agents".into(), json!(s.n_followers()));
    head.insert("dt".into(), json!(s.dt));
    head.insert("t_end".into(), json!(info.ticks_done as f64 * s.dt));
    head.insert("wall_s".into(), json!(info.wall_s));
    head.insert("complete".into(), json!(completed));
    head.insert("ending".into(), json!(info.ending.as_str()));
    if let Ending::ChildFailed(why) | Ending::PlantDied(why) = &info.ending {
        head.insert("failure".into(), json!(why));
    }
    // Always present: null, or who diverged at which tick.
    let diverged = match &info.ending {
        Ending::Diverged(d) => serde_json::to_value(d).context("serialising the divergence")?,
        _ => Value::Null,
    };
    head.insert("diverged".into(), diverged);
    head.insert(
        "processes".into(),
        json!({ "plant": info.plant_pid, "agents": info.agent_pids }),
    );
    head.insert(
        "ticks".into(),
        json!({
            "count": info.ticks_done,
            "planned": s.ticks(),
            "missed": info.missed_ticks,
            "latency_us": info.latency_us,
        }),
    );
    if !root.contains_key("faults") {
        head.insert("faults".into(), json!([]));
    }
    for (k, v) in info.extra.iter() {
        head.insert(k.clone(), v.clone());
    }
    // Run information first, then the metrics, for a readable file.
    for (k, v) in root {
        head.entry(k).or_insert(v);
    }
    let mut summary = Value::Object(head);
    // A trajectory.csv that a failed write stopped is a file not written.
    let stopped = summary
        .get("trajectory_stopped")
        .filter(|t| !t.is_null())
        .cloned();
    if let Some(t) = stopped {
        let from = t["from_tick"].as_u64().unwrap_or(0);
        let holds = match from {
            0 => "its header only".to_string(),
            _ => format!(
                "the rows before tick {from} (t = {:.3} s)",
                from as f64 * s.dt
            ),
        };
        add_output_error(
            &mut summary,
            format!(
                "trajectory.csv: {}: it holds {holds}; the metrics cover every tick",
                t["error"].as_str().unwrap_or("?"),
            ),
        );
    }
    Ok(summary)
}

/// Add a file the run could not write to `summary`'s `output_errors`.
pub fn add_output_error(summary: &mut Value, error: String) {
    if let Value::Object(m) = summary {
        let list = m.entry("output_errors").or_insert_with(|| json!([]));
        if let Value::Array(a) = list {
            a.push(json!(error));
        }
    }
}

/// `summary.json`, with its room on disk taken when the run starts: a run
/// whose `trajectory.csv` fills the disk still gets its summary. The room
/// is a hidden `.summary.json.tmp` of [`SummaryFile::room`] bytes, allocated
/// at once (where the file system can); the summary is written into it,
/// cut to its length and renamed into place. Dropped unwritten (the run
/// failed before), the hidden file is removed.
pub struct SummaryFile {
    tmp: std::path::PathBuf,
    path: std::path::PathBuf,
    file: std::fs::File,
    renamed: bool,
}

impl SummaryFile {
    /// Bytes kept for the summary of a swarm of `followers` (the paper's
    /// is ~13 KB, a 64-follower run's ~170 KB; a larger one takes the rest
    /// as it is written).
    pub fn room(followers: usize) -> u64 {
        (64 << 10) + (4 << 10) * followers as u64
    }

    /// Take the room for `summary.json` in the run directory `dir`.
    pub fn reserve(dir: &Path, followers: usize) -> Result<Self> {
        let tmp = dir.join(".summary.json.tmp");
        let file =
            swarm::outfile::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        // A file system that cannot allocate ahead (EOPNOTSUPP) gives the
        // summary its room when it is written, as any other file.
        let _ = rustix::fs::fallocate(
            &file,
            rustix::fs::FallocateFlags::empty(),
            0,
            Self::room(followers),
        );
        Ok(SummaryFile {
            tmp,
            path: dir.join("summary.json"),
            file,
            renamed: false,
        })
    }

    /// Write `summary` into the room and put it in place as `summary.json`.
    pub fn write(mut self, summary: &Value) -> Result<()> {
        let text = serde_json::to_string_pretty(summary).context("serialising summary")? + "\n";
        self.file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.set_len(text.len() as u64))
            .and_then(|()| std::fs::rename(&self.tmp, &self.path))
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.renamed = true;
        Ok(())
    }
}

impl Drop for SummaryFile {
    fn drop(&mut self) {
        if !self.renamed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

fn num(v: &Value, path: &[&str]) -> Option<f64> {
    let mut cur = v;
    for p in path {
        cur = cur.get(*p)?;
    }
    cur.as_f64()
}

fn secs(v: Option<f64>) -> String {
    match v {
        Some(s) => format!("{s:.2} s"),
        None => "never".into(),
    }
}

/// A few lines for the terminal.
pub fn human(summary: &Value, dir: &Path) -> String {
    let mut out = String::new();
    let g = |p: &[&str]| num(summary, p);
    out.push_str(&format!(
        "{} ({}): {} of {} ticks in {:.2} s wall, {}\n",
        summary["scenario"].as_str().unwrap_or("?"),
        summary["mode"].as_str().unwrap_or("?"),
        summary["ticks"]["count"],
        summary["ticks"]["planned"],
        g(&["wall_s"]).unwrap_or(f64::NAN),
        summary["ending"].as_str().unwrap_or("?"),
    ));
    if let Some(why) = summary["failure"].as_str() {
        out.push_str(&format!(
            "  FAILED:    {why} (logs: {})\n",
            dir.join("logs").display()
        ));
    }
    for e in summary["output_errors"].as_array().into_iter().flatten() {
        out.push_str(&format!("  NOT WRITTEN: {}\n", e.as_str().unwrap_or("?")));
    }
    if let Some(d) = summary.get("diverged").filter(|d| !d.is_null()) {
        out.push_str(&format!(
            "  DIVERGED:  followers {} (leader: {}) at tick {} (t = {} s): the run is a failure\n",
            d["followers"], d["leader"], d["tick"], d["t"]
        ));
    }
    if let Some(rows) = summary["non_finite_rows"].as_u64().filter(|&r| r > 0) {
        out.push_str(&format!(
            "  non-finite: {rows} rows (first at tick {}) left out of the metrics below\n",
            summary["first_non_finite_tick"]
        ));
    }
    let min_h = g(&["safety", "min_h"]);
    out.push_str(&format!(
        "  safety:    min h = {}  violations = {}  min inter-agent distance = {}\n",
        min_h.map_or("n/a".into(), |h| format!("{h:.3} m²")),
        summary["safety"]["violations"],
        g(&["safety", "min_inter_agent_distance"]).map_or("n/a".into(), |d| format!("{d:.3} m")),
    ));
    let metres =
        |v: Option<f64>, digits: usize| v.map_or("n/a".into(), |e| format!("{e:.digits$} m"));
    let dead: Vec<String> = summary["tracking"]["dead_at_end"]
        .as_array()
        .map(|a| a.iter().map(|f| f.to_string()).collect())
        .unwrap_or_default();
    let dead = match dead.len() {
        0 => String::new(),
        1 => format!("  (follower {} dead: not counted)", dead[0]),
        _ => format!("  (followers {} dead: not counted)", dead.join(", ")),
    };
    out.push_str(&format!(
        "  tracking:  settles {}  final error {}  max error {}{dead}\n",
        secs(g(&["tracking", "settle_time_s"])),
        metres(g(&["tracking", "final_error_m"]), 4),
        metres(g(&["tracking", "max_error_m"]), 3),
    ));
    out.push_str(&format!(
        "  observers: leader observer settles {}  disturbance observer settles {}\n",
        secs(g(&["observer", "settle_time_s"])),
        secs(g(&["disturbance_observer", "settle_time_s"])),
    ));
    out.push_str(&format!(
        "  qp:        {} solves ({} in closed form), {} infeasible, p50 {:.1} µs, p99 {:.1} µs\n",
        summary["qp"]["solves"],
        summary["qp"]["projected"],
        summary["qp"]["infeasible"],
        g(&["qp", "solve_us_p50"]).unwrap_or(0.0),
        g(&["qp", "solve_us_p99"]).unwrap_or(0.0),
    ));
    if summary["mode"] != "in-process" {
        out.push_str(&format!(
            "  ticks:     missed {}  round trip p50 {:.1} µs  p99 {:.1} µs  p99.9 {:.1} µs\n",
            summary["ticks"]["missed"],
            g(&["ticks", "latency_us", "p50"]).unwrap_or(0.0),
            g(&["ticks", "latency_us", "p99"]).unwrap_or(0.0),
            g(&["ticks", "latency_us", "p999"]).unwrap_or(0.0),
        ));
    }
    out.push_str(&format!("  wrote {}\n", dir.display()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_run_says_why_on_the_terminal() {
        let s = json!({
            "scenario": "swarm64",
            "mode": "lockstep",
            "wall_s": 0.4,
            "ending": "child-failed",
            "failure": "agent-62 (pid 25859) killed by signal 15 (SIGTERM)",
            "ticks": { "count": 0, "planned": 1000 },
        });
        let text = human(&s, Path::new("/runs/x"));
        assert!(
            text.contains("FAILED:    agent-62 (pid 25859) killed by signal 15 (SIGTERM) (logs: /runs/x/logs)"),
            "{text}"
        );
        let ok = json!({ "ending": "completed", "ticks": { "count": 1, "planned": 1 } });
        assert!(!human(&ok, Path::new("/runs/x")).contains("FAILED"));
    }

    #[test]
    fn the_tracking_line_names_the_dead_followers_it_leaves_out() {
        let line = |dead: Value| {
            let s = json!({
                "ending": "completed",
                "ticks": { "count": 1, "planned": 1 },
                "tracking": { "final_error_m": 0.02, "dead_at_end": dead },
            });
            let text = human(&s, Path::new("/runs/x"));
            text.lines()
                .find(|l| l.contains("tracking:"))
                .map(str::to_owned)
                .unwrap_or_else(|| panic!("no tracking line in {text}"))
        };
        assert!(
            line(json!([])).ends_with("max error n/a"),
            "{}",
            line(json!([]))
        );
        assert!(line(json!([3])).ends_with("(follower 3 dead: not counted)"));
        assert!(line(json!([2, 5])).ends_with("(followers 2, 5 dead: not counted)"));
    }
}
