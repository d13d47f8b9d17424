//! bench.json, bench.md and bench.png.

use std::path::Path;

use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use serde_json::{json, Value};

use super::proto::{self, BenchMode, Transport};
use super::{BenchExtras, BenchOptions, BenchResult};

/// The machine the numbers came from (no host name).
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cpus: usize,
    pub model: String,
    pub kernel: String,
    pub os: String,
    pub memory_gib: f64,
}

impl Machine {
    pub fn this() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let model = cpuinfo
            .lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
            .unwrap_or_else(|| "unknown".into());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".into());
        let os = std::fs::read_to_string("/etc/os-release")
            .ok()
            .and_then(|s| {
                s.lines().find_map(|l| {
                    l.strip_prefix("PRETTY_NAME=")
                        .map(|v| v.trim_matches('"').to_string())
                })
            })
            .unwrap_or_else(|| "unknown".into());
        let memory_gib = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|s| {
                s.lines().find_map(|l| {
                    l.strip_prefix("MemTotal:")
                        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
                })
            })
            .map(|kb| (kb / (1024.0 * 1024.0) * 10.0).round() / 10.0)
            .unwrap_or(0.0);
        Machine {
            cpus: std::thread::available_parallelism()
                .map(|x| x.get())
                .unwrap_or(1),
            model,
            kernel,
            os,
            memory_gib,
        }
    }

    pub(super) fn one_line(&self) -> String {
        format!(
            "{} vCPU {}, {:.1} GiB, Linux {} ({})",
            self.cpus, self.model, self.memory_gib, self.kernel, self.os
        )
    }
}

/// One target of the issue, evaluated on this run.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub target: String,
    pub measured: Option<f64>,
    pub limit: Option<f64>,
    pub met: Option<bool>,
}

/// Everything bench.json holds.
pub struct Document {
    pub machine: Machine,
    pub command: String,
    pub results: Vec<BenchResult>,
    pub agents: Vec<usize>,
    pub extras: BenchExtras,
    pub ticks: u64,
    pub swept: Vec<String>,
    pub wall_s: f64,
}

impl Document {
    pub fn new(
        opts: &BenchOptions,
        x: &BenchExtras,
        agents: &[usize],
        results: Vec<BenchResult>,
        swept: Vec<String>,
        wall_s: f64,
    ) -> Self {
        let command = std::env::args()
            .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
            .collect::<Vec<_>>()
            .join(" ");
        Self {
            machine: Machine::this(),
            command,
            results,
            agents: agents.to_vec(),
            extras: x.clone(),
            ticks: opts.ticks,
            swept,
            wall_s,
        }
    }

    fn find(&self, t: Transport, m: BenchMode, n: usize) -> Option<&BenchResult> {
        self.results.iter().find(|r| {
            r.transport == t.label() && r.mode == m.label() && r.agents == n && r.status == "ok"
        })
    }

    /// The targets, for the sizes and transports this run measured.
    pub fn checks(&self) -> Vec<Check> {
        let lk = BenchMode::Lockstep;
        let p = |n: usize, t: Transport| self.find(t, lk, n).and_then(|r| r.round_trip_us);
        let mut v = Vec::new();
        let mut push = |target: &str, measured: Option<f64>, limit: Option<f64>, le: bool| {
            let met = match (measured, limit) {
                (Some(m), Some(l)) => Some(if le { m <= l } else { m >= l }),
                _ => None,
            };
            v.push(Check {
                target: target.to_string(),
                measured,
                limit,
                met,
            });
        };
        if self.agents.contains(&4) {
            let i4 = p(4, Transport::Iceoryx2);
            let u4 = p(4, Transport::Uds);
            push(
                "lockstep round-trip p50, 4 agents, iceoryx2 ≤ 10 µs",
                i4.map(|x| x.p50),
                Some(10.0),
                true,
            );
            push(
                "lockstep round-trip p50, 4 agents, iceoryx2 ≤ 1/8 of uds p50",
                i4.map(|x| x.p50),
                u4.map(|x| x.p50 / 8.0),
                true,
            );
            push(
                "lockstep round-trip p99, 4 agents, iceoryx2 ≤ 5 × its p50",
                i4.map(|x| x.p99),
                i4.map(|x| 5.0 * x.p50),
                true,
            );
        }
        if self.agents.contains(&16) {
            push(
                "lockstep round-trip p50, 16 agents, iceoryx2 ≤ 40 µs",
                p(16, Transport::Iceoryx2).map(|x| x.p50),
                Some(40.0),
                true,
            );
        }
        v
    }

    pub fn to_json(&self) -> Value {
        let sizes = proto::payload_sizes();
        let size = |k: &str| sizes.iter().find(|s| s.0 == k).map(|s| s.1).unwrap_or(0);
        let (w, l, e, c) = (
            size("world"),
            size("leader"),
            size("estimate"),
            size("command"),
        );
        let per_tick: Vec<Value> = self
            .agents
            .iter()
            .map(|&n| {
                let links: usize = (0..n).map(|i| proto::neighbours(i, n).len()).sum();
                let leaders = (0..n).filter(|&i| proto::has_leader_edge(i)).count();
                // iceoryx2 writes each sample once into shared memory, every
                // subscriber reads it in place; sockets write one copy per
                // receiver; in-process shares the world behind an Arc.
                let delivered = n * w + leaders * l + n * c + links * e;
                json!({
                    "agents": n,
                    "directed_links": links,
                    "delivered_bytes": delivered,
                    "written_bytes": {
                        "iceoryx2": w + l + n * c + n * e,
                        "uds": delivered,
                        "in-process": w + leaders * l + n * c + links * e,
                    },
                })
            })
            .collect();
        json!({
            "machine": self.machine,
            "command": self.command,
            "results": self.results,
            "payload_bytes": {
                "world": w,
                "leader": l,
                "estimate": e,
                "command": c,
                "per_tick": per_tick,
                "note": "world = ipc_types::WorldMsg at its full fixed size (64 followers, 64 obstacles; the bench fills n followers and 6 obstacles); estimate = ipc_types::EstimateMsg plus an 8-byte send timestamp (bench only)",
            },
            "settings": {
                "ticks_lockstep": self.ticks,
                "ticks_realtime": self.ticks.min(self.extras.realtime_ticks),
                "warmup_ticks": format!("min({}, ticks / 5), excluded from every figure", self.extras.warmup),
                "realtime_period_us": super::spawn::DT_NS as f64 / 1000.0,
                "repeat": self.extras.repeat,
                "pin": self.extras.pin,
                "modes": self.extras.modes.iter().map(|m| m.label()).collect::<Vec<_>>(),
                "transports": self.extras.transports.iter().map(|t| t.label()).collect::<Vec<_>>(),
                "graph": "ring (agent i reads the estimates of i-1 and i+1); agents 0 and 1 have leader edges",
                "agent": "trivial: u = -(p - chi - offset) - (v - zeta), chi/zeta from the leader or the neighbours' mean",
                "iceoryx2_wait": {
                    "lockstep": format!("{:?}", runtime::wait::WaitPolicy::LOCKSTEP),
                    "realtime_agent": format!("{:?}, then the tick bell (ipc_types::bell)", runtime::wait::WaitPolicy::REALTIME_AGENT),
                },
            },
            "definitions": {
                "round_trip_us": "plant publishes world k -> last command of tick k received (CLOCK_MONOTONIC, plant only)",
                "link_us": "estimate published by agent j (its CLOCK_MONOTONIC stamp) -> taken in by neighbour i at the start of i's next tick (where the runtime reads neighbour estimates)",
                "compute_us": "the trivial controller step inside the agent",
                "missed_deadlines": "realtime: measured ticks where some agent's command of that tick was not in by the next deadline",
            },
            "checks": self.checks(),
            "swept_stale_runs": self.swept,
            "wall_s": self.wall_s,
        })
    }

    pub fn markdown(&self) -> String {
        let mut s = String::new();
        s.push_str("# safeswarm bench\n\n");
        s.push_str(&format!("Machine: {}  \n", self.machine.one_line()));
        s.push_str(&format!("Command: `{}`  \n", self.command));
        s.push_str(&format!(
            "Ticks: {} lockstep, {} realtime (1 kHz), warm-up excluded for uds and in-process (the iceoryx2 row is the runtime: every tick); repeat {}; pinning {:?}.\n\n",
            self.ticks,
            self.ticks.min(self.extras.realtime_ticks),
            self.extras.repeat,
            self.extras.pin
        ));
        s.push_str("iceoryx2 = the runtime itself (`plant` and `agent` processes, trivial law). Round trip = plant publishes the world → last command of that tick received. Link = neighbour estimate published → taken in at the receiver's next tick. Compute = the agent's step (iceoryx2: inputs in → estimate sent; the baselines: the law alone). All in µs. `× iceoryx2` = round-trip p50 / iceoryx2's p50 (same mode, same size). floor = the same processes waiting as the runtime's do, with nothing sent and nothing computed (one shared page): what a tick costs this machine whatever the transport; its round trip ends when the last agent is done.\n\n");
        s.push_str("| transport | mode | agents | rt p50 | rt p90 | rt p99 | rt p99.9 | rt max | link p50 | compute p50 | missed | × iceoryx2 |\n");
        s.push_str(
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        );
        let f = |x: f64| {
            if x < 10.0 {
                format!("{x:.2}")
            } else if x < 1000.0 {
                format!("{x:.1}")
            } else {
                format!("{x:.0}")
            }
        };
        let mut rows: Vec<&BenchResult> = self.results.iter().collect();
        let order = |r: &BenchResult| {
            (
                BenchMode::parse(r.mode),
                r.agents,
                Transport::parse(r.transport),
            )
        };
        rows.sort_by_key(|r| order(r));
        for r in rows {
            match r.round_trip_us {
                Some(p) => {
                    let base = Transport::parse(r.transport)
                        .and(BenchMode::parse(r.mode))
                        .and_then(|m| self.find(Transport::Iceoryx2, m, r.agents))
                        .and_then(|b| b.round_trip_us);
                    let ratio = base
                        .filter(|b| b.p50 > 0.0)
                        .map(|b| format!("{:.2}", p.p50 / b.p50))
                        .unwrap_or_else(|| "–".into());
                    s.push_str(&format!(
                        "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                        r.transport,
                        r.mode,
                        r.agents,
                        f(p.p50),
                        f(p.p90),
                        f(p.p99),
                        f(p.p999),
                        f(p.max),
                        r.link_us.map(|x| f(x.p50)).unwrap_or_else(|| "–".into()),
                        r.compute_us.map(|x| f(x.p50)).unwrap_or_else(|| "–".into()),
                        if r.mode == "realtime" {
                            r.missed_deadlines.to_string()
                        } else {
                            "–".into()
                        },
                        ratio
                    ));
                }
                None => s.push_str(&format!(
                    "| {} | {} | {} | failed: {} |||||||||\n",
                    r.transport,
                    r.mode,
                    r.agents,
                    r.error.as_deref().unwrap_or("?").replace('|', "/")
                )),
            }
        }
        let checks = self.checks();
        if !checks.is_empty() {
            s.push_str("\n| target | measured | limit | met |\n| --- | ---: | ---: | --- |\n");
            for c in checks {
                s.push_str(&format!(
                    "| {} | {} | {} | {} |\n",
                    c.target,
                    c.measured.map(f).unwrap_or_else(|| "–".into()),
                    c.limit.map(f).unwrap_or_else(|| "–".into()),
                    match c.met {
                        Some(true) => "yes",
                        Some(false) => "**no**",
                        None => "not measured",
                    }
                ));
            }
        }
        s
    }
}

/// Write bench.json, bench.md and bench.png into `dir`; returns the Markdown.
pub fn write_all(dir: &Path, doc: &Document) -> Result<String> {
    let json = serde_json::to_string_pretty(&doc.to_json()).context("serialising bench.json")?;
    let p = dir.join("bench.json");
    std::fs::write(&p, json + "\n").with_context(|| format!("writing {}", p.display()))?;
    let md = doc.markdown();
    let p = dir.join("bench.md");
    std::fs::write(&p, &md).with_context(|| format!("writing {}", p.display()))?;
    plot(&dir.join("bench.png"), doc).context("drawing bench.png")?;
    Ok(md)
}

use orchestrator::figures::register_font;

fn colour(t: Transport) -> RGBColor {
    match t {
        Transport::Iceoryx2 => RGBColor(0, 114, 189),
        Transport::Uds => RGBColor(217, 83, 25),
        Transport::InProcess => RGBColor(119, 172, 48),
        Transport::Zenoh => RGBColor(126, 47, 142),
        Transport::Floor => RGBColor(90, 90, 90),
    }
}

fn perr<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plotting: {e:?}")
}

/// Round-trip p50 (left) and p99 (right) against swarm size, log–log; one
/// line per transport × mode (realtime dashed).
fn plot(path: &Path, doc: &Document) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (2000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(perr)?;
    let (title_area, body) = root.split_vertically(40);
    title_area
        .titled(
            &format!(
                "safeswarm bench: round trip and missed ticks vs swarm size — {}",
                doc.machine.one_line()
            ),
            ("sans-serif", 18),
        )
        .map_err(perr)?;
    let panels = body.split_evenly((1, 3));
    let ok: Vec<&BenchResult> = doc
        .results
        .iter()
        .filter(|r| r.round_trip_us.is_some())
        .collect();
    let xmax = doc.agents.iter().copied().max().unwrap_or(1).max(2) as f64;
    for (panel, (name, pick)) in panels.iter().zip([
        ("p50", (|p: &super::Pcts| p.p50) as fn(&super::Pcts) -> f64),
        ("p99", |p: &super::Pcts| p.p99),
    ]) {
        let vals: Vec<f64> = ok
            .iter()
            .filter_map(|r| r.round_trip_us.map(|p| pick(&p)))
            .collect();
        let lo = vals.iter().copied().fold(f64::INFINITY, f64::min).max(0.01);
        let hi = vals.iter().copied().fold(0.0, f64::max).max(lo * 10.0);
        let (lo, hi) = if vals.is_empty() {
            (0.1, 1000.0)
        } else {
            (lo / 2.0, hi * 2.0)
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("round trip {name} (µs, log scale)"),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((0.8f64..xmax * 1.25).log_scale(), (lo..hi).log_scale())
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc("agents")
            .y_desc("µs")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| {
                if *y < 1.0 {
                    format!("{y:.2}")
                } else {
                    format!("{y:.0}")
                }
            })
            .draw()
            .map_err(perr)?;
        for m in BenchMode::ALL {
            for t in Transport::ALL {
                let mut pts: Vec<(f64, f64)> = ok
                    .iter()
                    .filter(|r| r.transport == t.label() && r.mode == m.label())
                    .filter_map(|r| r.round_trip_us.map(|p| (r.agents as f64, pick(&p))))
                    .collect();
                if pts.is_empty() {
                    continue;
                }
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                let c = colour(t);
                let label = format!("{} {}", t.label(), m.label());
                let style = c.stroke_width(2);
                let series = match m {
                    BenchMode::Lockstep => chart
                        .draw_series(LineSeries::new(pts.clone(), style))
                        .map_err(perr)?,
                    BenchMode::Realtime => chart
                        .draw_series(DashedLineSeries::new(pts.clone(), 8, 5, style))
                        .map_err(perr)?,
                };
                series.label(label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
                draw_markers(&mut chart, &pts, c)?;
            }
        }
        draw_legend(&mut chart)?;
    }
    if let Some(panel) = panels.get(2) {
        missed_panel(panel, &ok, xmax)?;
    }
    root.present().map_err(perr)?;
    Ok(())
}

/// A chart of the bench figure: log-scaled agents against a log-scaled figure.
type LogChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<
        plotters::coord::combinators::LogCoord<f64>,
        plotters::coord::combinators::LogCoord<f64>,
    >,
>;

/// The legend box of every panel.
fn draw_legend<'a, 'b: 'a>(chart: &mut LogChart<'a, 'b>) -> Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(perr)
}

/// A dot at every measured point of a series.
fn draw_markers(chart: &mut LogChart<'_, '_>, pts: &[(f64, f64)], c: RGBColor) -> Result<()> {
    chart
        .draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 3, c.filled())))
        .map_err(perr)?;
    Ok(())
}

/// Realtime: the share of measured ticks in which some command missed the
/// next deadline, per transport (log scale; a run without a miss is drawn
/// at the panel's floor, 0.001 %).
fn missed_panel(
    panel: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    ok: &[&BenchResult],
    xmax: f64,
) -> Result<()> {
    const FLOOR: f64 = 1e-3;
    let mut chart = ChartBuilder::on(panel)
        .caption(
            "realtime ticks missed (% of ticks, log scale)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (0.8f64..xmax * 1.25).log_scale(),
            (FLOOR..100.0).log_scale(),
        )
        .map_err(perr)?;
    chart
        .configure_mesh()
        .x_desc("agents")
        .y_desc("% of ticks")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y}"))
        .draw()
        .map_err(perr)?;
    for t in Transport::ALL {
        let mut pts: Vec<(f64, f64)> = ok
            .iter()
            .filter(|r| r.transport == t.label() && r.mode == BenchMode::Realtime.label())
            .filter(|r| r.ticks > 0)
            .map(|r| {
                let pct = 100.0 * r.missed_deadlines as f64 / r.ticks as f64;
                (r.agents as f64, pct.max(FLOOR))
            })
            .collect();
        if pts.is_empty() {
            continue;
        }
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let c = colour(t);
        chart
            .draw_series(DashedLineSeries::new(pts.clone(), 8, 5, c.stroke_width(2)))
            .map_err(perr)?
            .label(format!("{} realtime", t.label()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        draw_markers(&mut chart, &pts, c)?;
    }
    draw_legend(&mut chart)?;
    Ok(())
}
