//! The iceoryx2 transport is the runtime itself (and the zenoh transport the
//! runtime with every follower on a second "host", [`RemoteHost`]): a measurement is a real
//! multi-process run (`orchestrator::multiproc::run`: the `plant` and
//! `agent` executables with their services, waits, inboxes, failsafe and
//! recorder, exactly as `orchestrator up` runs them) of a generated ring
//! swarm ([`bench_scenario`]) whose agents run the trivial law
//! (`control::trivial::Trivial`) instead of the paper's controller.
//!
//! Figures, from the run's own reports:
//! - round trip: the plant's tick latency, world published → last command
//!   of the tick received (every tick, the first ones included);
//! - link: a neighbour's estimate sent → taken in by the receiving agent at
//!   the start of the tick that uses it (per agent; the median agent is
//!   reported, field by field);
//! - compute: an agent's step, inputs taken in → estimate sent (the median
//!   agent, field by field).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use ipc_types::{BridgeLaunch, LawChoice, Percentiles};
use orchestrator::multiproc::{self, MultiOptions};
use scenario::{Deployment, HostPlan, Mode, Scenario};

use super::proto::{BenchMode, Transport};
use super::spawn::Measure;
use super::{BenchResult, Pcts};

/// Obstacles in the bench's world (as many as `scenarios/paper.toml`), far
/// from every follower: the world carries them, no barrier engages.
pub const BENCH_OBSTACLES: usize = 6;

/// The bench's swarm of `n` followers: a ring graph (follower i hears
/// i − 1 and i + 1), leader edges to followers 1 and 2, a constant-velocity
/// leader, [`BENCH_OBSTACLES`] distant static obstacles, `ticks` ticks of
/// 1 ms.
pub fn bench_scenario(n: usize, mode: BenchMode, ticks: u64) -> Result<Scenario> {
    scenario::parse(&bench_scenario_text(n, mode, ticks), "bench scenario")
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The TOML of [`bench_scenario`] (a Zenoh measurement's second host
/// loads it from a file, as `orchestrator join` does).
fn bench_scenario_text(n: usize, mode: BenchMode, ticks: u64) -> String {
    let mut t = String::new();
    let mode = match mode {
        BenchMode::Lockstep => "lockstep",
        BenchMode::Realtime => "realtime",
    };
    t += &format!(
        "[scenario]\nname = \"bench{n}\"\ndt = 0.001\nduration = {:.3}\nmode = \"{mode}\"\ndecimation = 1000\n\n",
        ticks as f64 * 1e-3
    );
    t += "[leader]\nkind = \"constant_velocity\"\np0 = [0.0, 0.0, 10.0]\nvelocity = [1.0, 0.0, 0.0]\n\n";
    for i in 0..n {
        let x = 2.0 * i as f64;
        t += &format!("[[followers]]\np0 = [{x:.1}, 0.5, 10.0]\noffset = [{x:.1}, 0.0, 0.0]\n\n");
    }
    let leaders: Vec<String> = (1..=n.min(2)).map(|i| i.to_string()).collect();
    let edges: Vec<String> = match n {
        0 | 1 => vec![],
        2 => vec!["[1, 2]".into()],
        _ => (1..=n).map(|i| format!("[{i}, {}]", i % n + 1)).collect(),
    };
    t += &format!(
        "[graph]\nleader_edges = [{}]\nedges = [{}]\n\n",
        leaders.join(", "),
        edges.join(", ")
    );
    for j in 0..BENCH_OBSTACLES {
        t += &format!(
            "[[obstacles]]\ncenter = [{:.1}, 1000.0, 0.0]\nradius = 1.0\n\n",
            1000.0 + 10.0 * j as f64
        );
    }
    t
}

/// The plant's host and the second host of a Zenoh measurement.
const PLANT_HOST: &str = "bench";
const REMOTE_HOST: &str = "bench-remote";

/// Every follower on [`REMOTE_HOST`], the plant alone on [`PLANT_HOST`].
fn all_remote(n: usize) -> Deployment {
    Deployment {
        plant_host: PLANT_HOST.into(),
        hosts: vec![
            HostPlan {
                id: PLANT_HOST.into(),
                followers: vec![],
            },
            HostPlan {
                id: REMOTE_HOST.into(),
                followers: (0..n).collect(),
            },
        ],
    }
}

/// The second host of a Zenoh measurement: `orchestrator join` on this
/// machine (its own iceoryx2 root), killed if still running when dropped.
struct RemoteHost {
    child: Child,
    log: PathBuf,
}

impl RemoteHost {
    fn start(exe: &Path, scenario: &Path, endpoint: &str, dir: &Path) -> Result<Self> {
        let log = dir.join("join.log");
        let out = File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone().context("the join log")?;
        let child = Command::new(exe)
            .arg("join")
            .arg(scenario)
            .args(["--connect", endpoint, "--host", REMOTE_HOST, "--out"])
            .arg(dir.join("join"))
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .context("starting `orchestrator join` for the second host")?;
        Ok(Self { child, log })
    }

    /// Wait (at most `limit`) for the join to end; a failure carries the
    /// end of its log.
    fn finish(mut self, limit: Duration) -> Result<()> {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().context("waiting for the join")? {
                if st.success() {
                    return Ok(());
                }
                let text = std::fs::read_to_string(&self.log).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(5).collect();
                bail!(
                    "the second host's `orchestrator join` {st}: {}",
                    tail.join(" | ")
                );
            }
            if t0.elapsed() > limit {
                bail!("the second host's `orchestrator join` did not end within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for RemoteHost {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
fn loopback_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(l.local_addr().context("the port's address")?.port())
}

/// Percentiles of µs figures as the bench reports them.
fn pcts(p: &Percentiles) -> Option<Pcts> {
    (p.count > 0).then_some(Pcts {
        p50: p.p50,
        p90: p.p90,
        p99: p.p99,
        p999: p.p999,
        max: p.max,
        mean: p.mean,
        count: p.count,
    })
}

/// Field by field, the median over the agents that reported.
fn median_agent(all: &[Percentiles]) -> Option<Pcts> {
    let got: Vec<&Percentiles> = all.iter().filter(|p| p.count > 0).collect();
    if got.is_empty() {
        return None;
    }
    let med = |f: fn(&Percentiles) -> f64| {
        let mut v: Vec<f64> = got.iter().map(|p| f(p)).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Some(Pcts {
        p50: med(|p| p.p50),
        p90: med(|p| p.p90),
        p99: med(|p| p.p99),
        p999: med(|p| p.p999),
        max: med(|p| p.max),
        mean: med(|p| p.mean),
        count: got.iter().map(|p| p.count).sum(),
    })
}

/// One measurement of the runtime; fills `r`.
pub fn measure(m: &Measure, r: &mut BenchResult) -> Result<()> {
    let sc = bench_scenario(m.n, m.mode, m.ticks)?;
    let dir: PathBuf = std::env::temp_dir().join(format!(
        "safeswarm-bench-{}-{}-{}",
        std::process::id(),
        m.n,
        sc.name
    ));
    let mode = match m.mode {
        BenchMode::Lockstep => Mode::Lockstep,
        BenchMode::Realtime => Mode::Realtime,
    };
    let mut opts = MultiOptions::new(mode, &dir);
    opts.placement = Some(m.pin.placement());
    opts.law = LawChoice::Trivial;
    // No figures are drawn of a measurement.
    opts.series = false;
    let remote_dir = dir.with_extension("remote");
    let remote = if m.transport == Transport::Zenoh {
        std::fs::create_dir_all(&remote_dir)
            .with_context(|| format!("creating {}", remote_dir.display()))?;
        let path = remote_dir.join("bench.toml");
        std::fs::write(&path, bench_scenario_text(m.n, m.mode, m.ticks))
            .with_context(|| format!("writing {}", path.display()))?;
        let endpoint = format!("tcp/127.0.0.1:{}", loopback_port()?);
        opts.hosts = Some(BridgeLaunch {
            deployment: all_remote(m.n),
            listen: endpoint.clone(),
        });
        Some(RemoteHost::start(m.exe, &path, &endpoint, &remote_dir)?)
    } else {
        None
    };
    let outcome = multiproc::run(&sc, opts).context("the runtime's run");
    let joined = remote.map(|r| r.finish(Duration::from_secs(30)));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&remote_dir);
    let o = outcome?;
    if let Some(j) = joined {
        j?;
    }
    r.round_trip_us = pcts(&o.latency_us);
    r.link_us = median_agent(&o.agent_link_us);
    r.compute_us = median_agent(&o.agent_step_us);
    r.missed_deadlines = o.missed_ticks;
    r.overruns = o.overruns;
    r.loop_wall_s = o.loop_wall_s;
    r.warmup_ticks = 0;
    r.ticks = o.ticks_done;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bench_swarm_is_a_ring_with_two_leader_edges() {
        for n in [1, 2, 3, 16, 64] {
            let sc = bench_scenario(n, BenchMode::Lockstep, 2000).expect("valid");
            assert_eq!(sc.n_followers(), n);
            assert_eq!(sc.ticks(), 2000);
            assert_eq!(sc.obstacles.len(), BENCH_OBSTACLES);
            for i in 0..n {
                assert_eq!(sc.graph.has_leader_edge(i), i < 2, "n {n} i {i}");
                let want: Vec<usize> = match n {
                    1 => vec![],
                    2 => vec![1 - i],
                    _ => {
                        let mut v = vec![(i + n - 1) % n, (i + 1) % n];
                        v.sort_unstable();
                        v
                    }
                };
                assert_eq!(sc.graph.neighbours(i), want, "n {n} i {i}");
            }
        }
    }

    #[test]
    fn the_median_agent_is_taken_field_by_field() {
        let p = |p50: f64, max: f64| Percentiles {
            count: 10,
            p50,
            max,
            ..Percentiles::default()
        };
        let m = median_agent(&[
            p(1.0, 9.0),
            p(3.0, 7.0),
            p(2.0, 8.0),
            Percentiles::default(),
        ])
        .expect("three reported");
        assert_eq!((m.p50, m.max, m.count), (2.0, 8.0, 30));
        assert!(median_agent(&[Percentiles::default()]).is_none());
    }
}
