//! `orchestrator bench`: communication cost of the tick protocol, measured
//! side by side for iceoryx2 (the runtime itself), Unix domain sockets and
//! in-process threads.
//!
//! The `iceoryx2` row is the runtime's own plant and agent loops (a real
//! multi-process run, [`iox`]) with a trivial law plugged into the agents
//! (`control::trivial::Trivial`), so it measures what users run, minus the
//! controller's cost. The baselines run the same protocol with the same
//! message types over other transports (their own loops: the transport is
//! what differs) — the world ([`ipc_types::WorldMsg`]), the leader (to
//! agents 0 and 1 only), one estimate per agent read by its ring
//! neighbours, one command per agent, a trivial agent:
//!
//! | transport | processes | waits |
//! | --- | --- | --- |
//! | `iceoryx2` | 1 `plant` + n `agent` processes, as `orchestrator up` | the runtime's: `sched_yield` polling for a bounded time, then short naps (`runtime::wait`) |
//! | `uds` | 1 plant + n agents (`orchestrator bench-node`) | blocking `recv`/`ppoll` on `SOCK_SEQPACKET` socket pairs, the same bytes |
//! | `in-process` | threads of this process | crossbeam channels (blocking `recv`) |
//! | `floor` | 1 plant + n agents (`orchestrator bench-node`), no messages | the runtime's waits on one shared page ([`floor`]): the part of a tick no transport avoids |
//!
//! Figures per (transport, mode, swarm size), as percentiles in µs:
//! - round trip: the plant publishes world k → the last command of tick k
//!   is received (CLOCK_MONOTONIC, measured by the plant alone);
//! - link: a neighbour's estimate published (sender's CLOCK_MONOTONIC
//!   stamp) → taken in by the receiving agent at the start of the tick that
//!   uses it;
//! - compute: the agent's step (the runtime: inputs in → estimate sent; the
//!   baselines: the trivial law alone).
//!
//! Lockstep runs as fast as the machine allows; realtime ticks at 1 kHz on
//! the wall clock and counts ticks whose commands missed the next deadline.
//! The baselines exclude warm-up ticks (`SAFESWARM_BENCH_WARMUP`, 1000); the
//! runtime's figures include every tick. Each process measurement has its
//! own iceoryx2 prefix/root, removed afterwards.
//!
//! The CLI sets modes, transports, repeat, realtime ticks and pinning
//! (`orchestrator bench --help`); `--pin blocks` (default) puts the plant on
//! CPU 0 and the agents in contiguous blocks (ring neighbours side by side,
//! as many processes per CPU as `--pin spread`, which alternates them), for
//! every transport alike (the runtime's `Placement`).

mod common;
mod floor;
mod inproc;
mod iox;
pub mod proto;
mod report;
mod spawn;
mod uds;
pub mod whole;

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use hdrhistogram::Histogram;
use orchestrator::multiproc::Placement;
use serde::Serialize;

pub use proto::{BenchMode, Transport};

/// The baselines run under the runtime's own scheduling policy
/// (`runtime::sched`), so that rows differ only in the transport.
fn schedule_like_the_runtime(mode: BenchMode, seat: runtime::sched::Seat) {
    let mode = match mode {
        BenchMode::Lockstep => scenario::Mode::Lockstep,
        BenchMode::Realtime => scenario::Mode::Realtime,
    };
    let p = runtime::sched::default_priority(mode);
    let _ = runtime::sched::apply(
        runtime::sched::policy_for(mode, seat, Some(p)),
        mode == scenario::Mode::Realtime,
    );
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Swarm sizes (number of agents).
    pub agents: Vec<usize>,
    /// Ticks per measurement.
    pub ticks: u64,
    /// Output directory (bench.json, bench.md, bench.png).
    pub out_dir: PathBuf,
    /// Print progress lines.
    pub quiet: bool,
}

/// CPU placement of the benchmark's processes (threads, in-process).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pin {
    /// Let the scheduler place them.
    None,
    /// Plant on CPU 0, agent i on CPU (i+1) mod cpus.
    Spread,
    /// As many processes per CPU as `Spread`, but ring neighbours side by
    /// side: agents 0, 1, … fill CPU 1, then CPU 2, …, then CPU 0 (with the
    /// plant), so most estimate links stay on one core.
    Blocks,
    /// Every process on CPU 0.
    One,
}

impl Pin {
    pub const NAMES: &'static str = "none, spread, blocks or one";

    pub fn parse(s: &str) -> Option<Pin> {
        match s.trim() {
            "none" => Some(Pin::None),
            "spread" => Some(Pin::Spread),
            "blocks" => Some(Pin::Blocks),
            "one" => Some(Pin::One),
            _ => None,
        }
    }

    /// The runtime's placement this stands for.
    pub fn placement(self) -> Placement {
        match self {
            Pin::None => Placement::Free,
            Pin::Spread => Placement::Spread,
            Pin::Blocks => Placement::Blocks,
            Pin::One => Placement::One,
        }
    }

    /// The CPU of process `slot` (0 = the plant, 1 + i = agent i) of a
    /// measurement with `n` agents on a machine with `cpus` CPUs.
    pub fn cpu(self, slot: usize, n: usize, cpus: usize) -> Option<usize> {
        self.placement().cpu(slot, n, cpus)
    }
}

/// Settings the CLI does not expose (yet); see the module docs.
#[derive(Debug, Clone, Serialize)]
pub struct BenchExtras {
    pub modes: Vec<BenchMode>,
    pub transports: Vec<Transport>,
    /// Measurements per (transport, mode, agents); the reported entry is the
    /// one with the median round-trip p50.
    pub repeat: usize,
    /// Ticks of a realtime measurement: min(ticks, this).
    pub realtime_ticks: u64,
    /// Leading ticks excluded: min(this, ticks / 5).
    pub warmup: u64,
    pub pin: Pin,
}

impl Default for BenchExtras {
    fn default() -> Self {
        Self {
            modes: BenchMode::ALL.to_vec(),
            transports: Transport::DEFAULT.to_vec(),
            repeat: 1,
            realtime_ticks: 5000,
            warmup: 1000,
            pin: Pin::Blocks,
        }
    }
}

impl BenchExtras {
    /// Defaults, overridden by the `SAFESWARM_BENCH_*` environment variables.
    pub fn from_env() -> Result<Self> {
        let mut x = Self::default();
        let var = |k: &str| std::env::var(k).ok().filter(|v| !v.trim().is_empty());
        if let Some(v) = var("SAFESWARM_BENCH_MODES") {
            x.modes = v
                .split(',')
                .map(|s| {
                    BenchMode::parse(s).with_context(|| {
                        format!("SAFESWARM_BENCH_MODES: {s:?} is not lockstep or realtime")
                    })
                })
                .collect::<Result<_>>()?;
        }
        if let Some(v) = var("SAFESWARM_BENCH_TRANSPORTS") {
            x.transports = v
                .split(',')
                .map(|s| {
                    Transport::parse(s).with_context(|| {
                        format!("SAFESWARM_BENCH_TRANSPORTS: {s:?} is not one of iceoryx2, uds, in-process, zenoh, floor")
                    })
                })
                .collect::<Result<_>>()?;
        }
        let num = |k: &str, v: String| -> Result<u64> {
            v.trim()
                .parse::<u64>()
                .with_context(|| format!("{k}: {v:?} is not a whole number"))
        };
        if let Some(v) = var("SAFESWARM_BENCH_REPEAT") {
            x.repeat = num("SAFESWARM_BENCH_REPEAT", v)?.clamp(1, 99) as usize;
        }
        if let Some(v) = var("SAFESWARM_BENCH_REALTIME_TICKS") {
            x.realtime_ticks = num("SAFESWARM_BENCH_REALTIME_TICKS", v)?.max(10);
        }
        if let Some(v) = var("SAFESWARM_BENCH_WARMUP") {
            x.warmup = num("SAFESWARM_BENCH_WARMUP", v)?;
        }
        if let Some(v) = var("SAFESWARM_BENCH_PIN") {
            x.pin = Pin::parse(&v)
                .with_context(|| format!("SAFESWARM_BENCH_PIN: {v:?} is not {}", Pin::NAMES))?;
        }
        Ok(x)
    }
}

/// Percentiles of one distribution, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pcts {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
    pub count: u64,
}

impl Pcts {
    fn of(h: &Histogram<u64>) -> Option<Self> {
        if h.is_empty() {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        Some(Pcts {
            p50: us(h.value_at_quantile(0.5)),
            p90: us(h.value_at_quantile(0.9)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
            mean: h.mean() / 1000.0,
            count: h.len(),
        })
    }
}

/// One (transport, mode, agents) measurement.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    pub transport: &'static str,
    pub mode: &'static str,
    pub agents: usize,
    /// Ticks measured (after the warm-up).
    pub ticks: u64,
    pub warmup_ticks: u64,
    /// "ok" or "failed".
    pub status: &'static str,
    pub error: Option<String>,
    pub round_trip_us: Option<Pcts>,
    pub link_us: Option<Pcts>,
    pub compute_us: Option<Pcts>,
    /// Realtime: measured ticks where some command of the tick was not in by the next deadline.
    pub missed_deadlines: u64,
    /// Realtime: ticks the plant started more than one period late.
    pub overruns: u64,
    /// Wall time of the plant's tick loop, s.
    pub loop_wall_s: f64,
    /// Round-trip p50 of every repetition (the entry is the median one).
    pub round_trip_p50_us_runs: Vec<f64>,
    /// Files of the measurement's iceoryx2 prefix/root left after clean-up (must be empty).
    pub leftover_files: Vec<String>,
}

/// Run the benchmark and write its outputs; returns the Markdown table.
pub fn run(opts: &BenchOptions) -> Result<String> {
    run_with(opts, &BenchExtras::from_env()?)
}

/// [`run`] with explicit extra settings.
pub fn run_with(opts: &BenchOptions, x: &BenchExtras) -> Result<String> {
    if opts.agents.is_empty() {
        bail!("--agents: give at least one swarm size");
    }
    if let Some(&n) = opts
        .agents
        .iter()
        .find(|&&n| n == 0 || n > ipc_types::MAX_FOLLOWERS)
    {
        bail!(
            "--agents: {n} agents; the runtime supports 1..={}",
            ipc_types::MAX_FOLLOWERS
        );
    }
    if opts.ticks < 10 {
        bail!(
            "--ticks: {} ticks is too few to measure (at least 10)",
            opts.ticks
        );
    }
    if x.modes.is_empty() || x.transports.is_empty() {
        bail!("nothing to measure (no mode or no transport selected)");
    }
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating {}", opts.out_dir.display()))?;
    let base = ipc_types::root::base_dir();
    let swept = ipc_types::root::sweep_dead_runs(&base).context("removing what dead runs left")?;
    let exe = std::env::current_exe().context("locating the orchestrator executable")?;
    let interrupted = Arc::new(AtomicBool::new(false));
    let signals = orchestrator::signals::StopSignals::register(&interrupted)
        .context("installing the signal handlers")?;
    let started = Instant::now();
    let mut agents = opts.agents.clone();
    agents.sort_unstable();
    agents.dedup();
    let plan: Vec<(usize, BenchMode, Transport)> = agents
        .iter()
        .flat_map(|&n| {
            x.modes
                .iter()
                .flat_map(move |&m| x.transports.iter().map(move |&t| (n, m, t)))
        })
        .collect();
    let mut runs: Vec<Vec<BenchResult>> = vec![Vec::new(); plan.len()];
    let total = plan.len() * x.repeat;
    let mut done = 0;
    let result = (|| -> Result<()> {
        for rep in 0..x.repeat {
            for (slot, &(n, mode, transport)) in plan.iter().enumerate() {
                if interrupted.load(std::sync::atomic::Ordering::Relaxed) {
                    bail!("interrupted");
                }
                let ticks = match mode {
                    BenchMode::Lockstep => opts.ticks,
                    BenchMode::Realtime => opts.ticks.min(x.realtime_ticks),
                };
                let warmup = x.warmup.min(ticks / 5);
                let t = Instant::now();
                let r = spawn::measure(&spawn::Measure {
                    exe: &exe,
                    transport,
                    mode,
                    n,
                    ticks,
                    warmup,
                    pin: x.pin,
                    interrupted: &interrupted,
                });
                done += 1;
                if !opts.quiet {
                    let what = match (&r.round_trip_us, &r.error) {
                        (Some(p), _) => format!(
                            "round trip p50 {:.1} µs, p99 {:.1} µs, max {:.0} µs{}",
                            p.p50,
                            p.p99,
                            p.max,
                            if mode == BenchMode::Realtime {
                                format!(", missed {}", r.missed_deadlines)
                            } else {
                                String::new()
                            }
                        ),
                        (None, Some(e)) => format!("FAILED: {e}"),
                        (None, None) => "no data".into(),
                    };
                    eprintln!(
                        "[{done}/{total}{}] {:<14} {:<8} {:>2} agents: {what} ({:.1} s)",
                        if x.repeat > 1 {
                            format!(" run {}", rep + 1)
                        } else {
                            String::new()
                        },
                        transport.label(),
                        mode.label(),
                        n,
                        t.elapsed().as_secs_f64()
                    );
                }
                runs[slot].push(r);
            }
        }
        Ok(())
    })();
    drop(signals);
    result?;
    let results: Vec<BenchResult> = runs.into_iter().filter_map(median_run).collect();
    let doc = report::Document::new(
        opts,
        x,
        &agents,
        results,
        swept,
        started.elapsed().as_secs_f64(),
    );
    report::write_all(&opts.out_dir, &doc)
}

/// The repetition with the median round-trip p50 (failed runs sort last),
/// carrying every repetition's p50.
fn median_run(mut v: Vec<BenchResult>) -> Option<BenchResult> {
    if v.is_empty() {
        return None;
    }
    let p50s: Vec<f64> = v
        .iter()
        .filter_map(|r| r.round_trip_us.map(|p| p.p50))
        .collect();
    v.sort_by(|a, b| {
        let ka = a.round_trip_us.map(|p| p.p50).unwrap_or(f64::INFINITY);
        let kb = b.round_trip_us.map(|p| p.p50).unwrap_or(f64::INFINITY);
        ka.total_cmp(&kb)
    });
    let ok = v.iter().filter(|r| r.round_trip_us.is_some()).count();
    let pick = if ok == 0 { 0 } else { (ok - 1) / 2 };
    let mut r = v.swap_remove(pick);
    r.round_trip_p50_us_runs = p50s;
    Some(r)
}

/// Entry point of the hidden `bench-node` subcommand: one process of a
/// benchmark (plant or agent role), configured through stdin.
pub fn node_main() -> Result<()> {
    spawn::node_main()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_keeps_spread_counts_and_puts_neighbours_together() {
        // On one CPU nothing is pinned (the runtime's rule).
        assert_eq!(
            (Pin::Blocks.cpu(1, 3, 1), Pin::Spread.cpu(1, 3, 1)),
            (None, None)
        );
        for (n, cpus) in [(1, 2), (4, 2), (16, 2), (32, 2), (64, 2), (5, 3), (16, 4)] {
            let per_cpu = |pin: Pin| {
                let mut c = vec![0; cpus];
                for slot in 0..=n {
                    c[pin.cpu(slot, n, cpus).expect("pinned")] += 1;
                }
                c
            };
            assert_eq!(
                per_cpu(Pin::Blocks),
                per_cpu(Pin::Spread),
                "n={n} cpus={cpus}"
            );
            assert_eq!(
                Pin::Blocks.cpu(0, n, cpus),
                Some(0),
                "the plant is on CPU 0"
            );
            // Contiguous: the CPU of agent i+1 differs from agent i's at
            // most cpus-1 times along the ring.
            let changes = (1..n)
                .filter(|&i| Pin::Blocks.cpu(i, n, cpus) != Pin::Blocks.cpu(i + 1, n, cpus))
                .count();
            assert!(changes < cpus, "n={n} cpus={cpus}: {changes} changes");
        }
        // 4 agents on 2 CPUs: agents 0, 1 on CPU 1; 2, 3 with the plant.
        let cpus: Vec<_> = (1..=4).map(|s| Pin::Blocks.cpu(s, 4, 2)).collect();
        assert_eq!(cpus, [Some(1), Some(1), Some(0), Some(0)]);
        assert_eq!(Pin::parse(" blocks "), Some(Pin::Blocks));
        assert_eq!(Pin::parse("ring"), None);
        assert_eq!(Pin::None.cpu(3, 4, 2), None);
    }

    fn res(p50: Option<f64>) -> BenchResult {
        BenchResult {
            transport: "uds",
            mode: "lockstep",
            agents: 1,
            ticks: 1,
            warmup_ticks: 0,
            status: if p50.is_some() { "ok" } else { "failed" },
            error: None,
            round_trip_us: p50.map(|p| Pcts {
                p50: p,
                p90: p,
                p99: p,
                p999: p,
                max: p,
                mean: p,
                count: 1,
            }),
            link_us: None,
            compute_us: None,
            missed_deadlines: 0,
            overruns: 0,
            loop_wall_s: 0.0,
            round_trip_p50_us_runs: vec![],
            leftover_files: vec![],
        }
    }

    #[test]
    fn the_median_repetition_is_reported() {
        let r = median_run(vec![res(Some(5.0)), res(Some(1.0)), res(Some(3.0))]).unwrap();
        assert_eq!(r.round_trip_us.unwrap().p50, 3.0);
        assert_eq!(r.round_trip_p50_us_runs, vec![5.0, 1.0, 3.0]);
        let r = median_run(vec![res(None), res(Some(2.0))]).unwrap();
        assert_eq!(r.round_trip_us.unwrap().p50, 2.0);
        let r = median_run(vec![res(None)]).unwrap();
        assert_eq!(r.status, "failed");
        assert!(median_run(vec![]).is_none());
    }

    #[test]
    fn extras_parse_from_strings() {
        assert_eq!(Transport::parse("iceoryx2"), Some(Transport::Iceoryx2));
        assert_eq!(Transport::parse("iceoryx2-event"), None);
        assert_eq!(Transport::parse(" uds"), Some(Transport::Uds));
        assert_eq!(Transport::parse("tcp"), None);
        assert_eq!(Transport::parse("zenoh"), Some(Transport::Zenoh));
        assert_eq!(Transport::parse("floor"), Some(Transport::Floor));
        assert!(
            !Transport::DEFAULT.contains(&Transport::Zenoh),
            "on request only"
        );
        assert_eq!(BenchMode::parse("realtime"), Some(BenchMode::Realtime));
        assert_eq!(BenchMode::parse("fast"), None);
    }
}
