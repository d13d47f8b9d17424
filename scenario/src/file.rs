//! The scenario file format (TOML) and its resolution into [`crate::model`].
//!
//! Layout (every table rejects unknown keys; see `scenario/FORMAT.md` for the
//! full reference with units, defaults and the rules checked):
//!
//! ```toml
//! [scenario]            # name, dt, duration, mode = "lockstep"|"realtime",
//!                       # decimation = 1, substeps = 1, seed = 0
//! [leader]              # kind = "helix"             center, radius, omega, phase = 0, z0 = 0, climb_rate = 0
//!                       #      | "constant_velocity" p0 = [0,0,0], velocity
//!                       #      | "waypoints"         points = [[x,y,z], ...], times = [0, ...]
//! [[followers]]         # p0, v0 = [0,0,0], offset, mass = 1, damping = [0.01, 0.01, 0.01]
//! [graph]               # leader_edges = [1, 2], edges = [[1, 3], [2, 3]]   (1-based, paper numbering)
//! [[obstacles]]         # center = [x,y,z] | position = [[cx..], [cy..], [cz..]] (polynomial in t); radius
//! [disturbance]         # kind = "none" | "sinusoids" (+ [[disturbance.terms]] axis, amplitude, omega,
//!                       # phase = 0, follower_phase = 0) | "random" (seed, terms_per_axis,
//!                       # amplitude_max, omega_max)
//! [control]             # k1, k2, gamma1, gamma2, m1, m2, sig_eps            (23), (25)
//! [observer]            # k1, k2, k3, a, b, init = "own_position" | "zero"   (16)
//! [disturbance_observer]# kappa1..3, eta1..3, n1, n2                         (10)
//! [safety]              # enabled, lambda1, lambda2, delta1, delta2, u_max, slack_weight,
//!                       # follower_avoidance, follower_radius, sensing_radius   (32)-(43)
//! [runtime]             # agent_timeout_ticks, neighbour_stale_ticks
//! ```
//!
//! The gain tables and `[safety]`/`[runtime]` may be omitted key by key; the
//! defaults are the set of `scenarios/paper.toml` (paper Section 5 plus the
//! choices of DESIGN.md), see the `DEFAULT_*` constants.
//!
//! Loading runs in four passes, each of which can stop with an error naming
//! `FILE:LINE:COLUMN: FIELD`:
//! 1. `toml_edit` parses the text keeping spans (malformed TOML → `Syntax`);
//! 2. `toml` deserialises it into the private structs below with
//!    `deny_unknown_fields` (unknown keys, wrong types, missing keys → `Syntax`;
//!    the error's byte span is mapped back to a key path with `toml_edit`);
//! 3. every float in the document must be finite (TOML allows `nan`, `inf`);
//! 4. resolution into [`Scenario`] with the semantic checks of the paper's
//!    lemmas and of the geometry (→ `Invalid`), each reported at the key path
//!    it concerns (or at its nearest present parent when the value is a
//!    default).

use std::collections::{BTreeSet, VecDeque};
use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use serde::Deserialize;
use toml_edit::{Item, Value};

use crate::locate::{join_path, line_col, locate, path_at, split_path, Seg};
use crate::model::*;
use crate::{ScenarioError, MAX_FOLLOWERS, MAX_OBSTACLES};

// ---------------------------------------------------------------------------
// Defaults (the values of scenarios/paper.toml)
// ---------------------------------------------------------------------------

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

/// DESIGN.md: k1 = k2 = 1.5, k3 = 0.2, a1/a2 = 1.5, b1/b2 = 0.5.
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

/// DESIGN.md: λ1 = λ2 = 1, δ2* = 0.05, |u_j| ≤ 15. `delta1` defaults to the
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

// ---------------------------------------------------------------------------
// File schema
// ---------------------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileScenario {
    scenario: ScenarioSection,
    leader: LeaderSection,
    #[serde(default)]
    followers: Vec<FollowerSection>,
    #[serde(default)]
    graph: GraphSection,
    #[serde(default)]
    obstacles: Vec<ObstacleSection>,
    #[serde(default)]
    disturbance: Option<DisturbanceSection>,
    #[serde(default)]
    control: ControlSection,
    #[serde(default)]
    observer: ObserverSection,
    #[serde(default)]
    disturbance_observer: DoSection,
    #[serde(default)]
    safety: SafetySection,
    #[serde(default)]
    runtime: RuntimeSection,
    #[serde(default)]
    faults: Vec<crate::faults::FaultSection>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioSection {
    name: String,
    dt: f64,
    duration: f64,
    #[serde(default)]
    mode: Option<FileMode>,
    #[serde(default)]
    decimation: Option<u32>,
    #[serde(default)]
    substeps: Option<u32>,
    #[serde(default)]
    seed: Option<u64>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum FileMode {
    Lockstep,
    Realtime,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum LeaderKind {
    Helix,
    ConstantVelocity,
    Waypoints,
}

/// Flat on purpose (not a serde-tagged enum): every key keeps its own span,
/// and a key that belongs to another kind gets a precise error.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LeaderSection {
    kind: LeaderKind,
    center: Option<[f64; 2]>,
    radius: Option<f64>,
    omega: Option<f64>,
    phase: Option<f64>,
    z0: Option<f64>,
    climb_rate: Option<f64>,
    p0: Option<Vec3>,
    velocity: Option<Vec3>,
    points: Option<Vec<Vec3>>,
    times: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FollowerSection {
    p0: Vec3,
    #[serde(default)]
    v0: Option<Vec3>,
    offset: Vec3,
    #[serde(default)]
    mass: Option<f64>,
    #[serde(default)]
    damping: Option<Vec3>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct GraphSection {
    #[serde(default)]
    leader_edges: Vec<usize>,
    #[serde(default)]
    edges: Vec<[usize; 2]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObstacleSection {
    center: Option<Vec3>,
    position: Option<[Vec<f64>; 3]>,
    radius: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum DisturbanceKind {
    None,
    Sinusoids,
    Random,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DisturbanceSection {
    kind: DisturbanceKind,
    terms: Option<Vec<TermSection>>,
    seed: Option<u64>,
    terms_per_axis: Option<u32>,
    amplitude_max: Option<ScalarOrVec3>,
    omega_max: Option<ScalarOrVec3>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Axis {
    X,
    Y,
    Z,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TermSection {
    axis: Axis,
    amplitude: f64,
    omega: f64,
    #[serde(default)]
    phase: Option<f64>,
    #[serde(default)]
    follower_phase: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ControlSection {
    k1: Option<f64>,
    k2: Option<f64>,
    gamma1: Option<f64>,
    gamma2: Option<f64>,
    m1: Option<f64>,
    m2: Option<f64>,
    sig_eps: Option<f64>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum FileObserverInit {
    OwnPosition,
    Zero,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObserverSection {
    k1: Option<f64>,
    k2: Option<f64>,
    k3: Option<f64>,
    a: Option<f64>,
    b: Option<f64>,
    init: Option<FileObserverInit>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DoSection {
    kappa1: Option<f64>,
    kappa2: Option<f64>,
    kappa3: Option<f64>,
    eta1: Option<f64>,
    eta2: Option<f64>,
    eta3: Option<f64>,
    n1: Option<f64>,
    n2: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SafetySection {
    enabled: Option<bool>,
    lambda1: Option<f64>,
    lambda2: Option<f64>,
    delta1: Option<f64>,
    delta2: Option<f64>,
    u_max: Option<ScalarOrVec3>,
    slack_weight: Option<f64>,
    follower_avoidance: Option<bool>,
    follower_radius: Option<f64>,
    sensing_radius: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuntimeSection {
    agent_timeout_ticks: Option<u32>,
    neighbour_stale_ticks: Option<u32>,
    brake_gain: Option<f64>,
}

/// `x = 15` (same on every axis) or `x = [15, 15, 10]`.
#[derive(Debug, Clone, Copy)]
struct ScalarOrVec3(Vec3);

impl<'de> Deserialize<'de> for ScalarOrVec3 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = ScalarOrVec3;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number or an array of 3 numbers")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
                Ok(ScalarOrVec3([v; 3]))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
                Ok(ScalarOrVec3([v as f64; 3]))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
                Ok(ScalarOrVec3([v as f64; 3]))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Self::Value, A::Error> {
                let mut out = [0.0; 3];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = a
                        .next_element::<f64>()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                if a.next_element::<f64>()?.is_some() {
                    return Err(serde::de::Error::invalid_length(4, &self));
                }
                Ok(ScalarOrVec3(out))
            }
        }
        d.deserialize_any(V)
    }
}

// ---------------------------------------------------------------------------
// Error context
// ---------------------------------------------------------------------------

pub(crate) struct Ctx<'a> {
    text: &'a str,
    origin: &'a str,
    doc: &'a Item,
}

#[derive(Clone, Copy)]
enum Kind {
    Syntax,
    Invalid,
}

impl Ctx<'_> {
    fn error_at(&self, kind: Kind, offset: usize, field: String, message: String) -> ScenarioError {
        let (line, column) = line_col(self.text, offset);
        let file = self.origin.to_string();
        match kind {
            Kind::Syntax => ScenarioError::Syntax {
                file,
                line,
                column,
                field,
                message,
            },
            Kind::Invalid => ScenarioError::Invalid {
                file,
                line,
                column,
                field,
                message,
            },
        }
    }

    /// An error about the value at `path`, located at that key (or at its
    /// nearest present parent, noting that the value is the default).
    fn at(&self, kind: Kind, path: &str, message: impl Into<String>) -> ScenarioError {
        let segs = split_path(path);
        let (span, exact) = locate(self.doc, &segs);
        let mut message = message.into();
        if !exact {
            message.push_str(" (not set in the file: this is the default)");
        }
        self.error_at(kind, span.start, path.to_string(), message)
    }

    pub(crate) fn invalid(&self, path: &str, message: impl Into<String>) -> ScenarioError {
        self.at(Kind::Invalid, path, message)
    }

    /// An error about a whole table or array element that is present (no
    /// "default" note).
    pub(crate) fn invalid_here(&self, path: &str, message: impl Into<String>) -> ScenarioError {
        let (span, _) = locate(self.doc, &split_path(path));
        self.error_at(Kind::Invalid, span.start, path.to_string(), message.into())
    }

    pub(crate) fn syntax(&self, path: &str, message: impl Into<String>) -> ScenarioError {
        let (span, _) = locate(self.doc, &split_path(path));
        self.error_at(Kind::Syntax, span.start, path.to_string(), message.into())
    }

    fn positive(&self, path: &str, v: f64, why: &str) -> Result<f64, ScenarioError> {
        if v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(path, format!("must be > 0 ({why}); got {}", num(v))))
        }
    }

    fn non_negative(&self, path: &str, v: f64, why: &str) -> Result<f64, ScenarioError> {
        if v >= 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(path, format!("must be ≥ 0 ({why}); got {}", num(v))))
        }
    }
}

/// Compact number formatting for messages (up to 6 significant digits).
pub(crate) fn num(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let mag = x.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        let e = format!("{x:.5e}");
        let (mantissa, exp) = e.split_once('e').unwrap_or((e.as_str(), "0"));
        let mantissa = if mantissa.contains('.') {
            mantissa.trim_end_matches('0').trim_end_matches('.')
        } else {
            mantissa
        };
        return format!("{mantissa}e{exp}");
    }
    let decimals = (5 - mag).max(0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn vec_str(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| num(*x)).collect();
    format!("[{}]", parts.join(", "))
}

// ---------------------------------------------------------------------------
// Entry point
// ---------------------------------------------------------------------------

/// Parse and validate; see the module documentation for the passes.
pub(crate) fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
    // Pass 1: syntax, with spans.
    let doc = match toml_edit::Document::parse(text) {
        Ok(d) => d,
        Err(e) => {
            let offset = e.span().map_or(0, |s| s.start);
            let (line, column) = line_col(text, offset);
            return Err(ScenarioError::Syntax {
                file: origin.to_string(),
                line,
                column,
                field: "toml".to_string(),
                message: format!("malformed TOML: {}", e.message().trim()),
            });
        }
    };
    let ctx = Ctx {
        text,
        origin,
        doc: doc.as_item(),
    };

    // Pass 2: schema.
    let file: FileScenario = toml::from_str(text).map_err(|e| schema_error(&ctx, &e))?;

    // Pass 3: finite numbers.
    check_finite(&ctx, ctx.doc, &mut Vec::new())?;

    // Pass 4: resolve and check.
    resolve(&ctx, file)
}

fn schema_error(ctx: &Ctx<'_>, e: &toml::de::Error) -> ScenarioError {
    let message = e.message().trim().to_string();
    let offset = e.span().map_or(0, |s| s.start);
    let mut path = match e.span() {
        // `toml` gives the root table the span 0..0 (a table's own span is
        // never empty); a span covering the whole text is the root as well.
        Some(s) if s.start == 0 && (s.end == 0 || s.end >= ctx.text.len()) => Vec::new(),
        Some(_) => path_at(ctx.doc, offset),
        None => Vec::new(),
    };
    // "missing field `x`": the span is the table that lacks it.
    if let Some(rest) = message.strip_prefix("missing field `") {
        if let Some(name) = rest.split('`').next() {
            path.push(Seg::Key(name.to_string()));
        }
    }
    let field = if path.is_empty() {
        "(top level)".to_string()
    } else {
        join_path(&path)
    };
    ctx.error_at(Kind::Syntax, offset, field, message)
}

/// TOML allows `nan` and `inf`; no value of a scenario may be non-finite.
fn check_finite(ctx: &Ctx<'_>, item: &Item, path: &mut Vec<Seg>) -> Result<(), ScenarioError> {
    if let Item::Value(Value::Float(f)) = item {
        let v = *f.value();
        if !v.is_finite() {
            return Err(ctx.invalid(
                &join_path(path),
                format!("must be a finite number, found {v}"),
            ));
        }
    }
    if let Some(t) = item.as_table_like() {
        let keys: Vec<String> = t.iter().map(|(k, _)| k.to_string()).collect();
        for k in keys {
            if let Some(child) = t.get(&k) {
                path.push(Seg::Key(k));
                check_finite(ctx, child, path)?;
                path.pop();
            }
        }
    }
    let len = match item {
        Item::ArrayOfTables(a) => a.len(),
        Item::Value(Value::Array(a)) => a.len(),
        _ => 0,
    };
    for i in 0..len {
        if let Some(child) = item.get(i) {
            path.push(Seg::Index(i));
            check_finite(ctx, child, path)?;
            path.pop();
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Resolution
// ---------------------------------------------------------------------------

fn resolve(ctx: &Ctx<'_>, f: FileScenario) -> Result<Scenario, ScenarioError> {
    // [scenario]
    let s = &f.scenario;
    if s.name.is_empty()
        || s.name.starts_with('.')
        || !s
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
    {
        return Err(ctx.invalid(
            "scenario.name",
            format!(
                "must be a non-empty name of letters, digits, '_', '-', '.' (not starting with '.'), \
                 usable as a directory name; got {:?}",
                s.name
            ),
        ));
    }
    let dt = ctx.positive("scenario.dt", s.dt, "tick length in seconds")?;
    let duration = ctx.positive("scenario.duration", s.duration, "simulated time in seconds")?;
    if duration < dt {
        return Err(ctx.invalid(
            "scenario.duration",
            format!(
                "must be at least one tick (duration ≥ dt); got duration = {}, dt = {}",
                num(duration),
                num(dt)
            ),
        ));
    }
    let decimation = s.decimation.unwrap_or(1);
    if decimation < 1 {
        return Err(ctx.invalid(
            "scenario.decimation",
            "must be ≥ 1 (1 = record every tick); got 0",
        ));
    }
    let substeps = s.substeps.unwrap_or(1);
    if substeps < 1 {
        return Err(ctx.invalid(
            "scenario.substeps",
            "must be ≥ 1 (RK4 steps per tick); got 0",
        ));
    }
    let mode = match s.mode.unwrap_or(FileMode::Lockstep) {
        FileMode::Lockstep => Mode::Lockstep,
        FileMode::Realtime => Mode::Realtime,
    };
    let seed = s.seed.unwrap_or(0);

    let leader = resolve_leader(ctx, &f.leader)?;
    let rho = leader_accel_bound(&leader);

    // [[followers]]
    if f.followers.is_empty() {
        return Err(ctx.invalid_here("followers", "at least one [[followers]] table is required"));
    }
    if f.followers.len() > MAX_FOLLOWERS {
        return Err(ctx.invalid_here(
            &format!("followers[{MAX_FOLLOWERS}]"),
            format!(
                "at most {MAX_FOLLOWERS} followers are supported (IPC capacity); the file has {}",
                f.followers.len()
            ),
        ));
    }
    let mut followers = Vec::with_capacity(f.followers.len());
    for (i, fs) in f.followers.iter().enumerate() {
        let base = format!("followers[{i}]");
        let mass = fs.mass.unwrap_or(DEFAULT_MASS);
        ctx.positive(&format!("{base}.mass"), mass, "mass in kg")?;
        let damping = fs.damping.unwrap_or(DEFAULT_DAMPING);
        for (j, k) in damping.iter().enumerate() {
            if *k < 0.0 {
                return Err(ctx.invalid(
                    &format!("{base}.damping"),
                    format!(
                        "damping coefficients K must be ≥ 0 (Γ = -diag(K)/m, eq. (3)); K{} = {}",
                        j + 1,
                        num(*k)
                    ),
                ));
            }
        }
        followers.push(Follower {
            p0: fs.p0,
            v0: fs.v0.unwrap_or([0.0; 3]),
            offset: fs.offset,
            mass,
            damping,
        });
    }
    let n = followers.len();

    let graph = resolve_graph(ctx, &f.graph, n)?;
    let obstacles = resolve_obstacles(ctx, &f.obstacles)?;
    let disturbance = resolve_disturbance(ctx, f.disturbance.as_ref(), seed)?;

    // [control] (23), (25)
    let c = &f.control;
    let control = ControlGains {
        k1: c.k1.unwrap_or(DEFAULT_CONTROL.k1),
        k2: c.k2.unwrap_or(DEFAULT_CONTROL.k2),
        gamma1: c.gamma1.unwrap_or(DEFAULT_CONTROL.gamma1),
        gamma2: c.gamma2.unwrap_or(DEFAULT_CONTROL.gamma2),
        m1: c.m1.unwrap_or(DEFAULT_CONTROL.m1),
        m2: c.m2.unwrap_or(DEFAULT_CONTROL.m2),
        sig_eps: c.sig_eps.unwrap_or(DEFAULT_CONTROL.sig_eps),
    };
    ctx.positive("control.k1", control.k1, "k_{1,i} > 0 in (23)")?;
    ctx.positive("control.k2", control.k2, "k_{2,i} > 0 in (25)")?;
    ctx.positive("control.gamma1", control.gamma1, "γ1 > 0 in (23), (25)")?;
    ctx.positive("control.gamma2", control.gamma2, "γ2 > 0 in (23), (25)")?;
    ctx.positive("control.m1", control.m1, "m2 > m1 > 0 in (23)")?;
    if control.m2 <= control.m1 {
        return Err(ctx.invalid(
            "control.m2",
            format!(
                "must be greater than m1 (m2 > m1 > 0 in (23), so that 0 < m1/m2 < 1); got m1 = {}, m2 = {}",
                num(control.m1),
                num(control.m2)
            ),
        ));
    }
    ctx.positive(
        "control.sig_eps",
        control.sig_eps,
        "regularisation ε of d/dz sig^(m1/m2)(z) ≈ (m1/m2)(z² + ε²)^((m1/m2 - 1)/2)",
    )?;

    // [observer] (16), Lemma 4
    let o = &f.observer;
    let observer = ObserverGains {
        k1: o.k1.unwrap_or(DEFAULT_OBSERVER.k1),
        k2: o.k2.unwrap_or(DEFAULT_OBSERVER.k2),
        k3: o.k3.unwrap_or(DEFAULT_OBSERVER.k3),
        a: o.a.unwrap_or(DEFAULT_OBSERVER.a),
        b: o.b.unwrap_or(DEFAULT_OBSERVER.b),
        init: match o.init {
            None => DEFAULT_OBSERVER.init,
            Some(FileObserverInit::OwnPosition) => ObserverInit::OwnPosition,
            Some(FileObserverInit::Zero) => ObserverInit::Zero,
        },
    };
    ctx.positive("observer.k1", observer.k1, "k1 > 0 in (16)")?;
    ctx.positive("observer.k2", observer.k2, "k2 > 0 in (16)")?;
    if observer.k3 <= rho {
        return Err(ctx.invalid(
            "observer.k3",
            format!(
                "must exceed the leader's acceleration bound ρ = {} (Lemma 4 needs k3 > ρ, \
                 Assumption 2: ‖v̇0‖ ≤ ρ; {}); got k3 = {}",
                num(rho),
                rho_explanation(&leader),
                num(observer.k3)
            ),
        ));
    }
    if observer.a <= 1.0 {
        return Err(ctx.invalid(
            "observer.a",
            format!(
                "a = a1/a2 must be > 1 (a1 > a2 in (16)); got {}",
                num(observer.a)
            ),
        ));
    }
    if !(observer.b > 0.0 && observer.b < 1.0) {
        return Err(ctx.invalid(
            "observer.b",
            format!(
                "b = b1/b2 must lie in (0, 1) (b1 < b2 in (16)); got {}",
                num(observer.b)
            ),
        ));
    }

    // [disturbance_observer] (10), Lemma 3
    let d = &f.disturbance_observer;
    let dog = DoGains {
        kappa1: d.kappa1.unwrap_or(DEFAULT_DO.kappa1),
        kappa2: d.kappa2.unwrap_or(DEFAULT_DO.kappa2),
        kappa3: d.kappa3.unwrap_or(DEFAULT_DO.kappa3),
        eta1: d.eta1.unwrap_or(DEFAULT_DO.eta1),
        eta2: d.eta2.unwrap_or(DEFAULT_DO.eta2),
        eta3: d.eta3.unwrap_or(DEFAULT_DO.eta3),
        n1: d.n1.unwrap_or(DEFAULT_DO.n1),
        n2: d.n2.unwrap_or(DEFAULT_DO.n2),
    };
    for (name, v) in [
        ("kappa1", dog.kappa1),
        ("kappa2", dog.kappa2),
        ("kappa3", dog.kappa3),
        ("eta1", dog.eta1),
        ("eta2", dog.eta2),
        ("eta3", dog.eta3),
    ] {
        ctx.positive(
            &format!("disturbance_observer.{name}"),
            v,
            "the gains κ1..3, η1..3 of (10) are positive",
        )?;
    }
    if !(dog.n1 > 0.0 && dog.n1 < 1.0) {
        return Err(ctx.invalid(
            "disturbance_observer.n1",
            format!(
                "must lie in (0, 1) (0 < n1 < 1 in (10)); got {}",
                num(dog.n1)
            ),
        ));
    }
    if dog.n2 <= 1.0 {
        return Err(ctx.invalid(
            "disturbance_observer.n2",
            format!("must be > 1 (n2 > 1 in (10)); got {}", num(dog.n2)),
        ));
    }
    let rate = disturbance.rate_bound();
    if dog.eta3 < rate {
        return Err(ctx.invalid(
            "disturbance_observer.eta3",
            format!(
                "must be ≥ the bound on ‖Θ̇_i‖ of the disturbance, {} (Lemma 3 needs ‖Θ̇_i‖ ≤ η3); got eta3 = {}",
                num(rate),
                num(dog.eta3)
            ),
        ));
    }

    let safety = resolve_safety(ctx, &f.safety, &disturbance)?;

    // Runtime.
    let r = &f.runtime;
    let runtime = Runtime {
        agent_timeout_ticks: r
            .agent_timeout_ticks
            .unwrap_or(DEFAULT_RUNTIME.agent_timeout_ticks),
        neighbour_stale_ticks: r
            .neighbour_stale_ticks
            .unwrap_or(DEFAULT_RUNTIME.neighbour_stale_ticks),
        brake_gain: ctx.positive(
            "runtime.brake_gain",
            r.brake_gain.unwrap_or(DEFAULT_RUNTIME.brake_gain),
            "failsafe braking gain in 1/s",
        )?,
    };
    if runtime.agent_timeout_ticks < 1 {
        return Err(ctx.invalid("runtime.agent_timeout_ticks", "must be ≥ 1; got 0"));
    }
    if runtime.neighbour_stale_ticks < 1 {
        return Err(ctx.invalid("runtime.neighbour_stale_ticks", "must be ≥ 1; got 0"));
    }

    let faults = crate::faults::resolve(ctx, &f.faults, &graph, followers.len(), dt, duration)?;

    // Initial state inside a safety set: h(x0) < 0 (32), Theorem 2 needs h(x0) ≥ 0.
    for (i, fo) in followers.iter().enumerate() {
        for (j, ob) in obstacles.iter().enumerate() {
            let c0 = [ob.position[0][0], ob.position[1][0], ob.position[2][0]];
            let dist = dist3(&fo.p0, &c0);
            let h = dist * dist - ob.radius * ob.radius;
            if h < 0.0 {
                return Err(ctx.invalid(
                    &format!("followers[{i}].p0"),
                    format!(
                        "follower {} starts inside obstacle {} (obstacles[{j}]): |p_i(0) - p_ob(0)| = {} < d_ob = {}, \
                         h(x0) = {} < 0 (32); the ECBF needs h(x0) ≥ 0 (Theorem 2)",
                        i + 1,
                        j + 1,
                        num(dist),
                        num(ob.radius),
                        num(h)
                    ),
                ));
            }
        }
    }
    if safety.follower_avoidance {
        for j in 0..n {
            for i in 0..j {
                let dist = dist3(&followers[i].p0, &followers[j].p0);
                if dist < safety.follower_radius {
                    return Err(ctx.invalid(
                        &format!("followers[{j}].p0"),
                        format!(
                            "followers {} and {} start {} m apart, closer than safety.follower_radius = {} \
                             (h < 0 at t = 0 with follower_avoidance = true)",
                            i + 1,
                            j + 1,
                            num(dist),
                            num(safety.follower_radius)
                        ),
                    ));
                }
            }
        }
    }

    Ok(Scenario {
        name: s.name.clone(),
        dt,
        duration,
        mode,
        decimation,
        substeps,
        leader,
        followers,
        graph,
        obstacles,
        disturbance,
        control,
        observer,
        disturbance_observer: dog,
        safety,
        runtime,
        faults,
    })
}

fn dist3(a: &Vec3, b: &Vec3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn kind_fields_check(
    ctx: &Ctx<'_>,
    table: &str,
    kind: &str,
    allowed: &[&str],
    present: &[(&str, bool)],
) -> Result<(), ScenarioError> {
    for (name, is_set) in present {
        if *is_set && !allowed.contains(name) {
            return Err(ctx.syntax(
                &format!("{table}.{name}"),
                format!(
                    "`{name}` is not a key of kind = \"{kind}\" (its keys: kind, {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

fn require<T: Clone>(
    ctx: &Ctx<'_>,
    table: &str,
    name: &str,
    kind: &str,
    v: &Option<T>,
) -> Result<T, ScenarioError> {
    v.clone().ok_or_else(|| {
        ctx.syntax(
            &format!("{table}.{name}"),
            format!("missing key `{name}` (required for kind = \"{kind}\")"),
        )
    })
}

fn resolve_leader(ctx: &Ctx<'_>, l: &LeaderSection) -> Result<Leader, ScenarioError> {
    let present = [
        ("center", l.center.is_some()),
        ("radius", l.radius.is_some()),
        ("omega", l.omega.is_some()),
        ("phase", l.phase.is_some()),
        ("z0", l.z0.is_some()),
        ("climb_rate", l.climb_rate.is_some()),
        ("p0", l.p0.is_some()),
        ("velocity", l.velocity.is_some()),
        ("points", l.points.is_some()),
        ("times", l.times.is_some()),
    ];
    match l.kind {
        LeaderKind::Helix => {
            let k = "helix";
            kind_fields_check(
                ctx,
                "leader",
                k,
                &["center", "radius", "omega", "phase", "z0", "climb_rate"],
                &present,
            )?;
            let center = require(ctx, "leader", "center", k, &l.center)?;
            let radius = require(ctx, "leader", "radius", k, &l.radius)?;
            let omega = require(ctx, "leader", "omega", k, &l.omega)?;
            ctx.non_negative("leader.radius", radius, "helix radius")?;
            Ok(Leader::Helix {
                center,
                radius,
                omega,
                phase: l.phase.unwrap_or(0.0),
                z0: l.z0.unwrap_or(0.0),
                climb_rate: l.climb_rate.unwrap_or(0.0),
            })
        }
        LeaderKind::ConstantVelocity => {
            let k = "constant_velocity";
            kind_fields_check(ctx, "leader", k, &["p0", "velocity"], &present)?;
            let velocity = require(ctx, "leader", "velocity", k, &l.velocity)?;
            Ok(Leader::ConstantVelocity {
                p0: l.p0.unwrap_or([0.0; 3]),
                velocity,
            })
        }
        LeaderKind::Waypoints => {
            let k = "waypoints";
            kind_fields_check(ctx, "leader", k, &["points", "times"], &present)?;
            let points = require(ctx, "leader", "points", k, &l.points)?;
            let times = require(ctx, "leader", "times", k, &l.times)?;
            if points.len() < 2 {
                return Err(ctx.invalid(
                    "leader.points",
                    format!(
                        "a waypoint path needs at least 2 points; got {}",
                        points.len()
                    ),
                ));
            }
            if times.len() != points.len() {
                return Err(ctx.invalid(
                    "leader.times",
                    format!(
                        "needs one time per point: {} points but {} times",
                        points.len(),
                        times.len()
                    ),
                ));
            }
            if times[0] != 0.0 {
                return Err(ctx.invalid(
                    "leader.times[0]",
                    format!("the first waypoint time must be 0; got {}", num(times[0])),
                ));
            }
            for w in 1..times.len() {
                if times[w] <= times[w - 1] {
                    return Err(ctx.invalid(
                        &format!("leader.times[{w}]"),
                        format!(
                            "waypoint times must be strictly increasing; times[{}] = {} ≤ times[{}] = {}",
                            w,
                            num(times[w]),
                            w - 1,
                            num(times[w - 1])
                        ),
                    ));
                }
            }
            Ok(Leader::Waypoints { points, times })
        }
    }
}

/// The leader's acceleration bound ρ of Assumption 2 (‖v̇0‖ ≤ ρ).
///
/// * helix: ‖p̈0‖ = r ω² (the climb is at constant rate);
/// * constant velocity: 0;
/// * waypoints, quintic profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ per segment: max
///   |s''| = 10/√3 at τ = (3 ∓ √3)/6, so max ‖p̈0‖ = (10/√3) |Δp| / T² per
///   segment; ρ is the largest over the segments.
pub fn leader_accel_bound(leader: &Leader) -> f64 {
    match leader {
        Leader::Helix { radius, omega, .. } => radius.abs() * omega * omega,
        Leader::ConstantVelocity { .. } => 0.0,
        Leader::Waypoints { points, times } => {
            let mut rho = 0.0f64;
            for w in 1..points.len().min(times.len()) {
                let dp = dist3(&points[w], &points[w - 1]);
                let t = times[w] - times[w - 1];
                if t > 0.0 {
                    rho = rho.max(10.0 / 3f64.sqrt() * dp / (t * t));
                }
            }
            rho
        }
    }
}

fn rho_explanation(leader: &Leader) -> String {
    match leader {
        Leader::Helix { radius, omega, .. } => format!(
            "helix: ρ = radius·omega² = {}·({})²",
            num(*radius),
            num(*omega)
        ),
        Leader::ConstantVelocity { .. } => "constant velocity: ρ = 0".to_string(),
        Leader::Waypoints { .. } => {
            "waypoints with quintic segments: ρ = max over segments of (10/√3)·|Δp|/T²".to_string()
        }
    }
}

fn resolve_graph(ctx: &Ctx<'_>, g: &GraphSection, n: usize) -> Result<Graph, ScenarioError> {
    let mut leader_edges = Vec::new();
    for (k, &f) in g.leader_edges.iter().enumerate() {
        let path = format!("graph.leader_edges[{k}]");
        if f == 0 {
            return Err(ctx.invalid(
                &path,
                "node 0 is the leader itself; list the followers (1..N) that receive the leader's state",
            ));
        }
        if f > n {
            return Err(ctx.invalid(
                &path,
                format!("follower {f} does not exist (followers are numbered 1..={n})"),
            ));
        }
        if leader_edges.contains(&(f - 1)) {
            return Err(ctx.invalid(&path, format!("follower {f} is listed twice")));
        }
        leader_edges.push(f - 1);
    }
    let mut edges = Vec::new();
    let mut seen = BTreeSet::new();
    for (k, &[a, b]) in g.edges.iter().enumerate() {
        let path = format!("graph.edges[{k}]");
        for (side, x) in [(0usize, a), (1, b)] {
            if x == 0 {
                return Err(ctx.invalid(
                    &format!("{path}[{side}]"),
                    "node 0 is the leader; put links to the leader in graph.leader_edges",
                ));
            }
            if x > n {
                return Err(ctx.invalid(
                    &format!("{path}[{side}]"),
                    format!("follower {x} does not exist (followers are numbered 1..={n})"),
                ));
            }
        }
        if a == b {
            return Err(ctx.invalid(
                &path,
                format!("self loop [{a}, {b}]: an edge joins two different followers"),
            ));
        }
        let key = (a.min(b), a.max(b));
        if !seen.insert(key) {
            return Err(ctx.invalid(
                &path,
                format!(
                    "duplicate edge [{a}, {b}] (edges are undirected: [{}, {}] is already listed)",
                    key.0, key.1
                ),
            ));
        }
        edges.push((a - 1, b - 1));
    }
    let graph = Graph {
        leader_edges,
        edges,
    };
    // Assumption 1: a path from every follower to the leader.
    let mut reached = vec![false; n];
    let mut queue: VecDeque<usize> = graph.leader_edges.iter().copied().collect();
    for &i in &graph.leader_edges {
        reached[i] = true;
    }
    while let Some(i) = queue.pop_front() {
        for j in graph.neighbours(i) {
            if !reached[j] {
                reached[j] = true;
                queue.push_back(j);
            }
        }
    }
    let missing: Vec<String> = (0..n)
        .filter(|&i| !reached[i])
        .map(|i| (i + 1).to_string())
        .collect();
    if !missing.is_empty() {
        let (path, what) = if graph.leader_edges.is_empty() {
            ("graph.leader_edges", "no follower is linked to the leader")
        } else {
            ("graph.edges", "the graph is not connected to the leader")
        };
        return Err(ctx.invalid(
            path,
            format!(
                "Assumption 1 (every follower has a path to the leader) fails: {what}; \
                 follower{} {} ha{} no path to the leader (node 0)",
                if missing.len() == 1 { "" } else { "s" },
                missing.join(", "),
                if missing.len() == 1 { "s" } else { "ve" },
            ),
        ));
    }
    Ok(graph)
}

fn resolve_obstacles(
    ctx: &Ctx<'_>,
    obs: &[ObstacleSection],
) -> Result<Vec<Obstacle>, ScenarioError> {
    if obs.len() > MAX_OBSTACLES {
        return Err(ctx.invalid_here(
            &format!("obstacles[{MAX_OBSTACLES}]"),
            format!(
                "at most {MAX_OBSTACLES} obstacles are supported (IPC capacity); the file has {}",
                obs.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(obs.len());
    for (j, o) in obs.iter().enumerate() {
        let base = format!("obstacles[{j}]");
        let position = match (&o.center, &o.position) {
            (Some(c), None) => [vec![c[0]], vec![c[1]], vec![c[2]]],
            (None, Some(p)) => {
                for (axis, coeffs) in p.iter().enumerate() {
                    if coeffs.is_empty() {
                        return Err(ctx.invalid(
                            &format!("{base}.position[{axis}]"),
                            "each axis needs at least one polynomial coefficient (c0 + c1 t + ...)",
                        ));
                    }
                }
                p.clone()
            }
            (Some(_), Some(_)) => {
                return Err(ctx.syntax(
                    &format!("{base}.position"),
                    "give either `center` (static) or `position` (polynomial in t), not both",
                ))
            }
            (None, None) => return Err(ctx.syntax(
                &base,
                "missing key `center` (static obstacle) or `position` (per-axis polynomial in t)",
            )),
        };
        ctx.positive(
            &format!("{base}.radius"),
            o.radius,
            "safety distance d_ob in (32)",
        )?;
        out.push(Obstacle {
            position,
            radius: o.radius,
        });
    }
    Ok(out)
}

fn resolve_disturbance(
    ctx: &Ctx<'_>,
    d: Option<&DisturbanceSection>,
    scenario_seed: u64,
) -> Result<Disturbance, ScenarioError> {
    let Some(d) = d else {
        return Ok(Disturbance { terms: Vec::new() });
    };
    let present = [
        ("terms", d.terms.is_some()),
        ("seed", d.seed.is_some()),
        ("terms_per_axis", d.terms_per_axis.is_some()),
        ("amplitude_max", d.amplitude_max.is_some()),
        ("omega_max", d.omega_max.is_some()),
    ];
    match d.kind {
        DisturbanceKind::None => {
            kind_fields_check(ctx, "disturbance", "none", &[], &present)?;
            Ok(Disturbance { terms: Vec::new() })
        }
        DisturbanceKind::Sinusoids => {
            kind_fields_check(ctx, "disturbance", "sinusoids", &["terms"], &present)?;
            let terms = d
                .terms
                .as_deref()
                .unwrap_or_default()
                .iter()
                .map(|t| SineTerm {
                    axis: match t.axis {
                        Axis::X => 0,
                        Axis::Y => 1,
                        Axis::Z => 2,
                    },
                    amplitude: t.amplitude,
                    omega: t.omega,
                    phase: t.phase.unwrap_or(0.0),
                    follower_phase: t.follower_phase.unwrap_or(0.0),
                })
                .collect();
            Ok(Disturbance { terms })
        }
        DisturbanceKind::Random => {
            let k = "random";
            kind_fields_check(
                ctx,
                "disturbance",
                k,
                &["seed", "terms_per_axis", "amplitude_max", "omega_max"],
                &present,
            )?;
            let per_axis = require(ctx, "disturbance", "terms_per_axis", k, &d.terms_per_axis)?;
            let amax = require(ctx, "disturbance", "amplitude_max", k, &d.amplitude_max)?.0;
            let omax = require(ctx, "disturbance", "omega_max", k, &d.omega_max)?.0;
            if !(1..=MAX_RANDOM_TERMS_PER_AXIS).contains(&per_axis) {
                return Err(ctx.invalid(
                    "disturbance.terms_per_axis",
                    format!("must lie in 1..={MAX_RANDOM_TERMS_PER_AXIS}; got {per_axis}"),
                ));
            }
            for (name, v) in [("amplitude_max", amax), ("omega_max", omax)] {
                if v.iter().any(|x| *x < 0.0) {
                    return Err(ctx.invalid(
                        &format!("disturbance.{name}"),
                        format!("must be ≥ 0 on every axis; got {}", vec_str(&v)),
                    ));
                }
            }
            let seed = d.seed.unwrap_or(scenario_seed);
            Ok(random_disturbance(seed, per_axis, amax, omax))
        }
    }
}

/// Draw explicit sine terms with a ChaCha8 generator seeded by `seed`: per
/// axis, `per_axis` terms with amplitude ~ U[0, amplitude_max), ω ~ U(0,
/// omega_max], phase and per-follower phase ~ U[0, 2π). Same seed → same
/// terms on every platform.
pub(crate) fn random_disturbance(seed: u64, per_axis: u32, amax: Vec3, omax: Vec3) -> Disturbance {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut terms = Vec::new();
    for axis in 0..3 {
        for _ in 0..per_axis {
            let amplitude = amax[axis] * rng.random::<f64>();
            let omega = omax[axis] * (1.0 - rng.random::<f64>());
            let phase = 2.0 * PI * rng.random::<f64>();
            let follower_phase = 2.0 * PI * rng.random::<f64>();
            terms.push(SineTerm {
                axis,
                amplitude,
                omega,
                phase,
                follower_phase,
            });
        }
    }
    Disturbance { terms }
}

fn resolve_safety(
    ctx: &Ctx<'_>,
    s: &SafetySection,
    dist: &Disturbance,
) -> Result<Safety, ScenarioError> {
    let safety = Safety {
        enabled: s.enabled.unwrap_or(true),
        lambda1: s.lambda1.unwrap_or(DEFAULT_LAMBDA),
        lambda2: s.lambda2.unwrap_or(DEFAULT_LAMBDA),
        delta1: s.delta1.unwrap_or_else(|| dist.bound()),
        delta2: s.delta2.unwrap_or(DEFAULT_DELTA2),
        u_max: s.u_max.map_or([DEFAULT_U_MAX; 3], |u| u.0),
        slack_weight: s.slack_weight.unwrap_or(DEFAULT_SLACK_WEIGHT),
        follower_avoidance: s.follower_avoidance.unwrap_or(false),
        follower_radius: s.follower_radius.unwrap_or(DEFAULT_FOLLOWER_RADIUS),
        sensing_radius: s.sensing_radius,
    };
    ctx.positive(
        "safety.lambda1",
        safety.lambda1,
        "ECBF pole λ1 > 0, Theorem 2",
    )?;
    ctx.positive(
        "safety.lambda2",
        safety.lambda2,
        "ECBF pole λ2 > 0, Theorem 2",
    )?;
    ctx.non_negative("safety.delta1", safety.delta1, "δ1 bound on ‖Θ‖ in (41)")?;
    if !(safety.delta2 >= 0.0 && safety.delta2 < 1.0) {
        return Err(ctx.invalid(
            "safety.delta2",
            format!(
                "δ2* must satisfy 0 ≤ δ2* < 1 (so that Ξ2 = 1 - δ2* > 0 in (42)); got {}",
                num(safety.delta2)
            ),
        ));
    }
    if safety.u_max.iter().any(|u| *u <= 0.0) {
        return Err(ctx.invalid(
            "safety.u_max",
            format!(
                "the input box |u_j| ≤ u_max[j] needs u_max > 0 on every axis; got {}",
                vec_str(&safety.u_max)
            ),
        ));
    }
    ctx.positive(
        "safety.slack_weight",
        safety.slack_weight,
        "weight of the slack in the relaxed QP",
    )?;
    if safety.follower_avoidance {
        ctx.positive(
            "safety.follower_radius",
            safety.follower_radius,
            "safety distance between followers when follower_avoidance = true",
        )?;
    } else if safety.follower_radius < 0.0 {
        return Err(ctx.invalid(
            "safety.follower_radius",
            format!("must be ≥ 0; got {}", num(safety.follower_radius)),
        ));
    }
    if let Some(r) = safety.sensing_radius {
        ctx.positive(
            "safety.sensing_radius",
            r,
            "omit the key for unlimited sensing",
        )?;
    }
    Ok(safety)
}
