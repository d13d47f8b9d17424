//! safeswarm scenario files.
//!
//! A scenario is one TOML file describing a whole experiment (followers,
//! leader, graph, obstacles, disturbance, all gains, safety filter, timing).
//! [`load`] reads and validates it and returns the resolved [`Scenario`];
//! every error names the file, line, column and field.
//!
//! The file format is documented in `scenario/FORMAT.md` (and in the
//! source of the private `file` module).

mod diag;
mod faults;
mod file;
mod locate;
pub mod model;
pub mod overrides;

pub use diag::Excerpt;
pub use file::deploy::{check_host_id, load_deployment, parse_deployment, Deployment, HostPlan};
pub use file::{
    leader_accel_bound, DEFAULT_CONTROL, DEFAULT_DAMPING, DEFAULT_DELTA2, DEFAULT_DO,
    DEFAULT_FOLLOWER_RADIUS, DEFAULT_LAMBDA, DEFAULT_MASS, DEFAULT_OBSERVER, DEFAULT_RUNTIME,
    DEFAULT_SLACK_WEIGHT, DEFAULT_U_MAX, MAX_DT, MAX_DURATION, MAX_RANDOM_TERMS_PER_AXIS,
    MAX_RK4_LAMBDA_H, MAX_SUBSTEPS, MAX_TICKS, MIN_DT,
};
pub use model::*;
pub use overrides::Override;

/// The capacity limits (most followers and obstacles a scenario may have:
/// what the wire messages hold).
pub use state::{MAX_FOLLOWERS, MAX_OBSTACLES};

use std::path::Path;

/// Why a scenario could not be loaded. `Display` reads
/// `FILE:LINE:COL: FIELD: MESSAGE` (line and column 1-based), one line per
/// error; [`ScenarioError::render`] draws them as rustc does (the source
/// line, a caret under the span, `help:`).
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The message includes the I/O error's (not exposed as `source()` as
    /// well, so an `anyhow` chain does not print it twice).
    #[error("{file}: cannot read: {reason}")]
    Io {
        file: String,
        reason: std::io::Error,
    },
    /// Malformed TOML, unknown key, wrong type.
    #[error("{file}:{line}:{column}: {field}: {message}")]
    Syntax {
        file: String,
        line: usize,
        column: usize,
        field: String,
        message: String,
        /// What to do about it (e.g. "did you mean `safety`?").
        help: Option<String>,
        /// The source line and the span the error points at.
        excerpt: Box<Excerpt>,
    },
    /// Well-formed but violates a requirement (paper lemma, geometry, ...).
    #[error("{file}:{line}:{column}: {field}: {message}")]
    Invalid {
        file: String,
        line: usize,
        column: usize,
        field: String,
        message: String,
        help: Option<String>,
        excerpt: Box<Excerpt>,
    },
    /// A command-line override (`--set KEY=VALUE`, or a flag such as
    /// `--duration` that stands for one) that cannot be applied, or whose
    /// value breaks a rule; `given` is how the user wrote it, the excerpt
    /// is `KEY=VALUE`.
    #[error("in {given}: {field}: {message}")]
    Override {
        given: String,
        field: String,
        message: String,
        help: Option<String>,
        excerpt: Box<Excerpt>,
    },
    /// Every error of one file (more than one), in file order.
    #[error("{}", list(.0))]
    Several(Vec<ScenarioError>),
}

fn list(errors: &[ScenarioError]) -> String {
    let lines: Vec<String> = errors.iter().map(ToString::to_string).collect();
    lines.join("\n")
}

impl ScenarioError {
    /// The errors one by one (a `Several` flattened).
    pub fn errors(&self) -> Vec<&ScenarioError> {
        match self {
            ScenarioError::Several(v) => v.iter().flat_map(|e| e.errors()).collect(),
            e => vec![e],
        }
    }

    /// The field (key path) an error is about; `None` for an I/O error.
    pub fn field(&self) -> Option<&str> {
        match self {
            ScenarioError::Syntax { field, .. }
            | ScenarioError::Invalid { field, .. }
            | ScenarioError::Override { field, .. } => Some(field),
            ScenarioError::Io { .. } | ScenarioError::Several(_) => None,
        }
    }

    /// One error, or all of them as `Several`.
    pub(crate) fn from_list(mut errors: Vec<ScenarioError>) -> Option<ScenarioError> {
        match errors.len() {
            0 => None,
            1 => errors.pop(),
            _ => Some(ScenarioError::Several(errors)),
        }
    }
}

/// Read, parse and validate the scenario file at `path`.
pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
    let text = read(path)?;
    parse(&text, &path.display().to_string())
}

/// Like [`load`], with `--set KEY=VALUE` overrides applied to the file's
/// text before validation.
pub fn load_with(path: &Path, overrides: &[Override]) -> Result<Scenario, ScenarioError> {
    if overrides.is_empty() {
        return load(path);
    }
    let origin = path.display().to_string();
    let text = read(path)?;
    let edited = overrides::apply(&text, &origin, overrides)?;
    parse(&edited, &origin).map_err(|e| blame_overrides(e, overrides))
}

/// Errors about a value an override set point at that override (the last
/// one for the key), not at the edited text.
fn blame_overrides(e: ScenarioError, overrides: &[Override]) -> ScenarioError {
    let canonical = |p: &str| locate::join_path(&locate::split_path(p));
    let blame = |e: ScenarioError| -> ScenarioError {
        let Some(field) = e.field().map(str::to_string) else {
            return e;
        };
        let culprit = overrides.iter().rev().find(|o| {
            let key = canonical(&o.path);
            field == key || field.starts_with(&format!("{key}["))
        });
        match (culprit, e) {
            (
                Some(o),
                ScenarioError::Syntax { message, help, .. }
                | ScenarioError::Invalid { message, help, .. },
            ) => o.error(&field, message, help, true),
            (_, e) => e,
        }
    };
    match e {
        ScenarioError::Several(v) => ScenarioError::Several(v.into_iter().map(blame).collect()),
        e => blame(e),
    }
}

/// The file's text; invalid UTF-8 is a `Syntax` error at its line and column.
fn read(path: &Path) -> Result<String, ScenarioError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|reason| ScenarioError::Io {
        file: file.clone(),
        reason,
    })?;
    file::decode(bytes, &file)
}

/// Parse and validate scenario text; `origin` names the file in errors.
pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
    file::parse(text, origin)
}

#[cfg(test)]
mod tests;
