//! What one host's bridge carries: exactly the services with an end on
//! another host, from the deployment and the communication graph.

use scenario::{Deployment, Scenario};

/// A service of the run (indices 0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Service {
    World,
    Leader,
    Control,
    Faults,
    /// Every follower's estimate publisher, as the receivers of one host
    /// accept it (a joining host's bridge rewrites each, [`crate::pump`]).
    Peers,
    Estimate(usize),
    Command(usize),
}

/// One service a bridge carries out of its host (iceoryx2 → Zenoh).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outbound {
    pub service: Service,
    /// Readers on other hosts. The bridge opens one subscriber for each,
    /// so the publisher (an agent waiting for its graph neighbours, the
    /// plant waiting for every follower) counts them as connected.
    pub readers: usize,
}

/// What one host's bridge carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// Whether this is the plant's host.
    pub plant_host: bool,
    /// The followers that run on this host (0-based).
    pub local: Vec<usize>,
    /// iceoryx2 → Zenoh.
    pub outbound: Vec<Outbound>,
    /// Zenoh → iceoryx2 (the bridge publishes them on this host).
    pub inbound: Vec<Service>,
}

impl Plan {
    /// The plan of host `host` of `deployment` for scenario `sc`.
    pub fn new(sc: &Scenario, deployment: &Deployment, host: &str) -> Self {
        let n = sc.n_followers();
        let here = |i: usize| deployment.host_of(i) == host;
        let plant_host = deployment.plant_host == host;
        let local: Vec<usize> = (0..n).filter(|&i| here(i)).collect();
        let mut outbound = Vec::new();
        let mut inbound = Vec::new();
        if plant_host {
            let remote: Vec<usize> = (0..n).filter(|&i| !here(i)).collect();
            if !remote.is_empty() {
                let leader = remote
                    .iter()
                    .filter(|&&i| sc.graph.has_leader_edge(i))
                    .count();
                let fan_out = [
                    (Service::World, remote.len()),
                    (Service::Leader, leader),
                    (Service::Control, 1),
                    (Service::Faults, 1),
                    (Service::Peers, 1),
                ];
                outbound.extend(
                    fan_out
                        .into_iter()
                        .filter(|(_, r)| *r > 0)
                        .map(|(service, readers)| Outbound { service, readers }),
                );
                inbound.extend(remote.iter().map(|&i| Service::Command(i)));
            }
        } else if !local.is_empty() {
            inbound.push(Service::World);
            if local.iter().any(|&i| sc.graph.has_leader_edge(i)) {
                inbound.push(Service::Leader);
            }
            inbound.extend([Service::Control, Service::Faults, Service::Peers]);
            outbound.extend(local.iter().map(|&i| Outbound {
                service: Service::Command(i),
                readers: 1,
            }));
        }
        let links = deployment.crossing_links(&sc.graph, n);
        for j in 0..n {
            let readers = links
                .iter()
                .filter(|&&(from, to)| from == j && here(from) && !here(to))
                .count();
            if readers > 0 {
                outbound.push(Outbound {
                    service: Service::Estimate(j),
                    readers,
                });
            }
            if links.iter().any(|&(from, to)| from == j && here(to)) {
                inbound.push(Service::Estimate(j));
            }
        }
        Plan {
            plant_host,
            local,
            outbound,
            inbound,
        }
    }

    /// Whether outbound `s` is held back until everything else queued
    /// before it has gone out: the world on the plant's host (its leader,
    /// live faults and the estimates of the previous tick first), a command
    /// on an agents' host (that agent's estimate of the tick first).
    pub fn is_gate(&self, s: Service) -> bool {
        match s {
            Service::World => self.plant_host,
            Service::Command(_) => !self.plant_host,
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        scenario::load(&path).expect("paper scenario")
    }

    #[test]
    fn only_what_crosses_hosts_is_bridged() {
        let sc = paper();
        let d = scenario::parse_deployment(
            "plant = \"base\"\n[hosts.base]\n[hosts.lab2]\nfollowers = [3, 4]\n",
            "d.toml",
            4,
        )
        .expect("deployment");
        let links = d.crossing_links(&sc.graph, 4);
        assert!(!links.is_empty(), "paper's graph links 1, 2 to 3, 4");
        let base = Plan::new(&sc, &d, "base");
        let lab2 = Plan::new(&sc, &d, "lab2");
        assert_eq!(base.local, [0, 1]);
        assert_eq!(lab2.local, [2, 3]);
        // The world goes to both remote followers; commands come back.
        assert!(base.outbound.contains(&Outbound {
            service: Service::World,
            readers: 2
        }));
        assert!(base.inbound.contains(&Service::Command(2)));
        assert!(!base.inbound.contains(&Service::Command(0)));
        assert!(lab2.inbound.contains(&Service::World));
        // Every crossing link is carried out of its sender's host and
        // into its reader's, both directions; nothing else.
        for (from, to) in &links {
            let (src, dst) = if *from < 2 {
                (&base, &lab2)
            } else {
                (&lab2, &base)
            };
            assert!(src
                .outbound
                .iter()
                .any(|o| o.service == Service::Estimate(*from)));
            assert!(
                dst.inbound.contains(&Service::Estimate(*from)),
                "{from}->{to}"
            );
        }
        let estimates = |p: &Plan| {
            p.outbound
                .iter()
                .filter(|o| matches!(o.service, Service::Estimate(_)))
                .map(|o| o.readers)
                .sum::<usize>()
        };
        assert_eq!(estimates(&base) + estimates(&lab2), links.len());
        assert!(base.is_gate(Service::World) && !lab2.is_gate(Service::World));
        assert!(lab2.is_gate(Service::Command(2)) && !lab2.is_gate(Service::Estimate(2)));
        assert!(lab2.inbound.contains(&Service::Peers));
        // One host: nothing to bridge.
        let one = Plan::new(&sc, &scenario::Deployment::single("base", 4), "base");
        assert!(one.outbound.is_empty() && one.inbound.is_empty());
    }
}
