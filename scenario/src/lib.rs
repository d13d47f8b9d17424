//! safeswarm scenario files.
//!
//! A scenario is one TOML file describing a whole experiment (followers,
//! leader, graph, obstacles, disturbance, all gains, safety filter, timing).
//! [`load`] reads and validates it and returns the resolved [`Scenario`];
//! every error names the file, line, column and field.
//!
//! The file format is documented in `scenario/FORMAT.md` (and in the
//! source of the private `file` module).

mod faults;
mod file;
mod locate;
pub mod model;
pub mod overrides;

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
/// `FILE:LINE:COL: FIELD: MESSAGE` (line and column 1-based).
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
    },
    /// Well-formed but violates a requirement (paper lemma, geometry, ...).
    #[error("{file}:{line}:{column}: {field}: {message}")]
    Invalid {
        file: String,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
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
    parse(&edited, &origin)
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
