//! `orchestrator bench --scenario FILE`: what the runtime costs on a whole
//! scenario. The scenario runs `--in-process` and in lockstep (plant and
//! agents as processes), alternated `repeat` times (the order flips every
//! repetition, so drift of the machine hits both alike); reported are the
//! wall times, their medians, the ratio of the medians, and whether every
//! lockstep `trajectory.csv` is byte for byte the in-process one. A
//! lockstep run's wall time is split as the plant saw it: set-up (spawn to
//! tick 0), the tick loop (per tick, beside the round trip's median: world
//! published → the plant has every command), and the rest (the end).
//!
//! Writes `whole.json` and `whole.md` into the output directory; the runs'
//! own directories go under `runs/` and are removed after the comparison
//! unless asked to keep them (or a trajectory differs: then both stay, for
//! a look).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use scenario::{Mode, Scenario};
use serde::Serialize;

use super::report::Machine;
use orchestrator::{multiproc, rundir};

/// What to compare.
pub struct WholeOptions<'a> {
    /// The scenario, resolved (overrides applied); its mode is ignored.
    pub scenario: &'a Scenario,
    /// The command line, for the report.
    pub command: String,
    /// Pairs of runs (in-process + lockstep).
    pub repeat: usize,
    pub out_dir: PathBuf,
    /// Keep every run's directory (trajectory.csv etc.).
    pub keep_runs: bool,
    /// No progress lines.
    pub quiet: bool,
}

/// One run of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct WholeRun {
    /// 1-based repetition.
    pub repetition: usize,
    /// `in-process` or `lockstep`.
    pub mode: &'static str,
    pub wall_s: f64,
    /// Lockstep: its trajectory.csv equals the same repetition's in-process one.
    pub identical_to_in_process: Option<bool>,
    /// Lockstep: where its wall time went.
    pub lockstep: Option<LockstepSplit>,
}

/// A lockstep run's wall time as its plant saw it.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LockstepSplit {
    /// From the plant's start to tick 0 (s).
    pub setup_s: f64,
    /// The plant's tick loop (s).
    pub tick_loop_s: f64,
    /// The tick loop per tick (µs).
    pub per_tick_us: f64,
    /// Median round trip: world published → the plant has every command (µs).
    pub round_trip_p50_us: f64,
    /// Median over the agents of each agent's step p50 (µs): its inputs
    /// taken in (leader, neighbour estimates, the world) and the
    /// controller, i.e. an agent's turn without its waiting and sending.
    /// With more agents than cores, a core steps about agents / cores of
    /// them a tick, which is the compute inside the round trip.
    pub agent_step_p50_us: f64,
}

/// `whole.json`.
#[derive(Debug, Clone, Serialize)]
pub struct WholeReport {
    pub machine: Machine,
    pub command: String,
    pub scenario: String,
    pub agents: usize,
    pub ticks: u64,
    pub dt: f64,
    pub runs: Vec<WholeRun>,
    pub median_in_process_s: f64,
    pub median_lockstep_s: f64,
    /// median lockstep / median in-process.
    pub ratio: f64,
    /// Every lockstep trajectory equals its in-process one.
    pub identical: bool,
}

/// Median of a non-empty slice (mean of the middle two for an even count).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => s[n / 2],
        _ => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// One run: its wall time (s) and, in lockstep, its split.
fn one_run(
    s: &Scenario,
    dir: &Path,
    in_process: bool,
    stop: &Arc<AtomicBool>,
) -> Result<(f64, Option<LockstepSplit>)> {
    rundir::prepare(dir)?;
    if in_process {
        let (o, mcap_error) = orchestrator::recorded::in_process(s, dir, |_, _| {}, stop)?;
        if let Some(e) = mcap_error {
            eprintln!("warning: run.mcap: {e}");
        }
        if let Some(d) = &o.diverged {
            bail!("the in-process run diverged at tick {}", d.tick);
        }
        if !o.completed {
            bail!("interrupted");
        }
        Ok((o.wall_s, None))
    } else {
        let mut opts = multiproc::MultiOptions::new(Mode::Lockstep, dir);
        opts.stop = Some(Arc::clone(stop));
        // No figures are drawn of a measured run.
        opts.series = false;
        let o = multiproc::run(s, opts)?;
        match &o.stop {
            multiproc::StopReason::Completed => {}
            multiproc::StopReason::Interrupted => bail!("interrupted"),
            multiproc::StopReason::ChildFailed(why) | multiproc::StopReason::PlantDied(why) => {
                bail!("lockstep run failed: {why}")
            }
            multiproc::StopReason::Diverged => bail!("the lockstep run diverged"),
        }
        if o.ticks_done != s.ticks() {
            bail!(
                "lockstep run stopped at tick {} of {}",
                o.ticks_done,
                s.ticks()
            );
        }
        let split = LockstepSplit {
            setup_s: o.setup_ms / 1e3,
            tick_loop_s: o.loop_wall_s,
            per_tick_us: o.loop_wall_s * 1e6 / o.ticks_done.max(1) as f64,
            round_trip_p50_us: o.latency_us.p50,
            agent_step_p50_us: median(
                &o.agent_step_us
                    .iter()
                    .filter(|p| p.count > 0)
                    .map(|p| p.p50)
                    .collect::<Vec<_>>(),
            ),
        };
        Ok((o.wall_s, Some(split)))
    }
}

fn same_file(a: &Path, b: &Path) -> Result<bool> {
    let x = std::fs::read(a).with_context(|| format!("reading {}", a.display()))?;
    let y = std::fs::read(b).with_context(|| format!("reading {}", b.display()))?;
    Ok(x == y)
}

/// Run the comparison (see the module documentation).
pub fn run(opts: &WholeOptions, stop: &Arc<AtomicBool>) -> Result<WholeReport> {
    let s = opts.scenario;
    if opts.repeat == 0 {
        bail!("--repeat: at least one pair of runs");
    }
    let runs_dir = opts.out_dir.join("runs");
    std::fs::create_dir_all(&runs_dir)
        .with_context(|| format!("creating {}", runs_dir.display()))?;
    let total = 2 * opts.repeat;
    let mut runs = Vec::with_capacity(total);
    let mut keep_all = opts.keep_runs;
    for r in 1..=opts.repeat {
        let ip_dir = runs_dir.join(format!("{r}-in-process"));
        let ls_dir = runs_dir.join(format!("{r}-lockstep"));
        // Odd repetitions start in-process, even ones in lockstep.
        let order = if r % 2 == 1 {
            [true, false]
        } else {
            [false, true]
        };
        let mut wall = [0.0; 2];
        let mut split = None;
        for (j, in_process) in order.into_iter().enumerate() {
            if stop.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
            let dir = if in_process { &ip_dir } else { &ls_dir };
            let mode = if in_process { "in-process" } else { "lockstep" };
            let (w, sp) = one_run(s, dir, in_process, stop)
                .with_context(|| format!("repetition {r}, {mode} run in {}", dir.display()))?;
            wall[usize::from(!in_process)] = w;
            split = split.or(sp);
            if !opts.quiet {
                eprintln!(
                    "[{}/{total}] {mode:<10} {:.2} s wall",
                    2 * (r - 1) + j + 1,
                    wall[usize::from(!in_process)]
                );
            }
        }
        let identical = same_file(
            &ip_dir.join("trajectory.csv"),
            &ls_dir.join("trajectory.csv"),
        )?;
        if !identical {
            keep_all = true;
            eprintln!(
                "repetition {r}: lockstep trajectory.csv differs from in-process ({} vs {})",
                ls_dir.display(),
                ip_dir.display()
            );
        }
        runs.push(WholeRun {
            repetition: r,
            mode: "in-process",
            wall_s: wall[0],
            identical_to_in_process: None,
            lockstep: None,
        });
        runs.push(WholeRun {
            repetition: r,
            mode: "lockstep",
            wall_s: wall[1],
            identical_to_in_process: Some(identical),
            lockstep: split,
        });
    }
    if !keep_all {
        std::fs::remove_dir_all(&runs_dir)
            .with_context(|| format!("removing {}", runs_dir.display()))?;
    }
    let walls = |mode: &str| -> Vec<f64> {
        runs.iter()
            .filter(|x| x.mode == mode)
            .map(|x| x.wall_s)
            .collect()
    };
    let median_in_process_s = median(&walls("in-process"));
    let median_lockstep_s = median(&walls("lockstep"));
    let identical = runs
        .iter()
        .all(|x| x.identical_to_in_process != Some(false));
    Ok(WholeReport {
        machine: Machine::this(),
        command: opts.command.clone(),
        scenario: s.name.clone(),
        agents: s.n_followers(),
        ticks: s.ticks(),
        dt: s.dt,
        ratio: median_lockstep_s / median_in_process_s,
        median_in_process_s,
        median_lockstep_s,
        runs,
        identical,
    })
}

impl WholeReport {
    /// The Markdown table of `whole.md`.
    pub fn markdown(&self) -> String {
        let mut md = format!(
            "# safeswarm bench: {} as whole runs\n\n\
             Machine: {}  \nCommand: `{}`  \n\
             Scenario: {} ({} ticks of {} s, {} followers), lockstep (plant and agents as \
             processes) against `--in-process`, alternated.\n\n\
             | repetition | in-process s | lockstep s | lockstep / in-process | lockstep set-up s | lockstep tick loop s | µs a tick (round trip p50) | agent step p50 µs | lockstep trajectory.csv |\n\
             | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |\n",
            self.scenario,
            self.machine.one_line(),
            self.command,
            self.scenario,
            self.ticks,
            self.dt,
            self.agents
        );
        for pair in self.runs.chunks(2) {
            if let [ip, ls] = pair {
                let (setup, tick_loop, per_tick, step) = match ls.lockstep {
                    Some(x) => (
                        format!("{:.2}", x.setup_s),
                        format!("{:.2}", x.tick_loop_s),
                        format!("{:.1} ({:.1})", x.per_tick_us, x.round_trip_p50_us),
                        format!("{:.2}", x.agent_step_p50_us),
                    ),
                    None => ("–".into(), "–".into(), "–".into(), "–".into()),
                };
                md += &format!(
                    "| {} | {:.2} | {:.2} | {:.2} | {setup} | {tick_loop} | {per_tick} | {step} | {} |\n",
                    ip.repetition,
                    ip.wall_s,
                    ls.wall_s,
                    ls.wall_s / ip.wall_s,
                    match ls.identical_to_in_process {
                        Some(true) => "identical",
                        _ => "**differs**",
                    }
                );
            }
        }
        md += &format!(
            "| median | {:.2} | {:.2} | {:.2} (of the medians) | | | | | {} |\n",
            self.median_in_process_s,
            self.median_lockstep_s,
            self.ratio,
            if self.identical {
                "all identical"
            } else {
                "**not all identical**"
            }
        );
        md += "\nAgent step: an agent's turn without its waiting and sending (its inputs \
               taken in and the controller; the median of the agents' p50s). With more \
               agents than cores, each core steps about agents / cores of them a tick: \
               that much of the round trip is compute, the rest is the transport and the \
               switches between processes.\n";
        md
    }
}

/// Write whole.json and whole.md into `dir`; returns the Markdown.
pub fn write_all(dir: &Path, report: &WholeReport) -> Result<String> {
    let json = serde_json::to_string_pretty(report).context("serialising whole.json")?;
    let p = dir.join("whole.json");
    std::fs::write(&p, json + "\n").with_context(|| format!("writing {}", p.display()))?;
    let md = report.markdown();
    let p = dir.join("whole.md");
    std::fs::write(&p, &md).with_context(|| format!("writing {}", p.display()))?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}
