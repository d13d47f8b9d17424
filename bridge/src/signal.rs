//! Faults on the processes of other hosts: the plant's signal requests
//! ([`SignalRequest`]: kill, stop, continue a follower's agent) cross from
//! the plant host's bridge ([`Forward`]) to the daemon of the follower's
//! host ([`Signaller`]), which signals the agent it started and answers
//! ([`SignalAnswer`]) once the signal has taken effect.
//!
//! Order: each side takes the requests that are there *before* its pass of
//! the pump and acts on them after it, so that a request the plant made
//! after publishing a world (the SIGCONT at a stall's end) acts after that
//! world is published on the agent's host, as on one host.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crossbeam_channel::Receiver;
use ipc_types::{SignalAnswer, SignalRequest};
use orchestrator::multiproc::children::ChildProc;
use runtime::child;
use scenario::Deployment;
use zenoh::{Session, Wait};

use crate::keys::Keys;
use crate::pump::{publisher, subscribe};
use crate::BridgeError;

/// How long a host waits for a signal to take effect before it answers
/// that it did not.
const WITHIN: Duration = Duration::from_secs(2);

/// The plant host's side: requests from the plant (lines on this
/// process's stdin, written by the orchestrator) out to the followers'
/// hosts, and their answers back.
pub(crate) struct Forward {
    /// Per remote host: its publisher of requests.
    to_host: BTreeMap<String, zenoh::pubsub::Publisher<'static>>,
    deployment: Deployment,
    answers: Receiver<(usize, Vec<u8>)>,
    _answers: zenoh::pubsub::Subscriber<()>,
}

impl Forward {
    pub(crate) fn open(
        session: &Session,
        keys: &Keys,
        deployment: &Deployment,
    ) -> Result<Self, BridgeError> {
        let mut to_host = BTreeMap::new();
        for h in deployment.remote_hosts() {
            to_host.insert(h.id.clone(), publisher(session, keys.signal(&h.id))?);
        }
        let (tx, answers) = crossbeam_channel::unbounded();
        let sub = subscribe(session, keys.signalled(), 0, tx)?;
        Ok(Forward {
            to_host,
            deployment: deployment.clone(),
            answers,
            _answers: sub,
        })
    }

    /// The plant's requests that have arrived (before the pump's pass).
    pub(crate) fn take(&self) -> Vec<SignalRequest> {
        child::take_commands()
            .iter()
            .filter_map(|l| match ipc_types::from_line::<SignalRequest>(l) {
                Ok(r) => Some(r),
                Err(e) => {
                    tracing::warn!("unreadable request {l:?}: {e}");
                    None
                }
            })
            .collect()
    }

    /// Send `requests` (after the pump's pass) to each follower's host.
    pub(crate) fn send(&self, requests: Vec<SignalRequest>) -> Result<(), BridgeError> {
        for r in requests {
            let host = self.deployment.host_of(r.agent);
            match self.to_host.get(host) {
                Some(p) => put_json(p, &r)?,
                None => tracing::warn!(
                    "a signal request for follower {}, who is not on another host",
                    r.agent + 1
                ),
            }
        }
        Ok(())
    }

    /// The hosts' answers that have arrived, for followers on other hosts.
    pub(crate) fn answers(&self) -> Vec<SignalAnswer> {
        self.answers
            .try_iter()
            .filter_map(|(_, b)| match serde_json::from_slice::<SignalAnswer>(&b) {
                Ok(a) if !self.deployment.on_plant_host(a.agent) => Some(a),
                Ok(a) => {
                    tracing::warn!("an answer for follower {}, on this host", a.agent + 1);
                    None
                }
                Err(e) => {
                    tracing::warn!("unreadable signal answer: {e}");
                    None
                }
            })
            .collect()
    }
}

/// A joining host's side: the requests for this host's followers, carried
/// out on the agents this daemon started, answered when done.
pub(crate) struct Signaller {
    requests: Receiver<(usize, Vec<u8>)>,
    _requests: zenoh::pubsub::Subscriber<()>,
    answers: zenoh::pubsub::Publisher<'static>,
    /// Signalled, not yet in effect: (request, when sent).
    pending: Vec<(SignalRequest, Instant)>,
}

impl Signaller {
    pub(crate) fn open(session: &Session, keys: &Keys, host: &str) -> Result<Self, BridgeError> {
        let (tx, requests) = crossbeam_channel::unbounded();
        let sub = subscribe(session, keys.signal(host), 0, tx)?;
        Ok(Signaller {
            requests,
            _requests: sub,
            answers: publisher(session, keys.signalled())?,
            pending: Vec::new(),
        })
    }

    /// The requests that have arrived (before the pump's pass).
    pub(crate) fn take(&self) -> Vec<SignalRequest> {
        self.requests
            .try_iter()
            .filter_map(|(_, b)| match serde_json::from_slice::<SignalRequest>(&b) {
                Ok(r) => Some(r),
                Err(e) => {
                    tracing::warn!("unreadable signal request: {e}");
                    None
                }
            })
            .collect()
    }

    /// Signal the agents of `requests` (after the pump's pass); a request
    /// for a follower this host does not run is answered at once.
    pub(crate) fn act(
        &mut self,
        requests: Vec<SignalRequest>,
        agents: &[(usize, ChildProc)],
    ) -> Result<(), BridgeError> {
        for r in requests {
            match agents.iter().find(|(i, _)| *i == r.agent) {
                Some((_, p)) => {
                    tracing::info!("follower {}: {:?} (pid {})", r.agent + 1, r.signal, p.pid);
                    p.signal(r.signal.number());
                    self.pending.push((r, Instant::now()));
                }
                None => self.answer(
                    r,
                    false,
                    format!("follower {} does not run on this host", r.agent + 1),
                )?,
            }
        }
        Ok(())
    }

    /// Answer each pending request whose signal has taken effect (a reaped
    /// agent is gone), or that waited longer than [`WITHIN`]. Returns how
    /// many were answered.
    pub(crate) fn answer_pending(
        &mut self,
        agents: &[(usize, ChildProc)],
    ) -> Result<usize, BridgeError> {
        let mut n = 0;
        for (r, since) in std::mem::take(&mut self.pending) {
            let done = agents
                .iter()
                .find(|(i, _)| *i == r.agent)
                .is_some_and(|(_, p)| p.reaped.is_some() || child::took_effect(p.pid, r.signal));
            if done {
                self.answer(r, true, String::new())?;
            } else if since.elapsed() > WITHIN {
                let why = format!("{:?} not in effect after {} s", r.signal, WITHIN.as_secs());
                self.answer(r, false, why)?;
            } else {
                self.pending.push((r, since));
                continue;
            }
            n += 1;
        }
        Ok(n)
    }

    /// Requests not answered yet.
    pub(crate) fn is_idle(&self) -> bool {
        self.pending.is_empty()
    }

    fn answer(&self, r: SignalRequest, done: bool, message: String) -> Result<(), BridgeError> {
        let a = SignalAnswer {
            id: r.id,
            agent: r.agent,
            signal: r.signal,
            done,
            message,
        };
        put_json(&self.answers, &a)
    }
}

fn put_json<T: serde::Serialize>(
    p: &zenoh::pubsub::Publisher<'static>,
    m: &T,
) -> Result<(), BridgeError> {
    let bytes = serde_json::to_vec(m).map_err(|e| BridgeError::Protocol(e.to_string()))?;
    p.put(bytes).wait().map_err(BridgeError::zenoh)
}
