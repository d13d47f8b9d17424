//! The recorder: `trajectory.csv` and the run metrics.
//!
//! The plant is the recorder in the tick protocol; the multi-process `plant`
//! binary and the in-process runner both feed a [`Recorder`] with the same
//! sequence of calls, so `trajectory.csv` is byte-identical given identical
//! inputs (fixed number formats, no hashing, no threads).
//!
//! # `trajectory.csv`
//!
//! Header [`CSV_HEADER`]: `tick,t,agent,px,py,pz,vx,vy,vz,ux,uy,uz,unx,uny,unz,err,h_min,status`
//! (DESIGN.md's columns plus `status`, see [`FollowerStatus`]).
//! One row per follower for every recorded tick k with `k % decimation == 0`.
//!
//! - `agent` is the 1-based follower number of the paper (follower `i` in code is `i + 1`).
//! - `t` and every state, input, error and h are written with 6 decimals
//!   (`{:.6}`: 1 µm for positions, 1 µs for t); `tick` and `agent` as integers.
//! - `u` is the input the plant applies for this report: the report's `u`, or
//!   0 if any component is non-finite (the plant rejects it, see
//!   [`dynamics::Plant::step`]) or if there is no report (dead agent / no command:
//!   the plant applies zero input). `un` is the report's u_n as sent (so NaN
//!   shows as `NaN`), or 0 without a report.
//! - `err` = |p_i − (p_0 + p_i^*)| against the TRUE leader p_0(t).
//! - `h_min` = min over all obstacles of h = |p_i − p_ob|² − d_ob² (32), in m²;
//!   `inf` when the scenario has no obstacles.
//!
//! # Metrics
//!
//! Computed on EVERY call to [`Recorder::record`] (not only on CSV rows) and
//! returned by [`Recorder::finish`] as [`RunMetrics`] (serde, JSON-safe:
//! values that can be undefined are `Option`, serialised as `null`).

use dynamics::obstacles::barrier;
use dynamics::Plant;
use hdrhistogram::Histogram;
use scenario::{Scenario, Vec3};
use serde::{Deserialize, Serialize};
pub use state::FollowerStatus;
use state::{AgentOutput, QpStatus, World, V3};
use std::io::Write;

/// The exact first line of `trajectory.csv` (without the newline).
pub const CSV_HEADER: &str = "tick,t,agent,px,py,pz,vx,vy,vz,ux,uy,uz,unx,uny,unz,err,h_min,status";

/// Tracking error below which the formation counts as settled (m).
pub const TRACKING_SETTLE_M: f64 = 0.1;
/// Distributed-observer error (∞-norm, m and m/s) below which it counts as settled.
pub const OBSERVER_SETTLE: f64 = 0.01;
/// Disturbance-observer error (∞-norm, m/s²) below which it counts as settled.
pub const DO_SETTLE: f64 = 0.05;
/// Largest solve time the histogram tracks (ns, = 1000 s); longer ones are clamped.
const SOLVE_NS_MAX: u64 = 1_000_000_000_000;
/// Target number of samples in [`PlotSeries`].
pub const SERIES_SAMPLES: u64 = 3000;

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Writing `trajectory.csv` failed.
    #[error("cannot write trajectory.csv: {0}")]
    Io(#[from] std::io::Error),
    /// A world or report list does not match the scenario.
    #[error("{what}: expected {expected} entries, got {got}")]
    Shape {
        /// Which list.
        what: &'static str,
        /// Count from the scenario.
        expected: usize,
        /// Count received.
        got: usize,
    },
    /// Ticks must be recorded in strictly increasing order.
    #[error("tick {got} recorded after tick {last}: ticks must strictly increase")]
    TickOrder {
        /// The previous tick.
        last: u64,
        /// The offending tick.
        got: u64,
    },
    /// The solve-time histogram could not be created.
    #[error("cannot create histogram: {0}")]
    Histogram(String),
}

/// "First time a condition holds" and "since when it has held until the end".
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SettleMetric {
    /// First t at which the condition held (null: never).
    pub settle_time_s: Option<f64>,
    /// Start of the final unbroken stretch in which the condition held, up to
    /// and including the last recorded tick (null: it did not hold at the end).
    pub settled_since_s: Option<f64>,
}

/// Safety metrics over every recorded tick.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SafetyMetrics {
    /// min over followers, obstacles and t of h = |p_i − p_ob|² − d_ob² (m²); null without obstacles.
    pub min_h: Option<f64>,
    /// [agent][obstacle] (0-based indices) minimum of h over t (m²); empty if no tick was recorded.
    pub min_h_per_agent_obstacle: Vec<Vec<f64>>,
    /// [agent][obstacle] the first t at which that minimum occurred (s).
    pub min_h_time_s: Vec<Vec<f64>>,
    /// Number of (tick, agent, obstacle) triples with h < 0 (unit: follower-obstacle-ticks).
    pub violations: u64,
    /// Number of ticks at which at least one h < 0.
    pub violating_ticks: u64,
    /// min over follower pairs and t of |p_i − p_j| (m); null with fewer than 2 followers.
    pub min_inter_agent_distance: Option<f64>,
    /// The first t of that minimum (s).
    pub min_inter_agent_time_s: Option<f64>,
    /// The pair of that minimum, 1-based follower numbers.
    pub min_inter_agent_pair: Option<[usize; 2]>,
}

/// Formation-tracking metrics (err against the TRUE leader).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackingMetrics {
    /// First t with max_i err < 0.1 m (null: never).
    pub settle_time_s: Option<f64>,
    /// Start of the final stretch with max_i err < 0.1 m (null: not settled at the end).
    pub settled_since_s: Option<f64>,
    /// max_i err at the last recorded tick (m; NaN errors are left out and counted in
    /// [`RunMetrics::non_finite_values`]).
    pub final_error_m: f64,
    /// max over i and t of err (m).
    pub max_error_m: f64,
    /// First t of that maximum (s).
    pub max_error_time_s: f64,
}

/// QP statistics over every (tick, agent) report.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct QpMetrics {
    /// Reports with a solve attempt (Solved | Relaxed | Failed).
    pub solves: u64,
    /// Reports whose hard QP was infeasible (Relaxed | Failed).
    pub infeasible: u64,
    /// Median solve time over attempted solves (µs; 0 when none).
    pub solve_us_p50: f64,
    /// 99th percentile solve time (µs; 0 when none).
    pub solve_us_p99: f64,
    /// Longest solve time (µs; 0 when none).
    pub solve_us_max: f64,
    /// Reports with [`QpStatus::Disabled`].
    pub disabled: u64,
    /// Reports with [`QpStatus::Skipped`].
    pub skipped: u64,
    /// Reports with [`QpStatus::Solved`].
    pub solved: u64,
    /// Reports with [`QpStatus::Relaxed`].
    pub relaxed: u64,
    /// Reports with [`QpStatus::Failed`].
    pub failed: u64,
    /// (tick, agent) slots without a report.
    pub missing: u64,
}

/// A decimated time series for the figures (every `stride`-th tick,
/// `stride = max(1, scenario.ticks() / 3000)`). Agent/obstacle indices are
/// 0-based. Non-finite values are stored as 0 and counted in
/// [`RunMetrics::non_finite_values`]; missing reports give u = u_n = 0.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PlotSeries {
    /// Sampling stride in ticks.
    pub stride: u64,
    /// Tick of each sample.
    pub tick: Vec<u64>,
    /// t of each sample (s).
    pub t: Vec<f64>,
    /// Leader position p_0 per sample.
    pub leader: Vec<Vec3>,
    /// Formation offsets p_i^* (per agent).
    pub offsets: Vec<Vec3>,
    /// [agent][sample] position p_i.
    pub p: Vec<Vec<Vec3>>,
    /// [agent][sample] tracking error |p_i − (p_0 + p_i^*)| (m).
    pub err: Vec<Vec<f64>>,
    /// [agent][sample] applied input u_i (as in the CSV).
    pub u: Vec<Vec<Vec3>>,
    /// [agent][sample] nominal input u_n.
    pub u_nominal: Vec<Vec<Vec3>>,
    /// [agent][sample] true if any tick since the previous sample had a QP
    /// solve attempt (the safety filter was active; Fig. 4's red areas).
    pub qp_active: Vec<Vec<bool>>,
    /// [agent][obstacle][sample] h (m²).
    pub h: Vec<Vec<Vec<f64>>>,
    /// [obstacle][sample] centre p_ob.
    pub obstacles: Vec<Vec<Vec3>>,
    /// Safety distance d_ob per obstacle.
    pub obstacle_radius: Vec<f64>,
}

/// Everything the recorder measured over a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Number of calls to [`Recorder::record`].
    pub ticks_recorded: u64,
    /// Data rows written to `trajectory.csv`.
    pub rows_written: u64,
    /// t of the last recorded tick (s).
    pub t_last: f64,
    /// Non-finite errors, h values or inputs met (stored as 0 in the series).
    pub non_finite_values: u64,
    /// Obstacle and inter-agent safety.
    pub safety: SafetyMetrics,
    /// Formation tracking.
    pub tracking: TrackingMetrics,
    /// Distributed observer (16): every |χ_i − p_0|∞ < 0.01 and |ς_i − v_0|∞ < 0.01.
    pub observer: SettleMetric,
    /// Disturbance observer (10): every |Θ̂_i − Θ_i(t)|∞ < 0.05.
    pub disturbance_observer: SettleMetric,
    /// Safety QP statistics.
    pub qp: QpMetrics,
    /// Time series for the figures.
    pub series: PlotSeries,
}

#[derive(Debug, Clone, Copy, Default)]
struct Settle {
    first: Option<f64>,
    since: Option<f64>,
}

impl Settle {
    fn update(&mut self, ok: bool, t: f64) {
        if ok {
            self.first.get_or_insert(t);
            self.since.get_or_insert(t);
        } else {
            self.since = None;
        }
    }
    fn metric(&self) -> SettleMetric {
        SettleMetric {
            settle_time_s: self.first,
            settled_since_s: self.since,
        }
    }
}

fn inf_norm(v: &V3) -> f64 {
    // NaN-propagating: a NaN component must not look settled.
    v.iter().fold(0.0f64, |m, c| {
        if c.is_nan() || m.is_nan() {
            f64::NAN
        } else {
            m.max(c.abs())
        }
    })
}

/// Writes `trajectory.csv` and accumulates [`RunMetrics`]; see the module docs.
pub struct Recorder<W: Write> {
    csv: W,
    n: usize,
    n_obs: usize,
    offsets: Vec<V3>,
    decimation: u64,
    last_tick: Option<u64>,
    ticks_recorded: u64,
    rows_written: u64,
    t_last: f64,
    non_finite: u64,
    // safety
    h_scratch: Vec<f64>,
    min_h_ao: Vec<f64>,
    min_h_time: Vec<f64>,
    violations: u64,
    violating_ticks: u64,
    min_pair_d2: f64,
    min_pair_time: f64,
    min_pair: [usize; 2],
    // tracking
    tracking: Settle,
    final_err: f64,
    max_err: f64,
    max_err_time: f64,
    observer: Settle,
    dob: Settle,
    // qp
    qp: QpMetrics,
    solve_ns: Histogram<u64>,
    qp_active_since_sample: Vec<bool>,
    series: PlotSeries,
}

impl<W: Write> Recorder<W> {
    /// A recorder for `scenario`; writes the CSV header to `csv` (pass a
    /// `BufWriter`: rows are written field by field).
    pub fn new(scenario: &Scenario, mut csv: W) -> Result<Self, RecordError> {
        writeln!(csv, "{CSV_HEADER}")?;
        let n = scenario.followers.len();
        let n_obs = scenario.obstacles.len();
        let stride = (scenario.ticks() / SERIES_SAMPLES).max(1);
        let cap = (scenario.ticks() / stride + 2).min(2 * SERIES_SAMPLES + 2) as usize;
        let per_agent = |x: &dyn Fn() -> _| (0..n).map(|_| x()).collect::<Vec<_>>();
        let series = PlotSeries {
            stride,
            tick: Vec::with_capacity(cap),
            t: Vec::with_capacity(cap),
            leader: Vec::with_capacity(cap),
            offsets: scenario.followers.iter().map(|f| f.offset).collect(),
            p: per_agent(&|| Vec::with_capacity(cap)),
            err: (0..n).map(|_| Vec::with_capacity(cap)).collect(),
            u: per_agent(&|| Vec::with_capacity(cap)),
            u_nominal: per_agent(&|| Vec::with_capacity(cap)),
            qp_active: (0..n).map(|_| Vec::with_capacity(cap)).collect(),
            h: (0..n)
                .map(|_| (0..n_obs).map(|_| Vec::with_capacity(cap)).collect())
                .collect(),
            obstacles: (0..n_obs).map(|_| Vec::with_capacity(cap)).collect(),
            obstacle_radius: scenario.obstacles.iter().map(|o| o.radius).collect(),
        };
        let solve_ns = Histogram::<u64>::new_with_bounds(1, SOLVE_NS_MAX, 3)
            .map_err(|e| RecordError::Histogram(e.to_string()))?;
        Ok(Recorder {
            csv,
            n,
            n_obs,
            offsets: scenario
                .followers
                .iter()
                .map(|f| V3::from(f.offset))
                .collect(),
            decimation: u64::from(scenario.decimation.max(1)),
            last_tick: None,
            ticks_recorded: 0,
            rows_written: 0,
            t_last: 0.0,
            non_finite: 0,
            h_scratch: vec![0.0; n_obs],
            min_h_ao: vec![f64::INFINITY; n * n_obs],
            min_h_time: vec![0.0; n * n_obs],
            violations: 0,
            violating_ticks: 0,
            min_pair_d2: f64::INFINITY,
            min_pair_time: 0.0,
            min_pair: [0, 0],
            tracking: Settle::default(),
            final_err: 0.0,
            max_err: 0.0,
            max_err_time: 0.0,
            observer: Settle::default(),
            dob: Settle::default(),
            qp: QpMetrics::default(),
            solve_ns,
            qp_active_since_sample: vec![false; n],
            series,
        })
    }

    /// Record tick k: `world` is the world at tick k (before integrating),
    /// `reports[i]` follower i's report of tick k (`None` = no command this
    /// tick / dead). Updates every metric; writes CSV rows if
    /// `k % decimation == 0`. Ticks must strictly increase between calls.
    pub fn record(
        &mut self,
        world: &World,
        plant: &Plant,
        reports: &[Option<AgentOutput>],
    ) -> Result<(), RecordError> {
        self.record_full(world, plant, reports, None, None)
    }

    /// [`Recorder::record`] with what the plant applied: `applied[i]` is the
    /// input integrated for follower i (its command, or the failsafe's) and
    /// `status[i]` the follower's status (written in the `status` column).
    /// `None` means "the report's u" and "ok".
    pub fn record_full(
        &mut self,
        world: &World,
        plant: &Plant,
        reports: &[Option<AgentOutput>],
        applied: Option<&[V3]>,
        status: Option<&[FollowerStatus]>,
    ) -> Result<(), RecordError> {
        let shape = |what, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(RecordError::Shape {
                    what,
                    expected,
                    got,
                })
            }
        };
        shape("world.followers", self.n, world.followers.len())?;
        shape("world.obstacles", self.n_obs, world.obstacles.len())?;
        shape("reports", self.n, reports.len())?;
        if let Some(last) = self.last_tick {
            if world.tick <= last {
                return Err(RecordError::TickOrder {
                    last,
                    got: world.tick,
                });
            }
        }
        self.last_tick = Some(world.tick);
        self.ticks_recorded += 1;
        let t = world.t;
        self.t_last = t;
        let write_rows = world.tick.is_multiple_of(self.decimation);
        let sample = world.tick.is_multiple_of(self.series.stride);
        if sample {
            self.series.tick.push(world.tick);
            self.series.t.push(t);
            self.series.leader.push(world.leader.p.into());
            for (k, ob) in world.obstacles.iter().enumerate() {
                self.series.obstacles[k].push(ob.p.into());
            }
        }

        let mut max_err = 0.0f64;
        let mut err_nan = false;
        let mut observer_ok = true;
        let mut dob_ok = true;
        let mut any_violation = false;
        // h of the current follower against every obstacle (taken out of
        // `self` so the loop can borrow `self` mutably).
        let mut h_scratch = std::mem::take(&mut self.h_scratch);

        for (i, (f, report)) in world.followers.iter().zip(reports).enumerate() {
            // Tracking error against the TRUE leader.
            let err = (f.p - (world.leader.p + self.offsets[i])).norm();
            if err.is_nan() {
                err_nan = true;
            } else {
                max_err = max_err.max(err);
            }
            if err > self.max_err {
                self.max_err = err;
                self.max_err_time = t;
            }

            // Barriers h (32) against every obstacle.
            let mut h_min = f64::INFINITY;
            let hs = &mut h_scratch[..];
            for (k, ob) in world.obstacles.iter().enumerate() {
                let h = barrier(&f.p, ob);
                hs[k] = h;
                h_min = h_min.min(h);
                let slot = i * self.n_obs + k;
                if h < self.min_h_ao[slot] {
                    self.min_h_ao[slot] = h;
                    self.min_h_time[slot] = t;
                }
                if h < 0.0 {
                    self.violations += 1;
                    any_violation = true;
                }
                if !h.is_finite() {
                    self.non_finite += 1;
                }
            }

            // Observers and QP, from the report.
            let (u, un) = match report {
                Some(r) => {
                    let ok_obs = inf_norm(&(r.chi - world.leader.p)) < OBSERVER_SETTLE
                        && inf_norm(&(r.zeta - world.leader.v)) < OBSERVER_SETTLE;
                    observer_ok &= ok_obs;
                    let theta = plant.disturbance(i, t);
                    dob_ok &= inf_norm(&(r.theta_hat - theta)) < DO_SETTLE;
                    self.count_qp(r);
                    if r.qp.status.attempted() {
                        self.qp_active_since_sample[i] = true;
                    }
                    let u = if r.u.iter().all(|c| c.is_finite()) {
                        r.u
                    } else {
                        self.non_finite += 1;
                        V3::zeros()
                    };
                    (u, r.u_nominal)
                }
                None => {
                    observer_ok = false;
                    dob_ok = false;
                    self.qp.missing += 1;
                    (V3::zeros(), V3::zeros())
                }
            };

            let u = match applied.and_then(|a| a.get(i)) {
                Some(a) if a.iter().all(|c| c.is_finite()) => *a,
                _ => u,
            };
            let st = status
                .and_then(|s| s.get(i))
                .copied()
                .unwrap_or(FollowerStatus::Ok);
            if write_rows {
                writeln!(
                    self.csv,
                    "{},{:.6},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{}",
                    world.tick,
                    t,
                    i + 1,
                    f.p.x,
                    f.p.y,
                    f.p.z,
                    f.v.x,
                    f.v.y,
                    f.v.z,
                    u.x,
                    u.y,
                    u.z,
                    un.x,
                    un.y,
                    un.z,
                    err,
                    h_min,
                    st.as_str()
                )?;
                self.rows_written += 1;
            }

            if sample {
                let mut nf = 0u64;
                let mut fin = |x: f64| {
                    if x.is_finite() {
                        x
                    } else {
                        nf += 1;
                        0.0
                    }
                };
                let s = &mut self.series;
                s.p[i].push([fin(f.p.x), fin(f.p.y), fin(f.p.z)]);
                s.err[i].push(fin(err));
                s.u[i].push(u.into());
                s.u_nominal[i].push([fin(un.x), fin(un.y), fin(un.z)]);
                for (k, &h) in hs.iter().enumerate() {
                    // h non-finite was already counted above.
                    s.h[i][k].push(if h.is_finite() { h } else { 0.0 });
                }
                s.qp_active[i].push(std::mem::take(&mut self.qp_active_since_sample[i]));
                self.non_finite += nf;
            }
        }

        self.h_scratch = h_scratch;
        if any_violation {
            self.violating_ticks += 1;
        }
        for i in 0..self.n {
            for j in (i + 1)..self.n {
                let d2 = (world.followers[i].p - world.followers[j].p).norm_squared();
                if d2 < self.min_pair_d2 {
                    self.min_pair_d2 = d2;
                    self.min_pair_time = t;
                    self.min_pair = [i + 1, j + 1];
                }
            }
        }
        if err_nan {
            self.non_finite += 1;
        }
        // A NaN error never counts as settled; the stored value stays finite
        // (JSON-safe) and the NaN is counted in `non_finite_values`.
        self.final_err = max_err;
        self.tracking
            .update(!err_nan && max_err < TRACKING_SETTLE_M, t);
        self.observer.update(observer_ok, t);
        self.dob.update(dob_ok, t);
        Ok(())
    }

    fn count_qp(&mut self, r: &AgentOutput) {
        match r.qp.status {
            QpStatus::Disabled => self.qp.disabled += 1,
            QpStatus::Skipped => self.qp.skipped += 1,
            QpStatus::Solved => self.qp.solved += 1,
            QpStatus::Relaxed => self.qp.relaxed += 1,
            QpStatus::Failed => self.qp.failed += 1,
        }
        if r.qp.status.attempted() {
            self.qp.solves += 1;
            if r.qp.solve_us.is_finite() && r.qp.solve_us >= 0.0 {
                self.solve_ns
                    .saturating_record((r.qp.solve_us * 1000.0).round() as u64);
            }
        }
        if r.qp.status.infeasible() {
            self.qp.infeasible += 1;
        }
    }

    /// Flush the CSV and return the metrics.
    pub fn finish(mut self) -> Result<RunMetrics, RecordError> {
        self.csv.flush()?;
        let recorded = self.ticks_recorded > 0;
        let grid = |v: &[f64]| -> Vec<Vec<f64>> {
            if recorded && self.n_obs > 0 {
                v.chunks(self.n_obs).map(|c| c.to_vec()).collect()
            } else if recorded {
                vec![Vec::new(); self.n]
            } else {
                Vec::new()
            }
        };
        let min_h = self.min_h_ao.iter().copied().fold(f64::INFINITY, f64::min);
        let mut qp = self.qp;
        if !self.solve_ns.is_empty() {
            qp.solve_us_p50 = self.solve_ns.value_at_quantile(0.5) as f64 / 1000.0;
            qp.solve_us_p99 = self.solve_ns.value_at_quantile(0.99) as f64 / 1000.0;
            qp.solve_us_max = self.solve_ns.max() as f64 / 1000.0;
        }
        let pair_found = self.min_pair_d2.is_finite();
        Ok(RunMetrics {
            ticks_recorded: self.ticks_recorded,
            rows_written: self.rows_written,
            t_last: self.t_last,
            non_finite_values: self.non_finite,
            safety: SafetyMetrics {
                min_h: min_h.is_finite().then_some(min_h),
                min_h_per_agent_obstacle: grid(&self.min_h_ao),
                min_h_time_s: grid(&self.min_h_time),
                violations: self.violations,
                violating_ticks: self.violating_ticks,
                min_inter_agent_distance: pair_found.then(|| self.min_pair_d2.sqrt()),
                min_inter_agent_time_s: pair_found.then_some(self.min_pair_time),
                min_inter_agent_pair: pair_found.then_some(self.min_pair),
            },
            tracking: TrackingMetrics {
                settle_time_s: self.tracking.first,
                settled_since_s: self.tracking.since,
                final_error_m: self.final_err,
                max_error_m: self.max_err,
                max_error_time_s: self.max_err_time,
            },
            observer: self.observer.metric(),
            disturbance_observer: self.dob.metric(),
            qp,
            series: self.series,
        })
    }
}

#[cfg(test)]
mod tests;
