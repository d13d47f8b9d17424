//! Zenoh key expressions of a run `R` (the plant host's run id):
//!
//! | key | payload | from → to |
//! | --- | --- | --- |
//! | `safeswarm/R/world`, `/leader`, `/control`, `/faults`, `/peers` | the iceoryx2 message | plant host → hosts with followers that read it |
//! | `safeswarm/R/estimate/<i>` | `EstimateMsg` | follower i's host → hosts of its graph neighbours |
//! | `safeswarm/R/command/<i>` | `CommandMsg` | follower i's host → plant host |
//! | `safeswarm/R/event` | an agent's report line (JSON) | agents' hosts → plant host |
//! | `safeswarm/R/done/<host>` | the host id | a host whose agents have all exited |
//! | `safeswarm/R/signal/<host>` | `SignalRequest` (JSON) | plant host → the follower's host |
//! | `safeswarm/R/ping/<host>` | queryable: an empty answer (round trips) | any bridge → `host`'s bridge |
//! | `safeswarm/R/signalled` | `SignalAnswer` (JSON) | the follower's host → plant host |
//! | `safeswarm/R/join` | queryable: `Hello` → `Grant` | joining host → plant host |
//! | `safeswarm/R/alive` | liveliness token | plant host's bridge |
//! | `safeswarm/R/host/<host>` | liveliness token | a joined host's daemon |
//!
//! Indices are 0-based, as in the iceoryx2 service names.

use ipc_types::services::RunNames;

/// The key expressions of one run: a bridged service's key is its iceoryx2
/// service name ([`RunNames`]), and the bridges' own keys sit beside them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    names: RunNames,
}

impl std::ops::Deref for Keys {
    type Target = RunNames;
    fn deref(&self) -> &RunNames {
        &self.names
    }
}

/// What a joining host asks, not knowing the run id yet.
pub const ANY_JOIN: &str = "safeswarm/*/join";

impl Keys {
    pub fn new(run_id: &str) -> Self {
        Keys {
            names: RunNames::new(run_id),
        }
    }
    pub fn event(&self) -> String {
        self.under("event")
    }
    pub fn done(&self, host: &str) -> String {
        self.under(&format!("done/{host}"))
    }
    pub fn any_done(&self) -> String {
        self.under("done/*")
    }
    /// The plant's signal requests for `host`'s followers.
    pub fn signal(&self, host: &str) -> String {
        self.under(&format!("signal/{host}"))
    }
    /// The queryable of `host`'s bridge that answers pings.
    pub fn ping(&self, host: &str) -> String {
        self.under(&format!("ping/{host}"))
    }
    /// The hosts' answers to signal requests.
    pub fn signalled(&self) -> String {
        self.under("signalled")
    }
    pub fn join(&self) -> String {
        self.under("join")
    }
    pub fn alive(&self) -> String {
        self.under("alive")
    }
    /// A joined host's liveliness token.
    pub fn host(&self, host: &str) -> String {
        self.under(&format!("host/{host}"))
    }
    pub fn any_host(&self) -> String {
        self.under("host/*")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_sit_under_the_run() {
        let k = Keys::new("ss1x0000abcd");
        assert_eq!(k.world(), "safeswarm/ss1x0000abcd/world");
        assert_eq!(k.estimate(3), "safeswarm/ss1x0000abcd/estimate/3");
        assert_eq!(k.done("lab2"), "safeswarm/ss1x0000abcd/done/lab2");
        let any: zenoh::key_expr::KeyExpr = ANY_JOIN.try_into().expect("key");
        let join: zenoh::key_expr::KeyExpr = k.join().try_into().expect("key");
        assert!(any.intersects(&join));
    }
}
