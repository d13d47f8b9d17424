//! Defaults of the optional keys: the values of `scenarios/paper.toml`
//! (paper Section 5 plus the design choices of docs/ARCHITECTURE.md); and the limits of the
//! format that keep a run finite and its numbers representable.

use crate::model::{ControlGains, DoGains, ObserverGains, ObserverInit, Runtime, Vec3};

/// Paper Section 5: k_{1,i} = 2, k_{2,i} = 3, γ1 = γ2 = 0.5, m1 = 1, m2 = 2;
/// ε of the regularised sig derivative: our choice.
pub const DEFAULT_CONTROL: ControlGains = ControlGains {
    k1: 2.0,
    k2: 3.0,
    gamma1: 0.5,
    gamma2: 0.5,
    m1: 1.0,
    m2: 2.0,
    sig_eps: 1e-3,
};

/// Design choice (docs/ARCHITECTURE.md): k1 = k2 = 1.5, k3 = 0.2, a1/a2 = 1.5, b1/b2 = 0.5.
pub const DEFAULT_OBSERVER: ObserverGains = ObserverGains {
    k1: 1.5,
    k2: 1.5,
    k3: 0.2,
    a: 1.5,
    b: 0.5,
    init: ObserverInit::OwnPosition,
};

/// Paper Section 5: κ1 = 4, κ2 = 2, κ3 = 3, η1 = η2 = 1.5, η3 = 0.5,
/// n1 = 0.5, n2 = 1.5 (the paper writes η as ω in Section 5).
pub const DEFAULT_DO: DoGains = DoGains {
    kappa1: 4.0,
    kappa2: 2.0,
    kappa3: 3.0,
    eta1: 1.5,
    eta2: 1.5,
    eta3: 0.5,
    n1: 0.5,
    n2: 1.5,
};

/// Design choice (docs/ARCHITECTURE.md): λ1 = λ2 = 1, δ2* = 0.05, |u_j| ≤ 15. `delta1` defaults to the
/// scenario's disturbance bound (not a constant).
pub const DEFAULT_LAMBDA: f64 = 1.0;
pub const DEFAULT_DELTA2: f64 = 0.05;
pub const DEFAULT_U_MAX: f64 = 15.0;
/// Weight ρ_s of the slack s in the relaxed QP `|u - u_n|² + ρ_s s²`.
pub const DEFAULT_SLACK_WEIGHT: f64 = 1e4;
pub const DEFAULT_FOLLOWER_RADIUS: f64 = 1.0;
pub const DEFAULT_RUNTIME: Runtime = Runtime {
    agent_timeout_ticks: 50,
    neighbour_stale_ticks: 100,
    brake_gain: 1.0,
};
pub const DEFAULT_MASS: f64 = 1.0;
pub const DEFAULT_DAMPING: Vec3 = [0.01, 0.01, 0.01];

/// Upper bound on `disturbance.terms_per_axis` for `kind = "random"`.
pub const MAX_RANDOM_TERMS_PER_AXIS: u32 = 64;

/// Shortest tick `scenario.dt` (s): 1 µs.
pub const MIN_DT: f64 = 1e-6;
/// Longest tick `scenario.dt` (s): the runtime is a 1 kHz-class loop.
pub const MAX_DT: f64 = 1.0;
/// Longest simulated time `scenario.duration` (s), about 11.6 days.
pub const MAX_DURATION: f64 = 1e6;
/// Most ticks a run may last, `round(duration / dt)`.
pub const MAX_TICKS: u64 = 1_000_000_000;
/// Most RK4 sub-steps per tick, `scenario.substeps`.
pub const MAX_SUBSTEPS: u32 = 1000;
/// Largest λ·h a follower may have, with λ = K_j/m its damping rate on an
/// axis and h = dt/substeps the RK4 step; classical RK4 is stable on the
/// negative real axis up to λ·h ≈ 2.785 (see `followers::check_rk4`).
pub const MAX_RK4_LAMBDA_H: f64 = 2.5;
