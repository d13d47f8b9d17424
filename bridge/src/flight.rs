//! How long a bridged message is in flight between two hosts, whose
//! monotonic clocks cannot be compared: half the round trip between the
//! two bridges (a Zenoh query to the other host's bridge and its answer,
//! the smallest of three, measured again every 2 s). On a path through
//! the router (between two joined hosts) the round trip covers both legs.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use scenario::Deployment;
use zenoh::{Session, Wait};

use crate::keys::Keys;
use crate::plan::{Plan, Service};
use crate::BridgeError;

/// How long one ping waits for its answer.
const PING_WITHIN: Duration = Duration::from_millis(200);

/// Half the round trip to each other host this host's bridge receives
/// from, kept up to date by a thread.
pub(crate) struct Flight {
    /// Per inbound service of the plan (its index in `Plan::inbound`):
    /// the index of the host it comes from in `half_rtt_ns`.
    slot_of: Vec<usize>,
    /// Per pinged host: half the smallest round trip of the last
    /// measurement, ns (0 until measured).
    half_rtt_ns: Arc<Vec<AtomicU64>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _answer: zenoh::query::Queryable<()>,
}

impl Flight {
    /// Answer the other bridges' pings to host `here`, and measure the
    /// round trip to each host that something of `plan`'s inbound side
    /// comes from.
    pub(crate) fn start(
        session: &Session,
        keys: &Keys,
        deployment: &Deployment,
        here: &str,
        plan: &Plan,
    ) -> Result<Self, BridgeError> {
        let key = keys.ping(here);
        let answer = session
            .declare_queryable(key.clone())
            .callback(move |q| {
                if let Err(e) = q.reply(key.clone(), Vec::<u8>::new()).wait() {
                    tracing::debug!("cannot answer a ping: {e}");
                }
            })
            .wait()
            .map_err(BridgeError::zenoh)?;
        let mut hosts: Vec<String> = Vec::new();
        let mut slot_of: Vec<usize> = Vec::with_capacity(plan.inbound.len());
        for s in &plan.inbound {
            let h = source_host(deployment, *s);
            let slot = match hosts.iter().position(|x| x == h) {
                Some(p) => p,
                None => {
                    hosts.push(h.to_string());
                    hosts.len() - 1
                }
            };
            slot_of.push(slot);
        }
        let half_rtt_ns: Arc<Vec<AtomicU64>> =
            Arc::new((0..hosts.len()).map(|_| AtomicU64::new(0)).collect());
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (session, stop, out) =
                (session.clone(), Arc::clone(&stop), Arc::clone(&half_rtt_ns));
            let keys: Vec<String> = hosts.iter().map(|h| keys.ping(h)).collect();
            std::thread::Builder::new()
                .name("ping".into())
                .spawn(move || measure(&session, &keys, &out, &stop))
                .map_err(|e| BridgeError::Protocol(format!("cannot start the ping thread: {e}")))?
        };
        Ok(Flight {
            slot_of,
            half_rtt_ns,
            stop,
            thread: Some(thread),
            _answer: answer,
        })
    }

    /// The flight time to this host of the plan's inbound service number
    /// `inbound`, ns (0: not known yet).
    pub(crate) fn of(&self, inbound: usize) -> u64 {
        self.slot_of
            .get(inbound)
            .and_then(|&s| self.half_rtt_ns.get(s))
            .map_or(0, |x| x.load(Ordering::Relaxed))
    }
}

impl Drop for Flight {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The host `s` comes from: the plant's for the plant's services, the
/// follower's own for its estimate and command.
fn source_host(deployment: &Deployment, s: Service) -> &str {
    match s {
        Service::Estimate(j) | Service::Command(j) => deployment.host_of(j),
        Service::World | Service::Leader | Service::Control | Service::Faults | Service::Peers => {
            &deployment.plant_host
        }
    }
}

/// Until `stop`: three pings to each of `keys`, half the smallest round
/// trip into `out`; again after 2 s (200 ms while a host has not answered).
fn measure(session: &Session, keys: &[String], out: &[AtomicU64], stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        let mut all = true;
        for (key, slot) in keys.iter().zip(out) {
            let best = (0..3)
                .take_while(|_| !stop.load(Ordering::Relaxed))
                .filter_map(|_| ping(session, key))
                .min();
            match best {
                Some(rtt) => slot.store(rtt.as_nanos() as u64 / 2, Ordering::Relaxed),
                None => all = false,
            }
        }
        let pause = if all {
            Duration::from_secs(2)
        } else {
            Duration::from_millis(200)
        };
        let until = Instant::now() + pause;
        while Instant::now() < until && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// One round trip to the bridge answering `key`, if it answered.
fn ping(session: &Session, key: &str) -> Option<Duration> {
    let t = Instant::now();
    let replies = session.get(key).timeout(PING_WITHIN).wait().ok()?;
    let reply = replies.recv().ok()?;
    reply.result().ok()?;
    Some(t.elapsed())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plants_services_come_from_its_host_and_a_followers_from_its_own() {
        let d = scenario::parse_deployment(
            "plant = \"base\"\n[hosts.base]\n[hosts.lab2]\nfollowers = [3, 4]\n",
            "d.toml",
            4,
        )
        .expect("deployment");
        assert_eq!(source_host(&d, Service::World), "base");
        assert_eq!(source_host(&d, Service::Peers), "base");
        assert_eq!(source_host(&d, Service::Command(2)), "lab2", "follower 3");
        assert_eq!(source_host(&d, Service::Estimate(3)), "lab2", "follower 4");
        assert_eq!(source_host(&d, Service::Estimate(0)), "base", "follower 1");
    }
}
