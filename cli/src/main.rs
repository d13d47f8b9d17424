//! `orchestrator`: the command line of safeswarm.
//!
//! Exit status: 0 the run completed (also when agents were killed or
//! crashed during it: those are faults, reported in summary.json); 1 error
//! (bad scenario, I/O, a live command refused, ...); 2 usage error (also
//! an `--out` that is not empty, in use or a symbolic link); 3 the
//! plant process failed; 4 the simulation diverged (a non-finite state;
//! summary.json `diverged`); 130 interrupted (Ctrl-C/SIGTERM).
//!
//! Live control of a running multi-process run from another terminal (RUN
//! is its run directory; followers 1..N; durations `200ms`, `2s`, `30ticks`):
//! `orchestrator kill RUN AGENT`, `restart RUN AGENT`, `stall RUN AGENT 200ms`,
//! `delay RUN FROM TO 30ms [--for 10s]` (TO = `all`: every outgoing link),
//! `drop RUN FROM TO P`, `partition RUN FROM TO`, `status RUN`.

mod bench_cmd;
mod help;
mod hosts;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::{Args, CommandFactory, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use orchestrator::live::{self, Request};
use orchestrator::report::{self, Ending, Percentiles, RunInfo};
use orchestrator::{figures, multiproc, rundir};
use scenario::{Mode, Scenario};
use swarm::record::RunMetrics;

mod introspect;

#[derive(Parser)]
#[command(
    name = "orchestrator",
    version,
    about = "Run safeswarm scenarios",
    after_help = help::TOP.to_string() + help::EXIT_STATUS
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    /// The plant waits for every command: deterministic, as fast as possible.
    Lockstep,
    /// Wall-clock ticks at the scenario's rate; late commands are missed.
    Realtime,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario and write its run directory.
    #[command(after_help = help::UP.to_string() + help::EXIT_STATUS)]
    Up(UpArgs),
    /// Run this host's followers of a run over several hosts (`up --deploy`):
    /// connect to the plant's host, start the agents here, bridge them.
    Join(hosts::JoinArgs),
    /// Measure the per-tick communication cost: iceoryx2 against Unix domain
    /// sockets and in-process threads, side by side, for several swarm sizes.
    #[command(after_help = help::BENCH.to_string() + help::EXIT_STATUS)]
    Bench(bench_cmd::BenchArgs),
    /// One process of a benchmark (started by `bench`, configured on stdin).
    #[command(hide = true)]
    BenchNode,
    /// SIGKILL a follower's agent process of a running run (like `kill -9`).
    #[command(after_help = help::LIVE)]
    Kill {
        /// The run directory.
        run: PathBuf,
        /// Follower 1..N.
        #[arg(value_parser = help::follower)]
        agent: usize,
    },
    /// Start a dead follower's agent again, fresh.
    #[command(after_help = help::LIVE)]
    Restart {
        /// The run directory.
        run: PathBuf,
        /// Follower 1..N.
        #[arg(value_parser = help::follower)]
        agent: usize,
    },
    /// SIGSTOP a follower's agent for a duration, then SIGCONT.
    #[command(after_help = help::LIVE)]
    Stall {
        /// The run directory.
        run: PathBuf,
        /// Follower 1..N.
        #[arg(value_parser = help::follower)]
        agent: usize,
        /// How long: 200ms, 2s, 1m30s or 300ticks.
        #[arg(value_parser = help::span)]
        duration: String,
    },
    /// Deliver the estimates FROM → TO late by DELAY.
    #[command(after_help = help::LIVE)]
    Delay {
        /// The run directory.
        run: PathBuf,
        /// Sending follower 1..N.
        #[arg(value_parser = help::follower)]
        from: usize,
        /// Receiving follower 1..N, or `all` for every outgoing link of FROM.
        #[arg(value_parser = help::link_to)]
        to: help::LinkTo,
        /// How late: 30ms, 1s or 30ticks.
        #[arg(value_parser = help::span)]
        delay: String,
        /// How long (default: to the end of the run): 10s, 500ms, 100ticks.
        #[arg(long = "for", value_parser = help::span)]
        for_: Option<String>,
    },
    /// Lose each estimate FROM → TO with probability P (seeded).
    #[command(after_help = help::LIVE)]
    Drop {
        /// The run directory.
        run: PathBuf,
        /// Sending follower 1..N.
        #[arg(value_parser = help::follower)]
        from: usize,
        /// Receiving follower 1..N, or `all` for every outgoing link of FROM.
        #[arg(value_parser = help::link_to)]
        to: help::LinkTo,
        /// Probability of losing each estimate, 0 to 1.
        #[arg(value_parser = help::probability)]
        probability: f64,
        /// Seed of the drop decisions (the same seed drops the same messages).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// How long (default: to the end of the run): 10s, 500ms, 100ticks.
        #[arg(long = "for", value_parser = help::span)]
        for_: Option<String>,
    },
    /// Cut the link FROM → TO.
    #[command(after_help = help::LIVE)]
    Partition {
        /// The run directory.
        run: PathBuf,
        /// Sending follower 1..N.
        #[arg(value_parser = help::follower)]
        from: usize,
        /// Receiving follower 1..N, or `all` for every outgoing link of FROM.
        #[arg(value_parser = help::link_to)]
        to: help::LinkTo,
        /// How long (default: to the end of the run): 10s, 500ms, 100ticks.
        #[arg(long = "for", value_parser = help::span)]
        for_: Option<String>,
    },
    /// Current tick, who is alive, staleness of each link.
    #[command(after_help = help::LIVE)]
    Status {
        /// The run directory.
        run: PathBuf,
        /// Print the raw JSON reply.
        #[arg(long)]
        json: bool,
    },
    /// The running runs of this user: id, scenario, mode, agents, tick, directory.
    List(introspect::ListArgs),
    /// Print the messages of a running run's topic (read-only subscriber).
    Echo(introspect::EchoArgs),
    /// Message rate and jitter of a running run's topic (read-only subscriber).
    Hz(introspect::HzArgs),
    /// Print a process's log from a run directory (-f: until the run ends).
    Logs(introspect::LogsArgs),
    /// Validate a scenario file and print what it describes.
    #[command(after_help = help::CHECK.to_string() + help::EXIT_STATUS)]
    Check {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Override values as for `up` (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<scenario::Override>,
        /// Print the resolved scenario as TOML, every default filled in
        /// (followers, graph and faults 0-based, as the runtime reads them).
        #[arg(long)]
        print: bool,
    },
    /// Print a shell completion script for bash, zsh, fish, elvish or powershell.
    #[command(after_help = help::COMPLETIONS)]
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
}

// The arguments of `up` (no doc comment here: the subcommand's help is
// the variant's).
#[derive(Args)]
struct UpArgs {
    /// The scenario file (TOML).
    scenario: PathBuf,
    /// Run plant and agents in this one process (the reference).
    #[arg(long)]
    in_process: bool,
    /// Override the scenario's mode (multi-process only).
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// Override the scenario's duration of simulated time: seconds (`30`)
    /// or with a unit (`30s`, `1m30s`, `500ms`); checked as the file's
    /// `scenario.duration` is.
    #[arg(long, value_parser = help::seconds)]
    duration: Option<f64>,
    /// Run directory (default runs/<scenario>-<UTC timestamp>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override one value of the scenario file before validation, e.g.
    /// `--set safety.enabled=false` or `--set followers[2].mass=1.2`
    /// (repeatable). `[N]` counts from 1: followers[2] is follower 2, the
    /// second [[followers]] table.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<scenario::Override>,
    /// Skip the PNG figures.
    #[arg(long)]
    no_figures: bool,
    /// Do not write run.mcap (the scenario's `[output] mcap = false`).
    #[arg(long)]
    no_mcap: bool,
    /// CPU placement (multi-process): free (the kernel's), spread (plant
    /// on CPU 0, agents alternate), blocks (as spread, graph neighbours in
    /// index order side by side), one (all on CPU 0). Default: in realtime
    /// one while the swarm's worst-case compute fits a quarter of a tick
    /// (up to 8 agents at 1 kHz), else spread; in lockstep spread when
    /// every process can have a CPU of its own, else blocks.
    #[arg(long, value_parser = ["free", "spread", "blocks", "one"], conflicts_with = "in_process")]
    pin: Option<String>,
    /// Realtime priority of the run's processes (multi-process), 1 to 98,
    /// or `off` for the normal policy. Lockstep: SCHED_RR for every
    /// process (default 1); realtime: SCHED_FIFO, the plant one above the
    /// agents (default 10). Without the permission the processes fall back
    /// to the normal policy and say so in their logs.
    #[arg(long, value_name = "1-98|off", value_parser = rt_priority, conflicts_with = "in_process")]
    rt_priority: Option<RtPriority>,
    /// Run over several hosts: the deployment file (which followers run on
    /// which host; the others join with `orchestrator join`).
    #[arg(long, value_name = "FILE", conflicts_with = "in_process")]
    deploy: Option<PathBuf>,
    /// With --deploy: the Zenoh endpoint the other hosts connect to
    /// (default tcp/127.0.0.1:7447).
    #[arg(long, value_name = "tcp/HOST:PORT", requires = "deploy")]
    listen: Option<String>,
    /// No progress bar and no summary on the terminal.
    #[arg(long, short)]
    quiet: bool,
}

/// glibc registers a restartable-sequences (rseq) area for every thread,
/// and the kernel rewrites it each time it switches a thread in: 60–90 ns
/// per context switch here (a `sched_yield` ping-pong between two processes
/// on one core: 0.65 → 0.59 µs per switch without it). A lockstep tick
/// switches processes several times per core, so the orchestrator restarts
/// itself once with `glibc.pthread.rseq=0`. The plant and the agents inherit
/// it, and so does the in-process reference (same process), so side-by-side
/// comparisons stay fair. Nothing in this workspace uses rseq
/// (`sched_getcpu` falls back to the vDSO). An explicit
/// `glibc.pthread.rseq` in `GLIBC_TUNABLES` is left as it is.
fn restart_without_rseq() {
    use std::os::unix::process::CommandExt;
    const TUNABLE: &str = "glibc.pthread.rseq";
    let current = std::env::var_os("GLIBC_TUNABLES").unwrap_or_default();
    let Some(current) = current.to_str() else {
        return; // not ours to rewrite
    };
    if current.contains(TUNABLE) {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let value = if current.is_empty() {
        format!("{TUNABLE}=0")
    } else {
        format!("{current}:{TUNABLE}=0")
    };
    let mut args = std::env::args_os();
    let mut cmd = std::process::Command::new(exe);
    if let Some(arg0) = args.next() {
        cmd.arg0(arg0);
    }
    // Returns only if the exec failed: then run as we are.
    let _ = cmd.args(args).env("GLIBC_TUNABLES", value).exec();
}

fn main() -> ExitCode {
    restart_without_rseq();
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        // Output into a pipe that closed (`| head`): the reader had enough.
        Err(e) if help::closed_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            help::print_error(&e);
            ExitCode::from(help::error_status(&e))
        }
    }
}

/// Send a live request and print the answer.
fn live_command(run: &std::path::Path, req: Request, raw: bool) -> Result<ExitCode> {
    let is_status = req == Request::Status;
    let v = live::request(run, &req)?;
    if v["ok"] != true {
        anyhow::bail!("{}", v["error"].as_str().unwrap_or("refused"));
    }
    if raw {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if is_status {
        print!("{}", live::format_status(&v));
    } else {
        println!("{}", v["message"].as_str().unwrap_or("ok"));
    }
    Ok(ExitCode::SUCCESS)
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Kill { run, agent } => live_command(&run, Request::Kill { agent }, false),
        Command::Restart { run, agent } => live_command(&run, Request::Restart { agent }, false),
        Command::Stall {
            run,
            agent,
            duration,
        } => live_command(&run, Request::Stall { agent, duration }, false),
        Command::Delay {
            run,
            from,
            to,
            delay,
            for_,
        } => {
            let to = to.0;
            live_command(
                &run,
                Request::Delay {
                    from,
                    to,
                    delay,
                    for_,
                },
                false,
            )
        }
        Command::Drop {
            run,
            from,
            to,
            probability,
            seed,
            for_,
        } => {
            let to = to.0;
            let req = Request::Drop {
                from,
                to,
                probability,
                seed,
                for_,
            };
            live_command(&run, req, false)
        }
        Command::Partition {
            run,
            from,
            to,
            for_,
        } => live_command(
            &run,
            Request::Partition {
                from,
                to: to.0,
                for_,
            },
            false,
        ),
        Command::Status { run, json } => live_command(&run, Request::Status, json),
        Command::Bench(args) => bench_cmd::bench(args),
        Command::BenchNode => {
            bench::node_main()?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Check {
            scenario,
            set,
            print,
        } => check(&scenario, &set, print),
        Command::Completions { shell } => {
            let mut cmd = Cli::command();
            clap_complete::generate(shell, &mut cmd, "orchestrator", &mut std::io::stdout());
            Ok(ExitCode::SUCCESS)
        }
        Command::Up(args) => up_command(args),
        Command::Join(args) => hosts::join(args, &*stop_on_signals()?),
        Command::List(a) => introspect::list(a),
        Command::Echo(a) => introspect::echo(a),
        Command::Hz(a) => introspect::hz(a),
        Command::Logs(a) => introspect::logs(a),
    }
}

/// `check`: validate a scenario file and describe it (`print`: as the
/// resolved scenario in TOML, the description a comment above it).
fn check(path: &std::path::Path, set: &[scenario::Override], print: bool) -> Result<ExitCode> {
    let s = scenario::load_with(path, set)?;
    println!(
        "{}{}: ok: {} followers, {} obstacles, {} ticks of {} s, leader edges {:?}",
        if print { "# " } else { "" },
        path.display(),
        s.n_followers(),
        s.obstacles.len(),
        s.ticks(),
        s.dt,
        s.graph
            .leader_edges
            .iter()
            .map(|i| i + 1)
            .collect::<Vec<_>>()
    );
    if print {
        print!(
            "{}",
            toml::to_string(&s).context("writing the resolved scenario as TOML")?
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `--rt-priority`: a level, or the normal policy.
#[derive(Debug, Clone, Copy)]
enum RtPriority {
    Off,
    Level(i32),
}

fn rt_priority(text: &str) -> Result<RtPriority, String> {
    match text.trim() {
        "off" => Ok(RtPriority::Off),
        t => match t.parse::<i32>() {
            Ok(p) if (1..=98).contains(&p) => Ok(RtPriority::Level(p)),
            _ => Err(format!("{t:?} is not a priority from 1 to 98 or `off`")),
        },
    }
}

/// The scenario at `path` with its `--set` overrides and then
/// `--duration`, which is the override `scenario.duration` (so the file's
/// rules check it: at least one tick, at most the longest run, the leader
/// and obstacles over the whole of it).
pub(crate) fn load_scenario(
    path: &std::path::Path,
    set: &[scenario::Override],
    duration: Option<f64>,
) -> Result<Scenario> {
    let mut set = set.to_vec();
    if let Some(d) = duration {
        set.push(scenario::Override::given_as(
            format!("--duration {d:?}"),
            "scenario.duration",
            format!("{d:?}"),
        ));
    }
    Ok(scenario::load_with(path, &set)?)
}

/// A flag that SIGINT, SIGTERM and SIGHUP set
/// ([`orchestrator::signals`]), for the life of the command.
pub(crate) fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    orchestrator::signals::StopSignals::register(&stop)
        .context("installing the signal handlers")?
        .keep();
    Ok(stop)
}

/// `up`: check the flags, load the scenario, prepare the run directory, run.
fn up_command(a: UpArgs) -> Result<ExitCode> {
    let placement = match a.pin {
        Some(p) => Some(
            multiproc::Placement::parse(&p)
                .with_context(|| format!("--pin: {p:?} is not {}", multiproc::Placement::NAMES))?,
        ),
        None => None,
    };
    let mut s = load_scenario(&a.scenario, &a.set, a.duration)?;
    s.output.mcap &= !a.no_mcap;
    if let Some(m) = a.mode {
        s.mode = match m {
            ModeArg::Lockstep => Mode::Lockstep,
            ModeArg::Realtime => Mode::Realtime,
        };
    }
    let hosts = hosts::deployment(a.deploy, a.listen, &s)?;
    let default_dir = a.out.is_none();
    let dir = rundir::claim(a.out, &s.name)?;
    introspect::announce(&dir, default_dir, a.quiet)?;
    let seats = Seats {
        placement,
        rt_priority: a.rt_priority,
        hosts,
    };
    up(&s, &dir, a.in_process, seats, !a.no_figures, a.quiet)
}

/// Where and how the processes of a multi-process run are scheduled
/// (`None`: the runtime's defaults), and on which hosts.
#[derive(Debug, Clone)]
struct Seats {
    placement: Option<multiproc::Placement>,
    rt_priority: Option<RtPriority>,
    hosts: Option<ipc_types::BridgeLaunch>,
}

fn progress_bar(total: u64, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} ticks ({per_sec}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

fn up(
    s: &Scenario,
    dir: &std::path::Path,
    in_process: bool,
    seats: Seats,
    with_figures: bool,
    quiet: bool,
) -> Result<ExitCode> {
    let stop = stop_on_signals()?;
    // Its room on disk now: a run that fills the disk still gets its summary.
    let summary_file = report::SummaryFile::reserve(dir, s.n_followers())?;
    let bar = progress_bar(s.ticks(), quiet);
    let (metrics, info) = if in_process {
        up_in_process(s, dir, &bar, &stop)?
    } else {
        up_multi_process(s, dir, seats, with_figures, &bar, &stop)?
    };
    bar.finish_and_clear();
    // `None`: the plant died before its final report (`"metrics": null`).
    let mut summary = report::summary(&metrics, &info)?;
    // A diverged run's series run off to infinity: no figures.
    let diverged = matches!(info.ending, Ending::Diverged(_));
    if let Some(m) = metrics.as_ref().filter(|_| with_figures && !diverged) {
        let spans = fault_spans(&summary);
        if let Err(e) = figures::draw_all(s, m, &spans, &dir.join("figures")) {
            report::add_output_error(&mut summary, format!("figures: {e:#}"));
        }
    }
    // Written before anything is printed, printed whether it could be
    // written or not: the terminal may be all that is left of the summary.
    let written = summary_file.write(&summary);
    if !quiet {
        // A terminal or pipe that cannot take it loses the report, which
        // is in summary.json; the exit status still says how the run ended.
        let _ = std::io::Write::write_all(
            &mut std::io::stdout(),
            report::human(&summary, dir).as_bytes(),
        );
    } else if let Some(why) = summary["failure"].as_str() {
        // Quiet keeps the terminal clear, not the reason a run failed.
        eprintln!("FAILED: {why} (logs: {})", dir.join("logs").display());
    }
    written.context("the summary printed above is not in the run directory")?;
    // Files the run could not write (the summary says which): an I/O error.
    if let Some(e) = summary["output_errors"].as_array().and_then(|a| a.first()) {
        anyhow::bail!("{} (summary.json was written)", e.as_str().unwrap_or("?"));
    }
    Ok(ExitCode::from(info.ending.exit_code()))
}

/// The in-process reference run.
fn up_in_process<'a>(
    s: &'a Scenario,
    dir: &std::path::Path,
    bar: &ProgressBar,
    stop: &Arc<AtomicBool>,
) -> Result<(Option<RunMetrics>, RunInfo<'a>)> {
    let (o, mcap_error) =
        orchestrator::recorded::in_process(s, dir, |done, _| bar.set_position(done), stop)?;
    let ending = match (&o.diverged, o.completed) {
        (Some(d), _) => Ending::Diverged(d.clone()),
        (None, true) => Ending::Completed,
        (None, false) => Ending::Interrupted,
    };
    let mut extra = serde_json::Map::new();
    extra.insert("faults".into(), serde_json::to_value(&o.faults)?);
    extra.insert("events".into(), serde_json::to_value(&o.events)?);
    // The error names the file (its path).
    let output_errors: Vec<String> = mcap_error.into_iter().collect();
    extra.insert("output_errors".into(), serde_json::json!(output_errors));
    extra.insert(
        "rejected_commands".into(),
        serde_json::json!(o.rejected_commands),
    );
    let info = RunInfo {
        scenario: s,
        mode: "in-process",
        ticks_done: o.ticks_done,
        wall_s: o.wall_s,
        ending,
        plant_pid: None,
        agent_pids: vec![],
        missed_ticks: 0,
        latency_us: Percentiles::default(),
        extra,
    };
    Ok((Some(o.metrics), info))
}

/// The multi-process run: one plant and one agent process per follower.
fn up_multi_process<'a>(
    s: &'a Scenario,
    dir: &std::path::Path,
    seats: Seats,
    with_figures: bool,
    bar: &ProgressBar,
    stop: &Arc<AtomicBool>,
) -> Result<(Option<RunMetrics>, RunInfo<'a>)> {
    let mut opts = multiproc::MultiOptions::new(s.mode, dir);
    opts.series = with_figures;
    if seats.placement.is_some() {
        opts.placement = seats.placement;
    }
    match seats.rt_priority {
        None => {}
        Some(RtPriority::Off) => opts.rt_priority = None,
        Some(RtPriority::Level(p)) => opts.rt_priority = Some(p),
    }
    opts.hosts = seats.hosts;
    let b = bar.clone();
    opts.progress = Some(Box::new(move |done, _| b.set_position(done)));
    opts.stop = Some(Arc::clone(stop));
    let o = multiproc::run(s, opts)?;
    let ending = match &o.stop {
        multiproc::StopReason::Completed => Ending::Completed,
        multiproc::StopReason::Interrupted => Ending::Interrupted,
        multiproc::StopReason::ChildFailed(why) => Ending::ChildFailed(why.clone()),
        multiproc::StopReason::PlantDied(why) => Ending::PlantDied(why.clone()),
        multiproc::StopReason::Diverged => match &o.diverged {
            Some(d) => Ending::Diverged(d.clone()),
            None => Ending::ChildFailed("the plant reported a divergence without details".into()),
        },
    };
    let extra = o.summary_extra();
    let mode = match s.mode {
        Mode::Lockstep => "lockstep",
        Mode::Realtime => "realtime",
    };
    let info = RunInfo {
        scenario: s,
        mode,
        ticks_done: o.ticks_done,
        wall_s: o.wall_s,
        ending,
        plant_pid: Some(o.plant_pid),
        agent_pids: o.agent_pids.clone(),
        missed_ticks: o.missed_ticks,
        latency_us: o.latency_us,
        extra,
    };
    Ok((o.metrics, info))
}

/// The faults of `summary.json` as (start, end) spans for the figures.
fn fault_spans(summary: &serde_json::Value) -> Vec<figures::FaultSpan> {
    summary["faults"]
        .as_array()
        .map(|fs| {
            fs.iter()
                .filter_map(|f| Some((f["start_s"].as_f64()?, f["end_s"].as_f64())))
                .collect()
        })
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every argument of every visible command says what it is.
    #[test]
    fn every_argument_has_help() {
        let cli = Cli::command();
        for sub in cli.get_subcommands().filter(|c| !c.is_hide_set()) {
            for arg in sub.get_arguments() {
                let id = arg.get_id().as_str();
                if id == "help" {
                    continue;
                }
                assert!(
                    arg.get_help().is_some(),
                    "{} {id} has no help text",
                    sub.get_name()
                );
            }
        }
    }
}
