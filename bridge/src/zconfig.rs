//! The Zenoh configurations: the plant host's router listens on one
//! endpoint, the other hosts' clients connect to it; no multicast scouting,
//! no gossip, so a session talks only to the endpoints named on the
//! command line.

use zenoh::{Config, Wait};

use crate::BridgeError;

fn base(mode: &str) -> Result<Config, BridgeError> {
    let mut c = Config::default();
    let set = |c: &mut Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| BridgeError::Zenoh(format!("config {k} = {v}: {e}")))
    };
    set(&mut c, "mode", &format!("\"{mode}\""))?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    Ok(c)
}

fn endpoint_list(endpoint: &str) -> Result<String, BridgeError> {
    endpoint
        .parse::<zenoh::config::EndPoint>()
        .map_err(|e| BridgeError::Zenoh(format!("endpoint `{endpoint}`: {e}")))?;
    serde_json::to_string(&[endpoint])
        .map_err(|e| BridgeError::Zenoh(format!("endpoint `{endpoint}`: {e}")))
}

/// The plant host's router, listening on `endpoint` only.
pub(crate) fn open_router(endpoint: &str) -> Result<zenoh::Session, BridgeError> {
    let mut c = base("router")?;
    c.insert_json5("listen/endpoints", &endpoint_list(endpoint)?)
        .map_err(BridgeError::zenoh)?;
    zenoh::open(c)
        .wait()
        .map_err(|e| BridgeError::Zenoh(format!("listening on {endpoint}: {e}")))
}

/// A client of the router at `endpoint`.
pub(crate) fn open_client(endpoint: &str) -> Result<zenoh::Session, BridgeError> {
    let mut c = base("client")?;
    c.insert_json5("connect/endpoints", &endpoint_list(endpoint)?)
        .map_err(BridgeError::zenoh)?;
    zenoh::open(c)
        .wait()
        .map_err(|e| BridgeError::Zenoh(format!("connecting to {endpoint}: {e}")))
}
