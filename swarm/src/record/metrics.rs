//! The run metrics [`super::Recorder`] accumulates (serde, JSON-safe:
//! values that can be undefined are `Option`, serialised as `null`; every
//! plain float is read with [`state::json::lenient`], so a report holding a
//! non-finite value, written as `null`, still parses).

use scenario::Vec3;
use serde::{Deserialize, Serialize};

#[cfg(doc)]
use super::Recorder;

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
    /// [agent][obstacle] (0-based indices) minimum of h over t (m²); null
    /// when no finite h was met; empty if no tick was recorded.
    pub min_h_per_agent_obstacle: Vec<Vec<Option<f64>>>,
    /// [agent][obstacle] the first t at which that minimum occurred (s).
    pub min_h_time_s: Vec<Vec<Option<f64>>>,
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

/// Formation-tracking metrics (err against the TRUE leader), over the
/// followers whose agent is not dead at that tick (status `dead`: its UAV
/// holds, then brakes to hover, and no longer follows; its `err` is in
/// `trajectory.csv` and in its fault's report).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackingMetrics {
    /// First t with max_i err < 0.1 m (null: never).
    pub settle_time_s: Option<f64>,
    /// Start of the final stretch with max_i err < 0.1 m (null: not settled at the end).
    pub settled_since_s: Option<f64>,
    /// max_i err at the last recorded tick (m; null when some error of that
    /// tick is not finite, see [`RunMetrics::non_finite_rows`], or every
    /// agent was dead).
    pub final_error_m: Option<f64>,
    /// max over i and t of the finite errors (m; null: none).
    pub max_error_m: Option<f64>,
    /// First t of that maximum (s).
    pub max_error_time_s: Option<f64>,
    /// The followers (1-based) whose agent was dead at the last recorded
    /// tick, left out of the final error and the settle times' end.
    #[serde(default)]
    pub dead_at_end: Vec<usize>,
}

/// QP statistics over every (tick, agent) report.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct QpMetrics {
    /// Reports with a solve attempt (Solved | Relaxed | Failed).
    pub solves: u64,
    /// Reports whose hard QP was infeasible (Relaxed | Failed).
    pub infeasible: u64,
    /// Median solve time over attempted solves (µs; 0 when none).
    #[serde(deserialize_with = "state::json::lenient")]
    pub solve_us_p50: f64,
    /// 99th percentile solve time (µs; 0 when none).
    #[serde(deserialize_with = "state::json::lenient")]
    pub solve_us_p99: f64,
    /// Longest solve time (µs; 0 when none).
    #[serde(deserialize_with = "state::json::lenient")]
    pub solve_us_max: f64,
    /// Reports with [`state::QpStatus::Disabled`].
    pub disabled: u64,
    /// Reports with [`state::QpStatus::Skipped`].
    pub skipped: u64,
    /// Reports with [`state::QpStatus::Projected`] (one binding row, closed form).
    #[serde(default)]
    pub projected: u64,
    /// Reports with [`state::QpStatus::Solved`].
    pub solved: u64,
    /// Reports with [`state::QpStatus::Relaxed`].
    pub relaxed: u64,
    /// Reports with [`state::QpStatus::Failed`].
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
    #[serde(deserialize_with = "state::json::lenient")]
    pub t: Vec<f64>,
    /// Leader position p_0 per sample.
    #[serde(deserialize_with = "state::json::lenient")]
    pub leader: Vec<Vec3>,
    /// Formation offsets p_i^* (per agent).
    pub offsets: Vec<Vec3>,
    /// [agent][sample] position p_i.
    #[serde(deserialize_with = "state::json::lenient")]
    pub p: Vec<Vec<Vec3>>,
    /// [agent][sample] tracking error |p_i − (p_0 + p_i^*)| (m).
    #[serde(deserialize_with = "state::json::lenient")]
    pub err: Vec<Vec<f64>>,
    /// [agent][sample] applied input u_i (as in the CSV).
    #[serde(deserialize_with = "state::json::lenient")]
    pub u: Vec<Vec<Vec3>>,
    /// [agent][sample] nominal input u_n.
    #[serde(deserialize_with = "state::json::lenient")]
    pub u_nominal: Vec<Vec<Vec3>>,
    /// [agent][sample] true if any tick since the previous sample had a QP
    /// solve attempt (the safety filter was active; Fig. 4's red areas).
    pub qp_active: Vec<Vec<bool>>,
    /// [agent][obstacle][sample] h (m²).
    #[serde(deserialize_with = "state::json::lenient")]
    pub h: Vec<Vec<Vec<f64>>>,
    /// [obstacle][sample] centre p_ob.
    #[serde(deserialize_with = "state::json::lenient")]
    pub obstacles: Vec<Vec<Vec3>>,
    /// Safety distance d_ob per obstacle.
    #[serde(deserialize_with = "state::json::lenient")]
    pub obstacle_radius: Vec<f64>,
}

/// Everything the recorder measured over a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Number of calls to [`Recorder::record`].
    pub ticks_recorded: u64,
    /// Data rows written to `trajectory.csv`.
    pub rows_written: u64,
    /// `trajectory.csv` stopped early: a write failed (a full disk); the
    /// file holds the rows before `from_tick`, the metrics every tick.
    #[serde(default)]
    pub trajectory_stopped: Option<super::CsvStopped>,
    /// t of the last recorded tick (s).
    #[serde(deserialize_with = "state::json::lenient")]
    pub t_last: f64,
    /// Non-finite errors, h values or inputs met (stored as 0 in the series).
    pub non_finite_values: u64,
    /// (tick, follower) rows whose state, tracking error or some h is not
    /// finite: left out of every minimum, maximum and settle time.
    pub non_finite_rows: u64,
    /// The first tick with such a row.
    pub first_non_finite_tick: Option<u64>,
    /// Obstacle and inter-agent safety.
    pub safety: SafetyMetrics,
    /// Formation tracking.
    pub tracking: TrackingMetrics,
    /// Distributed observer (16): every |χ_i − p_0|∞ < 0.01 and |ς_i − v_0|∞
    /// < 0.01 (every follower whose agent is not dead, as for tracking).
    pub observer: SettleMetric,
    /// Disturbance observer (10): every |Θ̂_i − Θ_i(t)|∞ < 0.05 (likewise).
    pub disturbance_observer: SettleMetric,
    /// Safety QP statistics.
    pub qp: QpMetrics,
    /// Time series for the figures.
    pub series: PlotSeries,
}
