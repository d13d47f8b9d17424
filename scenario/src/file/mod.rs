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
//! design choices of docs/ARCHITECTURE.md), see the `DEFAULT_*` constants.
//!
//! Loading runs in four passes, each of which can stop with an error naming
//! `FILE:LINE:COLUMN: FIELD` (a file read from disk is first decoded as
//! UTF-8 by [`decode`], which locates an invalid byte the same way):
//! 1. `toml_edit` parses the text keeping spans (malformed TOML → `Syntax`);
//! 2. `toml` deserialises it into the private structs of `schema` with
//!    `deny_unknown_fields` (unknown keys, wrong types, missing keys → `Syntax`;
//!    the error's byte span is mapped back to a key path with `toml_edit`);
//! 3. every float in the document must be finite (TOML allows `nan`, `inf`);
//! 4. resolution into [`Scenario`] with the semantic checks of the paper's
//!    lemmas and of the geometry (→ `Invalid`), each reported at the key path
//!    it concerns (or at its nearest present parent when the value is a
//!    default): `resolve` runs the per-section resolvers (`leader`,
//!    `followers`, `graph`, `obstacles`, `disturbance`, `gains`, `safety`,
//!    and `crate::faults`).
//!
//! Errors are built by `ctx::Ctx`, which maps a key path to its place in the
//! text.

mod ctx;
mod defaults;
mod disturbance;
mod followers;
mod gains;
mod geom;
mod graph;
mod leader;
mod obstacles;
mod resolve;
mod safety;
mod schema;

use toml_edit::{Item, Value};

use crate::locate::{join_path, line_col, path_at, Seg};
use crate::model::Scenario;
use crate::ScenarioError;

use ctx::Kind;
pub(crate) use ctx::{num, Ctx};
pub use defaults::*;
pub use leader::leader_accel_bound;
pub(crate) use schema::Exact;
use schema::FileScenario;

/// The text of a scenario file's `bytes`: UTF-8, else a `Syntax` error at
/// the line and column of the first invalid byte (its field is the key the
/// byte lies in, when the rest of the file parses, else `toml`).
pub(crate) fn decode(bytes: Vec<u8>, origin: &str) -> Result<String, ScenarioError> {
    let e = match String::from_utf8(bytes) {
        Ok(text) => return Ok(text),
        Err(e) => e,
    };
    let offset = e.utf8_error().valid_up_to();
    let bad = e.as_bytes()[offset];
    // The prefix before `offset` is unchanged by the lossy conversion.
    let text = String::from_utf8_lossy(e.as_bytes());
    let (line, column) = line_col(&text, offset);
    let path = toml_edit::Document::parse(text.as_ref())
        .map(|doc| path_at(doc.as_item(), offset))
        .unwrap_or_default();
    Err(ScenarioError::Syntax {
        file: origin.to_string(),
        line,
        column,
        field: if path.is_empty() {
            "toml".to_string()
        } else {
            join_path(&path)
        },
        message: format!("invalid UTF-8 (byte 0x{bad:02x}); a scenario file must be UTF-8 text"),
    })
}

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
    resolve::resolve(&ctx, file)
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
