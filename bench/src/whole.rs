//! `orchestrator bench --scenario FILE`: what the runtime costs on a whole
//! scenario. Each repetition runs the scenario three times: `--in-process`,
//! in lockstep (plant and agents as processes), and in lockstep with the
//! bench's trivial law in place of the controller (`control::trivial`:
//! the same processes, graph, plant and recording, so its tick is the
//! runtime's own cost on this scenario and the difference to the lockstep
//! tick is the controller's). The order flips every repetition, so drift
//! of the machine hits all alike; reported are the wall times, their
//! medians, the ratio of the lockstep and in-process medians, and whether
//! every lockstep `trajectory.csv` is byte for byte the in-process one. A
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
    /// Repetitions (in-process, lockstep, lockstep with the trivial law).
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
    /// `in-process`, `lockstep` or `lockstep-trivial` ([`Arm::mode`]).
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
    /// The trivial-law lockstep runs' median wall time (s).
    pub median_trivial_s: f64,
    /// median lockstep / median in-process.
    pub ratio: f64,
    /// Medians of the tick loop per tick (µs): lockstep, and lockstep
    /// with the trivial law.
    pub median_tick_us: f64,
    pub median_trivial_tick_us: f64,
    /// The controller's share of a lockstep tick (µs):
    /// `median_tick_us − median_trivial_tick_us`.
    pub controller_tick_us: f64,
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

/// The three runs of a repetition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Arm {
    /// The in-process reference.
    InProcess,
    /// Plant and agents as processes, with the scenario's controller.
    Lockstep,
    /// The same processes with the bench's trivial law.
    Trivial,
}

impl Arm {
    /// Every arm, in the order of a repetition's runs in the report: the
    /// declaration order, so `arm as usize` indexes it (checked below).
    const ALL: [Arm; 3] = [Arm::InProcess, Arm::Lockstep, Arm::Trivial];

    /// `WholeRun::mode`.
    fn mode(self) -> &'static str {
        match self {
            Arm::InProcess => "in-process",
            Arm::Lockstep => "lockstep",
            Arm::Trivial => "lockstep-trivial",
        }
    }
}

// `Arm::ALL` lists the arms in declaration order (`arm as usize` indexes it).
const _: () = {
    let mut i = 0;
    while i < Arm::ALL.len() {
        assert!(Arm::ALL[i] as usize == i);
        i += 1;
    }
};

/// One run: its wall time (s) and, in lockstep, its split.
fn one_run(
    s: &Scenario,
    dir: &Path,
    arm: Arm,
    stop: &Arc<AtomicBool>,
) -> Result<(f64, Option<LockstepSplit>)> {
    rundir::prepare(dir)?;
    if arm == Arm::InProcess {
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
        if arm == Arm::Trivial {
            opts.law = ipc_types::LawChoice::Trivial;
        }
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
    let total = Arm::ALL.len() * opts.repeat;
    let mut runs = Vec::with_capacity(total);
    let mut keep_all = opts.keep_runs;
    for r in 1..=opts.repeat {
        let dir = |arm: Arm| runs_dir.join(format!("{r}-{}", arm.mode()));
        // Odd repetitions start in-process, even ones end there; the
        // lockstep run is always in the middle.
        let mut order = Arm::ALL;
        if r % 2 == 0 {
            order.reverse();
        }
        let mut measured = [(0.0, None); 3];
        for (j, arm) in order.into_iter().enumerate() {
            if stop.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
            let d = dir(arm);
            let m = one_run(s, &d, arm, stop).with_context(|| {
                format!("repetition {r}, {} run in {}", arm.mode(), d.display())
            })?;
            if !opts.quiet {
                eprintln!(
                    "[{}/{total}] {:<16} {:.2} s wall",
                    Arm::ALL.len() * (r - 1) + j + 1,
                    arm.mode(),
                    m.0
                );
            }
            measured[arm as usize] = m;
        }
        let (ip_dir, ls_dir) = (dir(Arm::InProcess), dir(Arm::Lockstep));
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
        for (arm, (wall_s, lockstep)) in Arm::ALL.into_iter().zip(measured) {
            runs.push(WholeRun {
                repetition: r,
                mode: arm.mode(),
                wall_s,
                identical_to_in_process: (arm == Arm::Lockstep).then_some(identical),
                lockstep,
            });
        }
    }
    if !keep_all {
        std::fs::remove_dir_all(&runs_dir)
            .with_context(|| format!("removing {}", runs_dir.display()))?;
    }
    let of = |arm: Arm| runs.iter().filter(move |x| x.mode == arm.mode());
    let walls = |arm: Arm| -> Vec<f64> { of(arm).map(|x| x.wall_s).collect() };
    let per_tick = |arm: Arm| -> Vec<f64> {
        of(arm)
            .filter_map(|x| x.lockstep.map(|l| l.per_tick_us))
            .collect()
    };
    let median_in_process_s = median(&walls(Arm::InProcess));
    let median_lockstep_s = median(&walls(Arm::Lockstep));
    let median_tick_us = median(&per_tick(Arm::Lockstep));
    let median_trivial_tick_us = median(&per_tick(Arm::Trivial));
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
        median_trivial_s: median(&walls(Arm::Trivial)),
        median_tick_us,
        median_trivial_tick_us,
        controller_tick_us: median_tick_us - median_trivial_tick_us,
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
             processes) against `--in-process`, and lockstep with the trivial law, \
             alternated.\n\n\
             | repetition | in-process s | lockstep s | lockstep / in-process | lockstep set-up s | lockstep tick loop s | µs a tick (round trip p50) | agent step p50 µs | trivial law: µs a tick (round trip p50) | lockstep trajectory.csv |\n\
             | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |\n",
            self.scenario,
            self.machine.one_line(),
            self.command,
            self.scenario,
            self.ticks,
            self.dt,
            self.agents
        );
        let tick = |l: Option<LockstepSplit>| match l {
            Some(x) => format!("{:.1} ({:.1})", x.per_tick_us, x.round_trip_p50_us),
            None => "–".into(),
        };
        for rep in self.runs.chunks(Arm::ALL.len()) {
            if let [ip, ls, tr] = rep {
                let (setup, tick_loop, step) = match ls.lockstep {
                    Some(x) => (
                        format!("{:.2}", x.setup_s),
                        format!("{:.2}", x.tick_loop_s),
                        format!("{:.2}", x.agent_step_p50_us),
                    ),
                    None => ("–".into(), "–".into(), "–".into()),
                };
                md += &format!(
                    "| {} | {:.2} | {:.2} | {:.2} | {setup} | {tick_loop} | {} | {step} | {} | {} |\n",
                    ip.repetition,
                    ip.wall_s,
                    ls.wall_s,
                    ls.wall_s / ip.wall_s,
                    tick(ls.lockstep),
                    tick(tr.lockstep),
                    match ls.identical_to_in_process {
                        Some(true) => "identical",
                        _ => "**differs**",
                    }
                );
            }
        }
        md += &format!(
            "| median | {:.2} | {:.2} | {:.2} (of the medians) | | | {:.1} | | {:.1} | {} |\n",
            self.median_in_process_s,
            self.median_lockstep_s,
            self.ratio,
            self.median_tick_us,
            self.median_trivial_tick_us,
            if self.identical {
                "all identical"
            } else {
                "**not all identical**"
            }
        );
        md += &format!(
            "\nAgent step: an agent's turn without its waiting and sending (its inputs \
             taken in and the controller; the median of the agents' p50s). With more \
             agents than cores, each core steps about agents / cores of them a tick: \
             that much of the round trip is compute, the rest is the transport and the \
             switches between processes.\n\n\
             Trivial law: the same lockstep run with the bench's trivial law \
             (`control::trivial`) in place of the controller, i.e. the runtime's own \
             cost on this scenario's graph, plant and recording. Of the lockstep tick's \
             {:.1} µs (median), the controller accounts for {:.1} µs and the runtime for \
             {:.1} µs.\n",
            self.median_tick_us, self.controller_tick_us, self.median_trivial_tick_us
        );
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
