//! `orchestrator list|echo|hz|logs`: looking into running runs
//! (`orchestrator::introspect`), and what `up` says when a run starts.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use orchestrator::introspect::rate::{Rate, RateReport};
use orchestrator::introspect::topic::{self, End};
use orchestrator::introspect::{latest, live_runs, logs, resolve, RunRecord, Topic};
use orchestrator::live::{self, Request};
use serde_json::{json, Value};

// The arguments of `list`.
#[derive(Args)]
pub struct ListArgs {
    /// One JSON object per run, one per line.
    #[arg(long)]
    json: bool,
}

// The arguments of `echo`.
#[derive(Args)]
pub struct EchoArgs {
    /// The run: its id (`orchestrator list`), its run directory, or `latest`.
    run: String,
    /// world, leader, estimate/<i> or command/<i> (followers 1..N).
    topic: String,
    /// One JSON object per message, one per line.
    #[arg(long)]
    json: bool,
    /// Stop after this many messages.
    #[arg(long)]
    count: Option<u64>,
}

// The arguments of `hz`.
#[derive(Args)]
pub struct HzArgs {
    /// The run: its id (`orchestrator list`), its run directory, or `latest`.
    run: String,
    /// world, leader, estimate/<i> or command/<i> (followers 1..N).
    topic: String,
    /// Seconds per report.
    #[arg(long, default_value_t = 1.0, value_parser = window)]
    window: f64,
    /// Stop after this many reports.
    #[arg(long)]
    count: Option<u64>,
}

// The arguments of `logs`.
#[derive(Args)]
pub struct LogsArgs {
    /// The run: its id (`orchestrator list`), its run directory, or `latest`.
    run: String,
    /// plant, a follower N or agent-N (1-based), or a file of logs/.
    name: String,
    /// Keep printing what is appended until the run ends.
    #[arg(long, short)]
    follow: bool,
}

fn window(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if s.is_finite() && s >= 0.05 => Ok(s),
        _ => Err(format!("{text:?}: give seconds, at least 0.05")),
    }
}

/// `up`, once the run directory is claimed: say where it is and, for a
/// default directory (`runs/…`), point `runs/latest` at it.
pub fn announce(dir: &Path, default_dir: bool, quiet: bool) -> Result<()> {
    if default_dir {
        // The run goes on without the link (e.g. `latest` is the user's own file).
        if let Err(e) = latest::point_at(dir) {
            eprintln!("warning: runs/latest not updated: {e:#}");
        }
    }
    if !quiet {
        eprintln!("run directory: {}", dir.display());
    }
    Ok(())
}

/// The run's tick, total and missed ticks from its live control, if it
/// answers quickly.
fn progress(dir: &Path) -> Option<Value> {
    let v = live::request_within(dir, &Request::Status, Duration::from_secs(1)).ok()?;
    (v["ok"] == true).then_some(v)
}

/// `list`: the running runs of this user.
pub fn list(a: ListArgs) -> Result<ExitCode> {
    let runs = live_runs()?;
    let mut out = std::io::stdout().lock();
    if !a.json {
        writeln!(
            out,
            "{:<20} {:<16} {:<9} {:>6} {:>17} {:>7}  DIR",
            "RUN", "SCENARIO", "MODE", "AGENTS", "TICK", "MISSED"
        )?;
    }
    for r in &runs {
        let st = progress(&r.out_dir);
        let tick = st.as_ref().and_then(|v| v["tick"].as_u64());
        let missed = st.as_ref().and_then(|v| v["missed_ticks"].as_u64());
        if a.json {
            let mut v = serde_json::to_value(r)?;
            v["tick"] = json!(tick);
            v["missed_ticks"] = json!(missed);
            writeln!(out, "{v}")?;
        } else {
            let tick = tick.map_or("-".to_string(), |t| format!("{t}/{}", r.ticks));
            writeln!(
                out,
                "{:<20} {:<16} {:<9} {:>6} {:>17} {:>7}  {}",
                r.run_id,
                r.scenario,
                r.mode,
                r.agents,
                tick,
                missed.map_or("-".to_string(), |m| m.to_string()),
                r.out_dir.display()
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The live run `run` names and its `topic`.
fn live_topic(run: &str, topic: &str) -> Result<(RunRecord, Topic)> {
    let r = resolve(run)?;
    let rec = r.running()?.clone();
    let t = Topic::parse(topic, rec.agents)?;
    Ok((rec, t))
}

/// Exit status for how watching ended (130 on Ctrl-C, as `up`).
fn exit_for(end: End) -> ExitCode {
    match end {
        End::Interrupted => ExitCode::from(130),
        End::Done | End::RunEnded => ExitCode::SUCCESS,
    }
}

/// `echo`: print every message of a topic.
pub fn echo(a: EchoArgs) -> Result<ExitCode> {
    let (rec, t) = live_topic(&a.run, &a.topic)?;
    let mut out = std::io::stdout().lock();
    let mut seen = 0u64;
    let mut failed = None;
    let end = topic::watch(&rec, t, &mut |m, _| {
        let text = if a.json {
            m.to_json().to_string()
        } else {
            m.line()
        };
        if let Err(e) = writeln!(out, "{text}") {
            failed = Some(e);
            return ControlFlow::Break(());
        }
        seen += 1;
        if a.count.is_some_and(|c| seen >= c) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })?;
    match failed {
        // A closed pipe (`| head`) ends the command quietly (`main`).
        Some(e) => Err(e).context("writing to stdout"),
        None => {
            if end == End::RunEnded {
                eprintln!("the run ended ({seen} messages)");
            }
            Ok(exit_for(end))
        }
    }
}

fn rate_line(topic: &str, window: f64, r: Option<RateReport>) -> String {
    match r {
        None => format!("{topic}: no messages in {window:.2} s"),
        Some(r) => format!(
            "{topic}: {:.1} Hz ({} received, {} lost), period {:.3} ms, jitter {:.3} ms (min {:.3}, max {:.3})",
            r.rate_hz, r.received, r.lost, r.period_ms, r.jitter_ms, r.min_ms, r.max_ms
        ),
    }
}

/// `hz`: message rate and jitter of a topic, one line per window.
pub fn hz(a: HzArgs) -> Result<ExitCode> {
    let (rec, t) = live_topic(&a.run, &a.topic)?;
    let window_ns = (a.window * 1e9) as u64;
    let mut rate = Rate::default();
    let mut window_start: Option<u64> = None;
    let mut reports = 0u64;
    let mut out = std::io::stdout().lock();
    let mut failed = None;
    let end = topic::watch(&rec, t, &mut |m, received_ns| {
        let start = *window_start.get_or_insert(received_ns);
        rate.add(m.tick(), m.stamp_ns().unwrap_or(received_ns));
        if received_ns.saturating_sub(start) < window_ns {
            return ControlFlow::Continue(());
        }
        if let Err(e) = writeln!(out, "{}", rate_line(&a.topic, a.window, rate.report())) {
            failed = Some(e);
            return ControlFlow::Break(());
        }
        rate = Rate::default();
        window_start = Some(received_ns);
        reports += 1;
        if a.count.is_some_and(|c| reports >= c) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })?;
    if let Some(e) = failed {
        return Err(e).context("writing to stdout");
    }
    if end != End::Done {
        if let Some(r) = rate.report() {
            writeln!(out, "{}", rate_line(&a.topic, a.window, Some(r)))
                .context("writing to stdout")?;
        }
        if end == End::RunEnded {
            eprintln!("the run ended");
        }
    }
    Ok(exit_for(end))
}

/// `logs`: print (or follow) a process's log.
pub fn logs(a: LogsArgs) -> Result<ExitCode> {
    let r = resolve(&a.run)?;
    let path: PathBuf = logs::log_file(&r.dir, &a.name)?;
    let mut out = std::io::stdout().lock();
    let running = r.live.clone();
    let still = move || running.as_ref().is_some_and(RunRecord::is_live);
    let follow: Option<&dyn Fn() -> bool> = if a.follow { Some(&still) } else { None };
    logs::copy_log(&path, &mut out, follow)?;
    Ok(ExitCode::SUCCESS)
}
