//! The run directory: where a run's outputs go (docs/ARCHITECTURE.md "Run outputs").

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::{bail, Context, Result};

/// `runs/<scenario>-<UTC timestamp>` under the current directory.
pub fn default_dir(scenario_name: &str) -> PathBuf {
    let stamp = humantime::format_rfc3339_seconds(SystemTime::now())
        .to_string()
        .replace([':', '-'], "");
    PathBuf::from("runs").join(format!("{}-{}", sanitize(scenario_name), stamp))
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Create `dir` (and `dir/figures`). Refuses a directory that already holds a
/// run (a `summary.json` or `trajectory.csv`), so nothing is overwritten.
pub fn prepare(dir: &Path) -> Result<()> {
    for existing in ["summary.json", "trajectory.csv"] {
        if dir.join(existing).exists() {
            bail!(
                "{} already holds a run ({} exists); choose another --out",
                dir.display(),
                existing
            );
        }
    }
    std::fs::create_dir_all(dir.join("figures"))
        .with_context(|| format!("cannot create run directory {}", dir.display()))?;
    Ok(())
}
