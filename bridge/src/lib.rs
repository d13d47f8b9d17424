//! Runs over several hosts: the project's own iceoryx2 services bridged
//! between hosts over Zenoh.
//!
//! Every host keeps its own iceoryx2 (its own root and prefix) and the
//! plant and agents are unchanged: on each host one bridge process opens,
//! on that host's iceoryx2, exactly the services whose other end is on
//! another host ([`plan`]), and carries them over Zenoh under
//! `safeswarm/<run>/…` ([`keys`]). Traffic between processes of one host
//! stays on shared memory.
//!
//! - [`serve`]: the plant host's bridge, a child of `orchestrator up`: a
//!   Zenoh router listening on the endpoint `up --listen` names, with
//!   multicast scouting and gossip off; it answers joins ([`join`]'s hello:
//!   host id, safeswarm version, scenario digest) and refuses a wrong one;
//! - [`join`]: the daemon of another host (`orchestrator join`): a Zenoh
//!   client of that router; it registers, starts its host's agents (the
//!   same `agent` executable) on its own iceoryx2 root and bridges them.
//!
//! Lockstep stays deterministic because a bridge never reorders what one
//! tick's protocol orders ([`pump`]): on the plant's host the world goes
//! out after every leader, fault and estimate published before it; on an
//! agents' host a command goes out after the estimates published before
//! it; Zenoh keeps the order of one session's messages over one link, and
//! the router forwards an estimate between two other hosts before it
//! delivers the command sent after it.

mod flight;
pub mod join;
pub mod keys;
pub mod plan;
mod pump;
pub mod serve;
mod signal;
mod wire;
mod zconfig;

use serde::{Deserialize, Serialize};

/// What can go wrong in a bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Ipc(#[from] ipc_types::IpcError),
    #[error(transparent)]
    Root(#[from] ipc_types::RootError),
    #[error(transparent)]
    Bell(#[from] ipc_types::bell::BellError),
    #[error("iceoryx2 {what}: {message}")]
    Iceoryx { what: String, message: String },
    #[error("{0}")]
    Refused(String),
    #[error("{0}")]
    Protocol(String),
}

impl BridgeError {
    pub(crate) fn zenoh(e: impl std::fmt::Display) -> Self {
        BridgeError::Zenoh(e.to_string())
    }
    pub(crate) fn iox(what: &str, e: impl std::fmt::Debug) -> Self {
        BridgeError::Iceoryx {
            what: what.to_string(),
            message: format!("{e:?}"),
        }
    }
}

/// This build's version, as a joining host announces it.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// A joining host's introduction.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    pub host: String,
    pub version: String,
    pub protocol: u32,
    /// [`scenario_digest`] of the scenario the host resolved.
    pub scenario_digest: String,
}

/// The run's answer to an accepted [`Hello`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grant {
    /// The run id (the plant host's; Zenoh keys use it).
    pub run_id: String,
    /// The run's launch configuration (the plant's), bincode frame.
    pub launch: Vec<u8>,
}

/// A digest of the resolved scenario (FNV-1a 64 of its bincode encoding):
/// two hosts run the same scenario when their digests are equal. The mode
/// and the outputs (`up --mode`, `--no-mcap`: how the plant's host runs
/// and records it) are left out; every host runs the run's.
pub fn scenario_digest(s: &scenario::Scenario) -> Result<String, BridgeError> {
    let mut s = s.clone();
    s.mode = scenario::Mode::Lockstep;
    s.output.mcap = false;
    let bytes = bincode::serde::encode_to_vec(&s, bincode::config::standard())
        .map_err(|e| BridgeError::Protocol(format!("encoding the scenario: {e}")))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    Ok(format!("{h:016x}"))
}

/// Why the run refuses `hello` (`None`: accepted). `expected` is the
/// run's own digest; `hosts` the deployment's host ids; `plant_host` and
/// `joined` the hosts that are already there.
pub fn refusal(
    hello: &Hello,
    expected_digest: &str,
    deployment: &scenario::Deployment,
    joined: &[String],
) -> Option<String> {
    let h = &hello.host;
    if hello.version != VERSION || hello.protocol != ipc_types::PROTOCOL_VERSION {
        return Some(format!(
            "host `{h}` runs safeswarm {} (protocol {}), the run safeswarm {VERSION} (protocol {}): \
             install the same build on every host",
            hello.version,
            hello.protocol,
            ipc_types::PROTOCOL_VERSION
        ));
    }
    if hello.scenario_digest != expected_digest {
        return Some(format!(
            "host `{h}` holds a different scenario (digest {}, the run's {expected_digest}): \
             use the same file and --set overrides on every host \
             (`orchestrator check --print` shows the resolved scenario)",
            hello.scenario_digest
        ));
    }
    if h == &deployment.plant_host {
        return Some(format!("host `{h}` is the plant's host: it does not join"));
    }
    if deployment.host(h).is_none() {
        return Some(format!(
            "host `{h}` is not in the run's deployment (hosts: {})",
            deployment.host_ids().join(", ")
        ));
    }
    if joined.iter().any(|j| j == h) {
        return Some(format!("host `{h}` has already joined this run"));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> scenario::Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        scenario::load(&path).expect("paper scenario")
    }

    #[test]
    fn a_wrong_version_scenario_or_host_is_refused_with_the_reason() {
        let s = paper();
        let digest = scenario_digest(&s).expect("digest");
        let deployment = scenario::parse_deployment(
            "plant = \"base\"\n[hosts.base]\n[hosts.lab2]\nfollowers = [3, 4]\n",
            "d.toml",
            4,
        )
        .expect("deployment");
        let hello = Hello {
            host: "lab2".into(),
            version: VERSION.into(),
            protocol: ipc_types::PROTOCOL_VERSION,
            scenario_digest: digest.clone(),
        };
        assert_eq!(refusal(&hello, &digest, &deployment, &[]), None);
        let old = Hello {
            version: "0.0.1".into(),
            ..hello.clone()
        };
        let r = refusal(&old, &digest, &deployment, &[]).expect("refused");
        assert!(r.contains("runs safeswarm 0.0.1"), "{r}");
        let mut other = s.clone();
        other.duration += 1.0;
        let moved = Hello {
            scenario_digest: scenario_digest(&other).expect("digest"),
            ..hello.clone()
        };
        assert_ne!(moved.scenario_digest, digest);
        let mut realtime = s.clone();
        realtime.mode = scenario::Mode::Realtime;
        assert_eq!(scenario_digest(&realtime).expect("digest"), digest);
        let r = refusal(&moved, &digest, &deployment, &[]).expect("refused");
        assert!(r.contains("different scenario"), "{r}");
        let stranger = Hello {
            host: "lab9".into(),
            ..hello.clone()
        };
        let r = refusal(&stranger, &digest, &deployment, &[]).expect("refused");
        assert!(
            r.contains("not in the run's deployment (hosts: base, lab2)"),
            "{r}"
        );
        let r = refusal(&hello, &digest, &deployment, &["lab2".into()]).expect("refused");
        assert!(r.contains("already joined"), "{r}");
    }
}
