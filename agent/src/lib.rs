//! The paper's distributed controller for one follower, as pure library code
//! (no IPC): fixed-time distributed observer (16), fixed-time sliding-mode
//! disturbance observer (10), fixed-time backstepping law (23)–(25) and the
//! robust ECBF quadratic program (40)–(43).
//!
//! [`Controller::step`] is one tick: plain data in ([`AgentInput`]), plain
//! data out ([`AgentOutput`]).

use nalgebra::Vector3;
use scenario::Scenario;

pub type V3 = Vector3<f64>;

/// The leader's state, seen only by followers with a_i0 = 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderView {
    pub p: V3,
    pub v: V3,
}

/// A neighbour's latest estimate (χ_j, ς_j) of the leader (from tick k-1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeighbourEstimate {
    /// 0-based follower index of the neighbour.
    pub id: usize,
    pub chi: V3,
    pub zeta: V3,
}

/// A sensed obstacle: centre position, velocity, acceleration, safety distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleView {
    /// Index in the scenario (for reporting which row is active).
    pub id: usize,
    pub p: V3,
    pub v: V3,
    pub a: V3,
    pub radius: f64,
}

/// Another follower reported by the plant (for follower–follower avoidance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerView {
    pub id: usize,
    pub p: V3,
    pub v: V3,
}

/// Everything an agent sees at tick k.
#[derive(Debug, Clone, Copy)]
pub struct AgentInput<'a> {
    pub tick: u64,
    pub t: f64,
    /// Own measured position and velocity at tick k.
    pub p: V3,
    pub v: V3,
    /// Leader state at tick k, `Some` only with a leader edge.
    pub leader: Option<LeaderView>,
    /// Live neighbours' estimates from tick k-1 (sorted by id). Missing or
    /// silent neighbours are simply absent: they drop out of the sums.
    pub neighbours: &'a [NeighbourEstimate],
    pub obstacles: &'a [ObstacleView],
    pub peers: &'a [PeerView],
}

/// Outcome of the safety QP in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Filter disabled: u = clamp(u_n, U).
    Disabled,
    /// u_n (clamped to U) already satisfies every row: exact optimum, no solve.
    Skipped,
    /// Hard QP solved to optimality by clarabel.
    Solved,
    /// Hard QP infeasible; the slack-relaxed QP was solved.
    Relaxed,
    /// Both solves failed; fell back to clamp(u_n, U) (never NaN).
    Failed,
}

/// Per-tick diagnostics of the safety filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpReport {
    pub status: QpStatus,
    /// Wall time spent in clarabel (0 when skipped), microseconds.
    pub solve_us: f64,
    /// Number of robust ECBF rows (obstacles + peers) active at the solution.
    pub active_rows: u32,
    /// Total number of robust ECBF rows (two per obstacle/peer) in this tick.
    pub rows: u32,
}

/// What the agent publishes at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentOutput {
    /// Safe input u* (43), inside U, finite.
    pub u: V3,
    /// Nominal input u_n (25).
    pub u_nominal: V3,
    /// Estimate of the leader position/velocity after this tick's update (16).
    pub chi: V3,
    pub zeta: V3,
    /// Disturbance estimate Θ̂ (10).
    pub theta_hat: V3,
    pub qp: QpReport,
}

/// One follower's controller.
#[derive(Debug, Clone)]
pub struct Controller {
    _private: (),
}

impl Controller {
    /// Controller of follower `index` (0-based) of `scenario`.
    pub fn new(scenario: &Scenario, index: usize) -> Self {
        let _ = (scenario, index);
        todo!()
    }

    /// The estimate (χ, ς) this agent currently holds (published to neighbours).
    pub fn estimate(&self) -> (V3, V3) {
        todo!()
    }

    /// One tick.
    pub fn step(&mut self, input: &AgentInput<'_>) -> AgentOutput {
        let _ = input;
        todo!()
    }
}
