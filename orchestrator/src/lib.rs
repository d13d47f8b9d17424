//! safeswarm's orchestrator: reads a scenario, runs it (in one process, or as
//! one plant process and one agent process per follower over iceoryx2),
//! and writes the run directory: `trajectory.csv`, `run.mcap`, `summary.json`, `figures/`.
//!
//! The binary (`src/main.rs`) is a thin CLI over these modules.

pub mod figures;
pub mod introspect;
pub mod live;
pub mod multiproc;
pub mod recorded;
pub mod report;
pub mod rundir;
pub mod signals;
