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
//! (with a `status` column, see [`FollowerStatus`]).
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
//! Non-finite values never enter a minimum, maximum or settle time: a row
//! whose state, error or some h is not finite is counted in
//! `non_finite_rows` (first one: `first_non_finite_tick`), each non-finite
//! value in `non_finite_values`.
//!
//! The settle metrics (tracking, leader observer, disturbance observer)
//! and the final and largest tracking error are over the followers whose
//! agent is not dead at that tick: a killed agent's UAV holds, then brakes
//! to hover, and no longer follows the leader (its rows stay in
//! `trajectory.csv`, its fault report has its error; a restarted agent
//! counts again from its first tick back). Safety (h, distances) counts
//! every UAV, dead or not: it is still in the air.
//!
//! Rows are written every `decimation` ticks, and always at a tick where a
//! follower's status is `diverged` (the last tick of that run). They reach
//! the file in whole lines, at least once a second of wall time
//! ([`FLUSH_EVERY`]): a killed process leaves whole lines, about a second
//! behind at most. A write that fails (a full disk) stops the file at its
//! last whole line and not the run: every metric still sees every tick,
//! and [`RunMetrics::trajectory_stopped`] says from which tick on the rows
//! are missing.

use dynamics::obstacles::barrier;
use dynamics::Plant;
use hdrhistogram::Histogram;
use scenario::Scenario;
pub use state::FollowerStatus;
use state::{AgentOutput, FollowerState, QpStatus, World, V3};
use std::io::Write;

mod lines;
mod metrics;

use lines::WholeLines;
pub use lines::{cut_torn_row, last_recorded_tick, CsvStopped, CutBack, FLUSH_BYTES, FLUSH_EVERY};

pub use metrics::{
    PlotSeries, QpMetrics, RunMetrics, SafetyMetrics, SettleMetric, TrackingMetrics,
};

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
/// Most samples a [`PlotSeries`] takes (a swarm of up to
/// [`SERIES_VALUES`] / 3000 = 8 followers gets them all).
pub const SERIES_SAMPLES: u64 = 3000;
/// Fewest samples a [`PlotSeries`] takes, however large the swarm.
pub const SERIES_SAMPLES_MIN: u64 = 500;
/// Samples × followers a [`PlotSeries`] may hold. A process run sends the
/// series from the plant to the orchestrator as one JSON report, ~13
/// numbers per follower and sample: 64 followers at 3000 samples made it
/// ~80 MB, whose writing and parsing took longer than a 5 s run's set-up.
pub const SERIES_VALUES: u64 = 8 * SERIES_SAMPLES;

/// Samples per series for a swarm of `followers`: [`SERIES_VALUES`] shared
/// among them, within [`SERIES_SAMPLES_MIN`]..=[`SERIES_SAMPLES`].
pub fn series_samples(followers: usize) -> u64 {
    (SERIES_VALUES / followers.max(1) as u64).clamp(SERIES_SAMPLES_MIN, SERIES_SAMPLES)
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Writing `trajectory.csv`'s header failed (a row that cannot be
    /// written stops the file instead: [`RunMetrics::trajectory_stopped`]).
    #[error("cannot write trajectory.csv: {0}")]
    Io(std::io::Error),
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

impl From<std::io::Error> for RecordError {
    fn from(e: std::io::Error) -> Self {
        RecordError::Io(e)
    }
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

/// The tracking error |p_i − (p_0 + p_i*)| of a follower at `p` with
/// formation offset `offset` against the leader at `leader` (m).
pub fn tracking_error(p: &V3, leader: &V3, offset: &V3) -> f64 {
    (p - (leader + offset)).norm()
}

/// The smallest barrier h (32) of a follower at `p` over `obstacles`
/// (`inf` without obstacles), as the `h_min` column.
pub fn h_min(p: &V3, obstacles: &[state::ObstacleState]) -> f64 {
    obstacles
        .iter()
        .fold(f64::INFINITY, |m, ob| m.min(barrier(p, ob)))
}

/// What one tick adds up over its followers (the settle metrics and the
/// violating-tick count need every follower of the tick).
struct TickTally {
    /// Followers counted in the settle metrics (their agent is not dead).
    counted: usize,
    /// max_i err over the finite errors of the counted followers.
    max_err: f64,
    /// Some counted follower's error is not finite.
    err_bad: bool,
    /// Every counted follower reported and its distributed observer is settled.
    observer_ok: bool,
    /// Every counted follower reported and its disturbance observer is settled.
    dob_ok: bool,
    /// Some h < 0.
    any_violation: bool,
}

impl TickTally {
    fn new() -> Self {
        TickTally {
            counted: 0,
            max_err: 0.0,
            err_bad: false,
            observer_ok: true,
            dob_ok: true,
            any_violation: false,
        }
    }
}

/// One data row of `trajectory.csv` (formats in the module docs).
struct CsvRow<'a> {
    tick: u64,
    t: f64,
    /// 1-based follower number.
    agent: usize,
    f: &'a FollowerState,
    u: V3,
    un: V3,
    err: f64,
    h_min: f64,
    status: FollowerStatus,
}

impl CsvRow<'_> {
    fn write(&self, csv: &mut impl Write) -> std::io::Result<()> {
        let (p, v, u, un) = (&self.f.p, &self.f.v, &self.u, &self.un);
        writeln!(
            csv,
            "{},{:.6},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{}",
            self.tick,
            self.t,
            self.agent,
            p.x,
            p.y,
            p.z,
            v.x,
            v.y,
            v.z,
            u.x,
            u.y,
            u.z,
            un.x,
            un.y,
            un.z,
            self.err,
            self.h_min,
            self.status.as_str()
        )
    }
}

/// Writes `trajectory.csv` and accumulates [`RunMetrics`]; see the module docs.
pub struct Recorder<W: Write + CutBack> {
    csv: WholeLines<W>,
    n: usize,
    n_obs: usize,
    offsets: Vec<V3>,
    decimation: u64,
    last_tick: Option<u64>,
    ticks_recorded: u64,
    t_last: f64,
    non_finite: u64,
    non_finite_rows: u64,
    first_non_finite_tick: Option<u64>,
    // safety
    /// h of the current follower against every obstacle (for the series).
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
    final_err: Option<f64>,
    /// Followers (1-based) whose agent was dead at the last recorded tick.
    dead_at_end: Vec<usize>,
    /// Largest finite error and its first time.
    max_err: Option<(f64, f64)>,
    observer: Settle,
    dob: Settle,
    // qp
    qp: QpMetrics,
    solve_ns: Histogram<u64>,
    qp_active_since_sample: Vec<bool>,
    series: PlotSeries,
    /// Whether the figures' series is kept ([`Recorder::without_series`]).
    sampling: bool,
}

impl<W: Write + CutBack> Recorder<W> {
    /// A recorder for `scenario`; writes the CSV header to `csv` at once.
    /// Pass the file itself: rows are buffered here and reach `csv` in
    /// whole lines only, at least once a second ([`FLUSH_EVERY`]).
    pub fn new(scenario: &Scenario, csv: W) -> Result<Self, RecordError> {
        let mut csv = WholeLines::new(csv);
        csv.header(CSV_HEADER)?;
        let n = scenario.followers.len();
        let n_obs = scenario.obstacles.len();
        let samples = series_samples(n);
        let stride = (scenario.ticks() / samples).max(1);
        let cap = (scenario.ticks() / stride + 2).min(2 * samples + 2) as usize;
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
            t_last: 0.0,
            non_finite: 0,
            non_finite_rows: 0,
            first_non_finite_tick: None,
            h_scratch: vec![0.0; n_obs],
            min_h_ao: vec![f64::INFINITY; n * n_obs],
            min_h_time: vec![0.0; n * n_obs],
            violations: 0,
            violating_ticks: 0,
            min_pair_d2: f64::INFINITY,
            min_pair_time: 0.0,
            min_pair: [0, 0],
            tracking: Settle::default(),
            final_err: None,
            dead_at_end: Vec::new(),
            max_err: None,
            observer: Settle::default(),
            dob: Settle::default(),
            qp: QpMetrics::default(),
            solve_ns,
            qp_active_since_sample: vec![false; n],
            series,
            sampling: true,
        })
    }

    /// A recorder that keeps no figures' series ([`RunMetrics::series`]
    /// stays empty; a run without figures): every other metric and every
    /// row is the same.
    pub fn without_series(mut self) -> Self {
        self.sampling = false;
        let stride = self.series.stride;
        self.series = PlotSeries {
            stride,
            ..PlotSeries::default()
        };
        self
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
        self.begin_tick(world, reports)?;
        let t = world.t;
        // The tick a run diverged is always written (its last).
        let write_rows = (world.tick.is_multiple_of(self.decimation)
            || status.is_some_and(|s| s.contains(&FollowerStatus::Diverged)))
            && self.csv.open();
        let sample = self.sampling && world.tick.is_multiple_of(self.series.stride);
        if sample {
            self.sample_world(world);
        }
        let mut tally = TickTally::new();
        self.dead_at_end.clear();
        for (i, (f, report)) in world.followers.iter().zip(reports).enumerate() {
            let status_i = status.and_then(|s| s.get(i)).copied();
            // A dead agent's UAV (hold, then brake to hover) no longer
            // follows: left out of the swarm's settle metrics.
            let counted = status_i != Some(FollowerStatus::Dead);
            if !counted {
                self.dead_at_end.push(i + 1);
            }
            let err = self.tracking_error(i, f, world, counted.then_some(&mut tally));
            let h_min = self.barriers(i, f, world, &mut tally);
            if !state::finite(&f.p, &f.v)
                || !err.is_finite()
                || self.h_scratch.iter().any(|h| !h.is_finite())
            {
                self.non_finite_rows += 1;
                self.first_non_finite_tick.get_or_insert(world.tick);
            }
            let (u, un) = self.report_inputs(i, report.as_ref(), world, plant, counted, &mut tally);
            let u = match applied.and_then(|a| a.get(i)) {
                Some(a) if a.iter().all(|c| c.is_finite()) => *a,
                _ => u,
            };
            if write_rows {
                let row = CsvRow {
                    tick: world.tick,
                    t,
                    agent: i + 1,
                    f,
                    u,
                    un,
                    err,
                    h_min,
                    status: status_i.unwrap_or(FollowerStatus::Ok),
                };
                row.write(self.csv.row(world.tick))?;
            }
            if sample {
                self.sample_follower(i, f, err, u, un);
            }
        }
        if write_rows {
            self.csv.line_end();
        }
        self.end_tick(world, tally);
        Ok(())
    }

    /// Check the shapes of `world` and `reports` and the tick order, then
    /// count the tick.
    fn begin_tick(
        &mut self,
        world: &World,
        reports: &[Option<AgentOutput>],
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
        self.t_last = world.t;
        Ok(())
    }

    /// The tick's sample of what is not per follower: tick, t, leader, obstacles.
    fn sample_world(&mut self, world: &World) {
        self.series.tick.push(world.tick);
        self.series.t.push(world.t);
        let mut nf = 0u64;
        let mut fin = |v: &V3| {
            v.map(|x| {
                if x.is_finite() {
                    x
                } else {
                    nf += 1;
                    0.0
                }
            })
            .into()
        };
        self.series.leader.push(fin(&world.leader.p));
        for (k, ob) in world.obstacles.iter().enumerate() {
            self.series.obstacles[k].push(fin(&ob.p));
        }
        self.non_finite += nf;
    }

    /// Follower i's tracking error against the TRUE leader; with a
    /// `tally` (a follower counted in the settle metrics) it updates the
    /// run's largest error and the tick's.
    fn tracking_error(
        &mut self,
        i: usize,
        f: &FollowerState,
        world: &World,
        tally: Option<&mut TickTally>,
    ) -> f64 {
        let err = tracking_error(&f.p, &world.leader.p, &self.offsets[i]);
        let Some(tally) = tally else {
            return err;
        };
        tally.counted += 1;
        if !err.is_finite() {
            tally.err_bad = true;
            return err;
        }
        tally.max_err = tally.max_err.max(err);
        if self.max_err.is_none_or(|(m, _)| err > m) {
            self.max_err = Some((err, world.t));
        }
        err
    }

    /// Barriers h (32) of follower i against every obstacle (kept in
    /// `h_scratch` for the series): updates the per-(agent, obstacle) minima,
    /// the violations and the non-finite count. Returns the smallest h
    /// (`inf` without obstacles; NaN if some h is NaN).
    fn barriers(
        &mut self,
        i: usize,
        f: &FollowerState,
        world: &World,
        tally: &mut TickTally,
    ) -> f64 {
        let t = world.t;
        let mut h_min = f64::INFINITY;
        for (k, ob) in world.obstacles.iter().enumerate() {
            let h = barrier(&f.p, ob);
            self.h_scratch[k] = h;
            h_min = h_min.min(h);
            let slot = i * self.n_obs + k;
            if h.is_finite() && h < self.min_h_ao[slot] {
                self.min_h_ao[slot] = h;
                self.min_h_time[slot] = t;
            }
            if h < 0.0 {
                self.violations += 1;
                tally.any_violation = true;
            }
            if !h.is_finite() {
                self.non_finite += 1;
            }
        }
        h_min
    }

    /// Observers and QP from follower i's report (its observers in the
    /// settle metrics when `counted`). Returns (u, u_n) of the report: u
    /// zeroed if non-finite, both zero without a report.
    fn report_inputs(
        &mut self,
        i: usize,
        report: Option<&AgentOutput>,
        world: &World,
        plant: &Plant,
        counted: bool,
        tally: &mut TickTally,
    ) -> (V3, V3) {
        let Some(r) = report else {
            tally.observer_ok &= !counted;
            tally.dob_ok &= !counted;
            self.qp.missing += 1;
            return (V3::zeros(), V3::zeros());
        };
        if counted {
            let ok_obs = inf_norm(&(r.chi - world.leader.p)) < OBSERVER_SETTLE
                && inf_norm(&(r.zeta - world.leader.v)) < OBSERVER_SETTLE;
            tally.observer_ok &= ok_obs;
            let theta = plant.disturbance(i, world.t);
            tally.dob_ok &= inf_norm(&(r.theta_hat - theta)) < DO_SETTLE;
        }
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

    /// Follower i's sample of the series (non-finite values stored as 0 and
    /// counted).
    fn sample_follower(&mut self, i: usize, f: &FollowerState, err: f64, u: V3, un: V3) {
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
        for (k, &h) in self.h_scratch.iter().enumerate() {
            // h non-finite was already counted in `barriers`.
            s.h[i][k].push(if h.is_finite() { h } else { 0.0 });
        }
        s.qp_active[i].push(std::mem::take(&mut self.qp_active_since_sample[i]));
        self.non_finite += nf;
    }

    /// What needs every follower of the tick: violating ticks, the closest
    /// pair, the NaN error count and the settle metrics.
    fn end_tick(&mut self, world: &World, tally: TickTally) {
        let t = world.t;
        if tally.any_violation {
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
        if tally.err_bad {
            self.non_finite += 1;
        }
        // A non-finite error never counts as settled and leaves the tick's
        // error undefined (counted in `non_finite_values`); a tick without
        // a counted follower (every agent dead) has no error and settles
        // nothing.
        let any = tally.counted > 0;
        self.final_err = (any && !tally.err_bad).then_some(tally.max_err);
        self.tracking.update(
            any && !tally.err_bad && tally.max_err < TRACKING_SETTLE_M,
            t,
        );
        self.observer.update(any && tally.observer_ok, t);
        self.dob.update(any && tally.dob_ok, t);
    }

    fn count_qp(&mut self, r: &AgentOutput) {
        match r.qp.status {
            QpStatus::Disabled => self.qp.disabled += 1,
            QpStatus::Skipped => self.qp.skipped += 1,
            QpStatus::Projected => self.qp.projected += 1,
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
        self.csv.write_out();
        let recorded = self.ticks_recorded > 0;
        // Per (agent, obstacle): None without a finite h.
        let grid = |v: &[f64]| -> Vec<Vec<Option<f64>>> {
            if recorded && self.n_obs > 0 {
                v.chunks(self.n_obs)
                    .zip(self.min_h_ao.chunks(self.n_obs))
                    .map(|(c, h)| {
                        c.iter()
                            .zip(h)
                            .map(|(x, h)| h.is_finite().then_some(*x))
                            .collect()
                    })
                    .collect()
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
            rows_written: self.csv.rows_out(),
            trajectory_stopped: self.csv.stopped().cloned(),
            t_last: self.t_last,
            non_finite_values: self.non_finite,
            non_finite_rows: self.non_finite_rows,
            first_non_finite_tick: self.first_non_finite_tick,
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
                max_error_m: self.max_err.map(|(e, _)| e),
                max_error_time_s: self.max_err.map(|(_, t)| t),
                dead_at_end: self.dead_at_end,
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
