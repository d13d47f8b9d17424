//! The paper's distributed controller for one follower, as pure library code
//! (no IPC): fixed-time distributed observer (16), fixed-time sliding-mode
//! disturbance observer (10), fixed-time backstepping law (23)–(25) and the
//! robust ECBF quadratic program (40)–(43).
//!
//! [`Controller::step`] is one tick: plain data in ([`AgentInput`]), plain
//! data out ([`AgentOutput`]).
//!
//! Modules, one per block of the paper:
//! - [`sig`]: sig^a, sign and the regularised derivative of sig^a;
//! - [`distributed_observer`]: (16), bound (17);
//! - [`disturbance_observer`]: (10), bounds (12), (14), (15);
//! - [`formation`]: (23)–(25), bound (29);
//! - [`ecbf`]: (32)–(42) for moving spheres, Theorem 2 pole rule;
//! - [`qp`]: the safety QP (43) with clarabel, fast path and slack fallback;
//! - [`sensing`]: sensing-radius filters;
//! - [`fixtures`]: the paper's Section 5 scenario built in code;
//! - [`trivial`]: a stand-in law for measuring the runtime alone.
//!
//! # One tick ([`Controller::step`])
//!
//! 1. Disturbance observer (10) with v_k and the input u_{k−1} held over the
//!    last tick → Θ̂_k.
//! 2. Distributed observer (16): the sums use the neighbours' estimates from
//!    tick k−1 (= their χ_{j,k}) in the order given, plus the leader's state
//!    when present → χ̇_k, ς̇_k; Euler update to χ_{k+1}, ς_{k+1}.
//! 3. Nominal law (23)–(25) with the pre-update χ_k, ς_k (consistent in time
//!    with p_k, v_k) and ς̇_k → u_n.
//! 4. Safety filter (43) over the sensed obstacles (and peers) → u*.
//!
//! [`AgentOutput::chi`]/[`AgentOutput::zeta`] are the post-update χ_{k+1},
//! ς_{k+1}: what the agent publishes for its neighbours' tick k+1.
//!
//! Robustness: neighbour or leader estimates that are not finite, or come from
//! a follower that is not a graph neighbour, or repeat an id, are dropped from
//! the sums and counted ([`Controller::rejected_inputs`]). A non-finite own
//! state skips the tick (state kept, u = 0, status Failed, counted). Outputs
//! are always finite.

pub mod distributed_observer;
pub mod disturbance_observer;
pub mod ecbf;
pub mod fixtures;
pub mod formation;
pub mod qp;
pub mod sensing;
pub mod sig;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod testsupport;
pub mod trivial;

use scenario::{ControlGains, ObserverInit, Safety, Scenario};
pub use state::{AgentOutput, FollowerState, LeaderState, ObstacleState, QpReport, QpStatus, V3};

use distributed_observer::DistributedObserver;
use disturbance_observer::DisturbanceObserver;
use ecbf::{reciprocal_rows, robust_rows, theorem2_poles, Poles, Row};
use formation::{nominal_law, LawInput};
use qp::{clamp_box, FilterResult, SafetyFilter};

/// A neighbour's latest estimate (χ_j, ς_j) of the leader (from tick k-1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeighbourEstimate {
    /// 0-based follower index of the neighbour.
    pub id: usize,
    pub chi: V3,
    pub zeta: V3,
}

/// Everything an agent sees at tick k.
#[derive(Debug, Clone, Copy)]
pub struct AgentInput<'a> {
    pub tick: u64,
    pub t: f64,
    /// Own measured position and velocity at tick k.
    pub p: V3,
    pub v: V3,
    /// Leader state at tick k, `Some` only with a leader edge (its
    /// acceleration is not used).
    pub leader: Option<LeaderState>,
    /// Live neighbours' estimates from tick k-1 (sorted by id). Missing or
    /// silent neighbours are simply absent: they drop out of the sums.
    pub neighbours: &'a [NeighbourEstimate],
    /// Every obstacle, indexed by id; the controller applies the sensing
    /// radius itself.
    pub obstacles: &'a [ObstacleState],
    /// Every follower (own entry included and skipped), indexed by id, for
    /// follower–follower avoidance; may be empty when that is off.
    pub peers: &'a [FollowerState],
}

/// One tick of a follower's control law: the paper's [`Controller`], or a
/// stand-in (the bench plugs in a trivial one to measure the runtime alone).
pub trait Law {
    /// Compute tick `input.tick`.
    fn step(&mut self, input: &AgentInput<'_>) -> AgentOutput;
}

impl Law for Controller {
    fn step(&mut self, input: &AgentInput<'_>) -> AgentOutput {
        Controller::step(self, input)
    }
}

/// One follower's controller.
#[derive(Debug, Clone)]
pub struct Controller {
    index: usize,
    dt: f64,
    p_star: V3,
    gamma: V3,
    control: ControlGains,
    observer: DistributedObserver,
    dobs: DisturbanceObserver,
    safety: Safety,
    filter: SafetyFilter,
    poles_cfg: Poles,
    /// Poles fixed by Theorem 2 at first sight, sorted by id.
    obstacle_poles: Vec<(usize, Poles)>,
    peer_poles: Vec<(usize, Poles)>,
    /// Graph neighbours of this follower (sorted).
    graph_neighbours: Vec<usize>,
    u_prev: V3,
    /// Tick of the previous step (None before the first).
    last_tick: Option<u64>,
    theta_hat: V3,
    rejected: u64,
    rows: Vec<Row>,
    nb: Vec<(V3, V3)>,
    seen: Vec<bool>,
}

#[inline]
fn finite(v: &V3) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Poles for `id`, computed by Theorem 2 the first time `id` is seen.
fn poles_for(table: &mut Vec<(usize, Poles)>, id: usize, make: impl FnOnce() -> Poles) -> Poles {
    match table.binary_search_by_key(&id, |e| e.0) {
        Ok(k) => table[k].1,
        Err(k) => {
            let p = make();
            table.insert(k, (id, p));
            p
        }
    }
}

impl Controller {
    /// Controller of follower `index` (0-based) of `scenario`.
    ///
    /// # Panics
    /// If `index >= scenario.n_followers()` (a programming error: the caller
    /// chooses the index from the same scenario).
    pub fn new(scenario: &Scenario, index: usize) -> Self {
        assert!(
            index < scenario.n_followers(),
            "follower index {index} out of range (scenario has {})",
            scenario.n_followers()
        );
        let f = &scenario.followers[index];
        let p_star = V3::from(f.offset);
        let gamma = V3::from(f.gamma_diag());
        let (chi0, zeta0) = match scenario.observer.init {
            ObserverInit::OwnPosition => (V3::from(f.p0) - p_star, V3::zeros()),
            ObserverInit::Zero => (V3::zeros(), V3::zeros()),
        };
        let graph_neighbours = scenario.graph.neighbours(index);
        let s = &scenario.safety;
        Self {
            index,
            dt: scenario.dt,
            p_star,
            gamma,
            control: scenario.control,
            observer: DistributedObserver::new(scenario.observer, chi0, zeta0),
            dobs: DisturbanceObserver::new(scenario.disturbance_observer, gamma),
            safety: s.clone(),
            filter: SafetyFilter::new(V3::from(s.u_max), s.slack_weight),
            poles_cfg: Poles {
                lambda1: s.lambda1,
                lambda2: s.lambda2,
            },
            obstacle_poles: Vec::new(),
            peer_poles: Vec::new(),
            seen: vec![false; graph_neighbours.len()],
            graph_neighbours,
            u_prev: V3::zeros(),
            last_tick: None,
            theta_hat: V3::zeros(),
            rejected: 0,
            rows: Vec::with_capacity(2 * (scenario.obstacles.len() + scenario.n_followers())),
            nb: Vec::with_capacity(8),
        }
    }

    /// 0-based follower index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The estimate (χ, ς) this agent currently holds (published to neighbours).
    pub fn estimate(&self) -> (V3, V3) {
        self.observer.estimate()
    }

    /// Current disturbance estimate Θ̂.
    pub fn theta_hat(&self) -> V3 {
        self.theta_hat
    }

    /// Inputs dropped so far: non-finite or unexpected neighbour/leader
    /// estimates, non-finite own states.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// Poles (λ1, λ2) in use for obstacle `id`, once it has been seen.
    pub fn obstacle_poles(&self, id: usize) -> Option<Poles> {
        self.obstacle_poles
            .binary_search_by_key(&id, |e| e.0)
            .ok()
            .map(|k| self.obstacle_poles[k].1)
    }

    /// One tick.
    pub fn step(&mut self, input: &AgentInput<'_>) -> AgentOutput {
        let (chi_now, zeta_now) = self.observer.estimate();
        if !finite(&input.p) || !finite(&input.v) {
            self.rejected += 1;
            self.dobs.forget_sample();
            self.u_prev = V3::zeros();
            return AgentOutput {
                u: V3::zeros(),
                u_nominal: V3::zeros(),
                chi: chi_now,
                zeta: zeta_now,
                theta_hat: self.theta_hat,
                qp: QpReport {
                    status: QpStatus::Failed,
                    solve_us: 0.0,
                    active_rows: 0,
                    rows: 0,
                },
            };
        }

        // 1. Disturbance observer (10). After skipped ticks (a stalled
        // process) the stored velocity sample is not the previous tick's:
        // start the acceleration estimate afresh.
        if self.last_tick.is_some_and(|last| input.tick != last + 1) {
            self.dobs.forget_sample();
        }
        self.last_tick = Some(input.tick);
        self.theta_hat = self.dobs.step(input.v, self.u_prev, self.dt);

        // 2. Distributed observer (16).
        self.nb.clear();
        self.seen.iter_mut().for_each(|s| *s = false);
        for n in input.neighbours {
            let slot = self.graph_neighbours.binary_search(&n.id).ok();
            match slot {
                Some(k) if !self.seen[k] && finite(&n.chi) && finite(&n.zeta) => {
                    self.seen[k] = true;
                    self.nb.push((n.chi, n.zeta));
                }
                _ => self.rejected += 1,
            }
        }
        let leader = match input.leader {
            Some(l) if finite(&l.p) && finite(&l.v) => Some((l.p, l.v)),
            Some(_) => {
                self.rejected += 1;
                None
            }
            None => None,
        };
        let obs = self.observer.step(self.nb.iter().copied(), leader, self.dt);

        // 3. Nominal law (23)–(25).
        let law = nominal_law(
            &self.control,
            &LawInput {
                p: input.p,
                v: input.v,
                p_star: self.p_star,
                chi: obs.chi,
                zeta: obs.zeta,
                zeta_dot: obs.zeta_dot,
                theta_hat: self.theta_hat,
                gamma: self.gamma,
            },
        );
        let u_n = if finite(&law.u_n) {
            law.u_n
        } else {
            V3::zeros()
        };

        // 4. Safety filter (43).
        let result = if self.safety.enabled {
            self.build_rows(input);
            self.filter.filter(&u_n, &self.rows)
        } else {
            FilterResult {
                u: clamp_box(&u_n, &self.filter.u_max()),
                report: QpReport {
                    status: QpStatus::Disabled,
                    solve_us: 0.0,
                    active_rows: 0,
                    rows: 0,
                },
            }
        };
        let u = if finite(&result.u) {
            result.u
        } else {
            clamp_box(&u_n, &self.filter.u_max())
        };
        self.u_prev = u;
        let (chi, zeta) = self.observer.estimate();
        AgentOutput {
            u,
            u_nominal: u_n,
            chi,
            zeta,
            theta_hat: self.theta_hat,
            qp: result.report,
        }
    }

    /// Robust rows (42) for every sensed obstacle (and peer, with
    /// follower avoidance on), in input order.
    fn build_rows(&mut self, input: &AgentInput<'_>) {
        self.rows.clear();
        let (p, v, gamma) = (input.p, input.v, self.gamma);
        let s = &self.safety;
        let cfg = self.poles_cfg;
        for (id, ob) in sensing::sensed_obstacles(&p, input.obstacles, s.sensing_radius) {
            let poles = poles_for(&mut self.obstacle_poles, id, || {
                theorem2_poles(&p, &v, &gamma, ob, cfg)
            });
            self.rows
                .extend(robust_rows(&p, &v, &gamma, ob, poles, s.delta1, s.delta2));
        }
        if s.follower_avoidance {
            for (id, q) in sensing::sensed_peers(&p, input.peers, s.sensing_radius) {
                if id == self.index {
                    continue;
                }
                let sphere = ObstacleState {
                    p: q.p,
                    v: q.v,
                    a: V3::zeros(),
                    radius: s.follower_radius,
                };
                let poles = poles_for(&mut self.peer_poles, id, || {
                    theorem2_poles(&p, &v, &gamma, &sphere, cfg)
                });
                self.rows.extend(reciprocal_rows(
                    &p, &v, &gamma, &sphere, poles, s.delta1, s.delta2,
                ));
            }
        }
    }
}
