//! The wire every safeswarm process shares: the zero-copy messages
//! ([`messages`], `repr(C)` copies of the state types of `state`, converted
//! in [`convert`]), the service naming scheme and service settings
//! ([`services`]), the launch configuration each child receives and the
//! per-run iceoryx2 isolation ([`launch`]), where run roots live and the
//! sweep of dead runs ([`root`]), the reports children send to the
//! orchestrator ([`events`]) and who may send on which service ([`trust`]).

pub mod bell;
pub mod convert;
pub mod events;
pub mod launch;
pub mod messages;
pub mod root;
pub mod services;
pub mod trust;

pub use events::*;
pub use launch::{BridgeLaunch, LaunchConfig, LawChoice, Role, RunIds, PROTOCOL_VERSION};
pub use messages::*;
pub use root::{RootError, RunRoot};
pub use services::ServiceNames;
pub use trust::{AgentPorts, Intrusion, Intrusions, PlantPorts, PortId};

/// Node name of the plant process.
pub const PLANT_NODE: &str = "plant";

/// Node name (and port name) of agent `i`'s process.
pub fn agent_node_name(i: usize) -> String {
    format!("agent-{i}")
}

/// Errors of the IPC layer.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("invalid iceoryx2 name {name:?}: {message}")]
    Name { name: String, message: String },
    #[error("iceoryx2 service {name}: {message}")]
    Service { name: String, message: String },
    #[error("iceoryx2 port on {name}: {message}")]
    Port { name: String, message: String },
    #[error("iceoryx2 configuration: {message}")]
    Config { message: String },
    #[error("launch configuration: {0}")]
    Launch(String),
}
