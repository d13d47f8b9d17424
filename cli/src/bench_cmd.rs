//! `orchestrator bench`: its arguments and the two things it runs, the
//! transport sweep (`bench::run_with`) and whole runs of a scenario
//! in-process against lockstep (`bench::whole`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use orchestrator::rundir;

use crate::{help, load_scenario, stop_on_signals};

// The arguments of `bench`.
#[derive(Args)]
pub(crate) struct BenchArgs {
    /// Swarm sizes 1..=64, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32,64", value_parser = help::swarm_size)]
    agents: Vec<usize>,
    /// Ticks per measurement.
    #[arg(long, default_value_t = 20_000)]
    ticks: u64,
    /// Output directory (default runs/bench-<UTC timestamp>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Modes, comma separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "lockstep,realtime",
        value_parser = ["lockstep", "realtime"]
    )]
    modes: Vec<String>,
    /// Transports, comma separated (iceoryx2 is the runtime itself; zenoh
    /// the runtime with every follower on a second "host" of this machine,
    /// bridged over Zenoh on 127.0.0.1: on request only; floor the same
    /// processes waiting as the runtime's do with nothing sent: what a tick
    /// costs the machine itself).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "iceoryx2,uds,in-process,floor",
        value_parser = ["iceoryx2", "uds", "in-process", "zenoh", "floor"]
    )]
    transports: Vec<String>,
    /// Measurements per point; the one with the median round-trip p50 is
    /// reported (default 1; with --scenario: repetitions of the three
    /// runs, default 3);
    /// 1..=99.
    #[arg(long, value_parser = help::repeat)]
    repeat: Option<usize>,
    /// Ticks of a realtime measurement (at most --ticks).
    #[arg(long, default_value_t = 5000)]
    realtime_ticks: u64,
    /// CPU placement: none (the kernel's), spread (plant on CPU 0, agents
    /// alternate), blocks (as spread, ring neighbours on the same CPU), one
    /// (all on CPU 0).
    #[arg(long, default_value = "blocks", value_parser = ["none", "spread", "blocks", "one"])]
    pin: String,
    /// No progress lines.
    #[arg(long, short)]
    quiet: bool,
    /// Instead of the transport sweep: run this scenario `--in-process`,
    /// in lockstep, and in lockstep with the bench's trivial law in place
    /// of the controller, alternated --repeat times (default 3), and
    /// report wall times, the ratio of the lockstep and in-process
    /// medians, how much of a lockstep tick is the controller, and
    /// whether the trajectories are identical (whole.json, whole.md).
    #[arg(long, conflicts_with_all = ["agents", "ticks", "modes", "transports", "realtime_ticks", "pin"])]
    scenario: Option<PathBuf>,
    /// With --scenario: override the scenario's duration (`30`, `30s`, `500ms`).
    #[arg(long, requires = "scenario", value_parser = help::seconds)]
    duration: Option<f64>,
    /// With --scenario: override one value of the scenario file, as for
    /// `up` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "scenario")]
    set: Vec<scenario::Override>,
    /// With --scenario: keep every run's directory under OUT/runs.
    #[arg(long, requires = "scenario")]
    keep_runs: bool,
}

/// `bench`: the transport sweep, or with `--scenario` whole runs.
pub(crate) fn bench(a: BenchArgs) -> Result<ExitCode> {
    if let Some(path) = &a.scenario {
        return bench_whole(
            path,
            a.duration,
            &a.set,
            a.repeat,
            a.out,
            a.keep_runs,
            a.quiet,
        );
    }
    let extras = bench_extras(&a)?;
    let out_dir = a.out.unwrap_or_else(|| rundir::default_dir("bench"));
    let table = bench::run_with(
        &bench::BenchOptions {
            agents: a.agents,
            ticks: a.ticks,
            out_dir: out_dir.clone(),
            quiet: a.quiet,
        },
        &extras,
    )?;
    print!("{table}");
    println!("wrote {}", out_dir.display());
    Ok(ExitCode::SUCCESS)
}

/// The sweep's options beyond sizes and ticks (environment, then flags).
fn bench_extras(a: &BenchArgs) -> Result<bench::BenchExtras> {
    use bench::{BenchExtras, BenchMode, Pin, Transport};
    let mut extras = BenchExtras::from_env()?;
    extras.modes = a
        .modes
        .iter()
        .map(|m| {
            BenchMode::parse(m)
                .with_context(|| format!("--modes: {m:?} is not lockstep or realtime"))
        })
        .collect::<Result<_>>()?;
    extras.transports = a
        .transports
        .iter()
        .map(|t| {
            Transport::parse(t).with_context(|| {
                format!("--transports: {t:?} is not iceoryx2, uds, in-process, zenoh or floor")
            })
        })
        .collect::<Result<_>>()?;
    extras.repeat = a.repeat.unwrap_or(1);
    extras.realtime_ticks = a.realtime_ticks.max(10);
    let pin = &a.pin;
    extras.pin =
        Pin::parse(pin).with_context(|| format!("--pin: {pin:?} is not {}", Pin::NAMES))?;
    Ok(extras)
}

/// `bench --scenario`: whole runs, in-process against lockstep (and
/// lockstep with the trivial law).
fn bench_whole(
    path: &std::path::Path,
    duration: Option<f64>,
    set: &[scenario::Override],
    repeat: Option<usize>,
    out: Option<PathBuf>,
    keep_runs: bool,
    quiet: bool,
) -> Result<ExitCode> {
    use bench::whole;
    let s = load_scenario(path, set, duration)?;
    let repeat = repeat.unwrap_or(3);
    let out_dir = out.unwrap_or_else(|| rundir::default_dir(&format!("bench-{}", s.name)));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    if out_dir.join("whole.json").exists() {
        anyhow::bail!(
            "{} already holds a comparison (whole.json exists); choose another --out",
            out_dir.display()
        );
    }
    let stop = stop_on_signals()?;
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("{a:?}") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    let report = whole::run(
        &whole::WholeOptions {
            scenario: &s,
            command,
            repeat,
            out_dir: out_dir.clone(),
            keep_runs,
            quiet,
        },
        &stop,
    )?;
    let md = whole::write_all(&out_dir, &report)?;
    print!("{md}");
    println!("wrote {}", out_dir.display());
    Ok(if report.identical {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
