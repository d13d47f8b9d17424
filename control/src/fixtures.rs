//! The paper's Section 5 setup as a resolved [`Scenario`] (for tests,
//! benches and other crates' tests): `scenarios/paper.toml` itself, compiled
//! in, so code and the shipped scenario can never drift apart.

use scenario::Scenario;

/// `scenarios/paper.toml`: 4 followers on the helix leader, graph
/// (0,1),(0,2),(1,3),(2,3),(2,4) (paper numbering), six obstacles, the
/// paper's control and DO gains, the design choices of docs/ARCHITECTURE.md elsewhere.
pub fn paper_scenario() -> Scenario {
    // The file is part of the repository and validated by the scenario
    // crate's own tests; a failure here is a broken checkout.
    scenario::parse(
        include_str!("../../scenarios/paper.toml"),
        "scenarios/paper.toml",
    )
    .expect("scenarios/paper.toml is a valid scenario")
}
