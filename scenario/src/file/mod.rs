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
//! Loading runs in four passes (a file read from disk is first decoded as
//! UTF-8 by [`decode`], which locates an invalid byte):
//! 1. `toml_edit` parses the text keeping spans (malformed TOML → `Syntax`,
//!    the only pass that stops at once);
//! 2. `toml` deserialises it into the private structs of `schema` with
//!    `deny_unknown_fields` (unknown keys, wrong types, missing keys →
//!    `Syntax`; the error's byte span is mapped back to a key path with
//!    `toml_edit`); `collect` sets each offending key aside and reads the
//!    file again, so every such error is reported;
//! 3. every float in the document must be finite (TOML allows `nan`, `inf`);
//!    all are reported;
//! 4. resolution into [`Scenario`] with the semantic checks of the paper's
//!    lemmas and of the geometry (→ `Invalid`), each reported at the key path
//!    it concerns (or at its nearest present parent when the value is a
//!    default): `resolve` runs the per-section resolvers (`leader`,
//!    `followers`, `graph`, `obstacles`, `disturbance`, `gains`, `safety`,
//!    and `crate::faults`) and stops at the first error; after errors of
//!    passes 2–3 it still runs, on the file less the keys set aside, and
//!    adds its error when that is about another key.
//!
//! Several errors come back as `ScenarioError::Several`, in file order.
//! Errors are built by `ctx::Ctx`, which maps a key path to its place in the
//! text.

mod collect;
mod ctx;
mod defaults;
pub(crate) mod deploy;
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

use crate::locate::{join_path, line_col, path_at};
use crate::model::Scenario;
use crate::{Excerpt, ScenarioError};

pub(crate) use ctx::{num, Ctx};
pub use defaults::*;
pub use leader::leader_accel_bound;
pub(crate) use schema::Exact;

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
        help: None,
        excerpt: Excerpt::of(&text, offset..offset + 1),
    })
}

/// Parse and validate; see the module documentation for the passes.
pub(crate) fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
    // Pass 1: syntax, with spans.
    let doc = match toml_edit::Document::parse(text) {
        Ok(d) => d,
        Err(e) => return Err(malformed(text, origin, &e)),
    };
    let ctx = Ctx {
        text,
        origin,
        doc: doc.as_item(),
    };

    // Passes 2 and 3: schema and finite numbers, every error at once.
    let collect::Schema {
        file,
        mut errors,
        removed,
    } = collect::deserialize(&ctx);
    collect::check_finite(&ctx, ctx.doc, &mut Vec::new(), &mut errors);
    let Some(file) = file else {
        return Err(collected(errors));
    };

    // Pass 4: resolve and check (after errors too, for one more error
    // about a key unrelated to those that had one).
    let clean = errors.is_empty();
    match resolve::resolve(&ctx, file) {
        Ok(s) if clean => Ok(s),
        Ok(_) => Err(collected(errors)),
        Err(e) => {
            let field = e.field().unwrap_or_default();
            let known = removed
                .iter()
                .map(String::as_str)
                .chain(errors.iter().filter_map(ScenarioError::field))
                .any(|r| related(field, r));
            if clean || !known {
                errors.push(e);
            }
            Err(collected(errors))
        }
    }
}

/// Pass 1's error: malformed TOML, at its place in `text`.
fn malformed(text: &str, origin: &str, e: &toml_edit::TomlError) -> ScenarioError {
    let span = e.span().unwrap_or(0..0);
    let (line, column) = line_col(text, span.start);
    ScenarioError::Syntax {
        file: origin.to_string(),
        line,
        column,
        field: "toml".to_string(),
        message: format!("malformed TOML: {}", e.message().trim()),
        help: None,
        excerpt: Excerpt::of(text, span),
    }
}

/// Whether key paths `a` and `b` are the same or one holds the other.
fn related(a: &str, b: &str) -> bool {
    let within = |inner: &str, outer: &str| {
        inner
            .strip_prefix(outer)
            .is_some_and(|rest| rest.is_empty() || rest.starts_with(['.', '[']))
    };
    within(a, b) || within(b, a)
}

/// The errors in file order, as one error.
fn collected(mut errors: Vec<ScenarioError>) -> ScenarioError {
    errors.sort_by_key(|e| match e {
        ScenarioError::Syntax { line, column, .. }
        | ScenarioError::Invalid { line, column, .. } => (*line, *column),
        _ => (0, 0),
    });
    ScenarioError::from_list(errors).unwrap_or_else(|| ScenarioError::Syntax {
        file: String::new(),
        line: 1,
        column: 1,
        field: "(top level)".into(),
        message: "the file does not match the scenario schema".into(),
        help: None,
        excerpt: Box::default(),
    })
}
