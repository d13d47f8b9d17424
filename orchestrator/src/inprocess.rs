//! `--in-process`: the plant and every agent's controller in one process, no
//! IPC, with the same one-tick delay on neighbour estimates as the
//! multi-process runtime. This is the reference for correctness (lockstep
//! must reproduce its `trajectory.csv` bit for bit) and the baseline for speed.
//!
//! Tick k, exactly as the multi-process tick protocol (DESIGN.md):
//! 1. the plant's world at tick k (followers, obstacles, leader);
//! 2. each agent i sees its own state, the leader only if a_i0 = 1, the
//!    estimates its graph neighbours published at tick k-1 (none at tick 0),
//!    and the obstacles/peers within its sensing radius; it computes its
//!    estimate and command;
//! 3. the recorder logs tick k; the plant integrates to tick k+1 with the
//!    commands held constant.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};

use agent::inbox::Inbox;
use agent::{AgentInput, Controller, LeaderView, ObstacleView, PeerView, V3};
use plant::failsafe::{Failsafe, Status as FailsafeStatus};
use plant::faultlog::{FaultLog, FaultReport};
use plant::record::{AgentReport, FollowerStatus, Recorder, RunMetrics};
use plant::{Plant, World};
use scenario::{Corruption, FaultKind, Scenario};

/// How an in-process run ended.
pub struct InProcessOutcome {
    pub metrics: RunMetrics,
    /// One report per scripted fault.
    pub faults: Vec<FaultReport>,
    /// What happened, in words (kills, restarts, followers cut off).
    pub events: Vec<String>,
    /// Commands the plant rejected (non-finite or outside U).
    pub rejected_commands: u64,
    pub ticks_done: u64,
    /// False when stopped early by `stop`.
    pub completed: bool,
    pub wall_s: f64,
}

/// Convert the plant's view of the world into what agent `i` senses.
/// The multi-process agent binary builds the same input from the world
/// message: identical values, identical order.
pub fn obstacle_views(world: &World) -> Vec<ObstacleView> {
    world
        .obstacles
        .iter()
        .enumerate()
        .map(|(id, o)| ObstacleView {
            id,
            p: o.p,
            v: o.v,
            a: o.a,
            radius: o.radius,
        })
        .collect()
}

/// Other followers as peers of follower `i`.
pub fn peer_views(world: &World, i: usize) -> Vec<PeerView> {
    world
        .followers
        .iter()
        .enumerate()
        .filter(|(j, _)| *j != i)
        .map(|(id, f)| PeerView { id, p: f.p, v: f.v })
        .collect()
}

/// Map the controller's output to the plain report the recorder takes.
pub fn report_of(out: &agent::AgentOutput) -> AgentReport {
    use plant::record::QpOutcome;
    let qp = match out.qp.status {
        agent::QpStatus::Disabled => QpOutcome::Disabled,
        agent::QpStatus::Skipped => QpOutcome::Skipped,
        agent::QpStatus::Solved => QpOutcome::Solved,
        agent::QpStatus::Relaxed => QpOutcome::Relaxed,
        agent::QpStatus::Failed => QpOutcome::Failed,
    };
    AgentReport {
        u: out.u,
        u_nominal: out.u_nominal,
        chi: out.chi,
        zeta: out.zeta,
        theta_hat: out.theta_hat,
        qp,
        solve_us: out.qp.solve_us,
        active_rows: out.qp.active_rows,
    }
}

/// Run `scenario` in this process, writing `trajectory.csv` into `out_dir`.
/// `progress(done, total)` is called every few thousand ticks; `stop` ends
/// the run early (partial results).
///
/// Scripted faults act as in the multi-process runtime: a killed or stalled
/// agent sends nothing (the plant applies the failsafe), a restarted one
/// starts with a fresh controller and an empty inbox, a corrupt one sends
/// what [`agent::corrupt_output`] says, and link faults act in each receiver's
/// [`Inbox`].
pub fn run(
    scenario: &Scenario,
    out_dir: &Path,
    mut progress: impl FnMut(u64, u64),
    stop: &AtomicBool,
) -> Result<InProcessOutcome> {
    let n = scenario.n_followers();
    let total = scenario.ticks();
    let csv_path = out_dir.join("trajectory.csv");
    let csv =
        File::create(&csv_path).with_context(|| format!("creating {}", csv_path.display()))?;
    let mut recorder = Recorder::new(scenario, BufWriter::with_capacity(1 << 20, csv))
        .context("starting the recorder")?;
    let mut plant = Plant::new(scenario);
    let mut controllers: Vec<Option<Controller>> =
        (0..n).map(|i| Some(Controller::new(scenario, i))).collect();
    let mut inboxes: Vec<Inbox> = (0..n).map(|i| Inbox::new(scenario, i)).collect();
    let neighbours: Vec<Vec<usize>> = (0..n).map(|i| scenario.graph.neighbours(i)).collect();
    let leader_edge: Vec<bool> = (0..n).map(|i| scenario.graph.has_leader_edge(i)).collect();
    let avoidance = scenario.safety.follower_avoidance;
    let u_max = V3::from(scenario.safety.u_max);
    let mut failsafe = Failsafe::new(scenario);
    let mut faultlog = FaultLog::new(scenario);
    let mut stalled = vec![false; n];
    let mut corrupt: Vec<Option<Corruption>> = vec![None; n];
    let mut cut_off = vec![false; n];
    let mut events: Vec<String> = Vec::new();

    // Estimates sent this tick: (from, sent tick, χ, ς).
    let mut sent: Vec<(usize, u64, V3, V3)> = Vec::with_capacity(n);
    let mut reports: Vec<Option<AgentReport>> = vec![None; n];
    let mut applied: Vec<V3> = vec![V3::zeros(); n];
    let mut status: Vec<FollowerStatus> = vec![FollowerStatus::Ok; n];

    let started = Instant::now();
    let mut done = 0u64;
    let stride = (total / 200).max(1);
    for k in 0..total {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        for f in &scenario.faults {
            let t = k as f64 * scenario.dt;
            if f.start_tick == k {
                match f.kind {
                    FaultKind::Kill { agent } => {
                        controllers[agent] = None;
                        events.push(format!("t={t:.3} follower {}: killed", agent + 1));
                    }
                    FaultKind::Stall { agent } => stalled[agent] = true,
                    FaultKind::Corrupt { agent, how } => corrupt[agent] = Some(how),
                    _ => {}
                }
            }
            if f.end_tick == Some(k) {
                match f.kind {
                    FaultKind::Kill { agent } => {
                        controllers[agent] = Some(Controller::new(scenario, agent));
                        inboxes[agent].clear();
                        events.push(format!("t={t:.3} follower {}: restarted", agent + 1));
                    }
                    FaultKind::Stall { agent } => stalled[agent] = false,
                    FaultKind::Corrupt { agent, .. } => corrupt[agent] = None,
                    _ => {}
                }
            }
        }
        let world = plant.world();
        let leader = LeaderView {
            p: world.leader.p,
            v: world.leader.v,
        };
        let all_obstacles = obstacle_views(&world);
        sent.clear();
        for i in 0..n {
            let me = world.followers[i];
            let mut command = None;
            let mut stale = false;
            reports[i] = None;
            if let (Some(ctrl), false) = (controllers[i].as_mut(), stalled[i]) {
                let nb = inboxes[i].current(k);
                stale = nb.len() < neighbours[i].len();
                // At tick 0 nobody has published yet: not a loss.
                let lost = k > 0 && !leader_edge[i] && nb.is_empty() && !neighbours[i].is_empty();
                if lost != cut_off[i] {
                    events.push(if lost {
                        format!(
                            "t={:.3} follower {}: no path to the leader (every neighbour silent); predicting with its own estimate",
                            world.t,
                            i + 1
                        )
                    } else {
                        format!("t={:.3} follower {}: hears a neighbour again", world.t, i + 1)
                    });
                }
                cut_off[i] = lost;
                // The controller applies the sensing radius itself.
                let peers = if avoidance {
                    peer_views(&world, i)
                } else {
                    Vec::new()
                };
                let input = AgentInput {
                    tick: k,
                    t: world.t,
                    p: me.p,
                    v: me.v,
                    leader: leader_edge[i].then_some(leader),
                    neighbours: nb,
                    obstacles: &all_obstacles,
                    peers: &peers,
                };
                let out = ctrl.step(&input);
                let (cmd, tick_sent, chi, zeta) = match corrupt[i] {
                    Some(how) => agent::corrupt_output(how, k, &out, &u_max),
                    None => (Some(out.u), k, out.chi, out.zeta),
                };
                command = cmd;
                sent.push((i, tick_sent, chi, zeta));
                let mut report = report_of(&out);
                if let Some(u) = cmd {
                    report.u = u;
                }
                reports[i] = Some(report);
            }
            let (u, fs) = failsafe.apply(i, k, command, &me.v);
            applied[i] = u;
            status[i] = if controllers[i].is_none() {
                FollowerStatus::Dead
            } else {
                match fs {
                    FailsafeStatus::Hold => FollowerStatus::Hold,
                    FailsafeStatus::Brake => FollowerStatus::Brake,
                    FailsafeStatus::Ok if stale => FollowerStatus::Stale,
                    FailsafeStatus::Ok => FollowerStatus::Ok,
                }
            };
        }
        for &(from, tick_sent, chi, zeta) in &sent {
            for &j in &neighbours[from] {
                inboxes[j].receive(from, tick_sent, chi, zeta);
            }
        }
        recorder
            .record_full(&world, &plant, &reports, Some(&applied), Some(&status))
            .context("writing trajectory.csv")?;
        faultlog.observe(&world, &status);
        plant.step(&applied);
        done = k + 1;
        if done.is_multiple_of(stride) {
            progress(done, total);
        }
    }
    progress(done, total);
    let metrics = recorder.finish().context("finishing trajectory.csv")?;
    Ok(InProcessOutcome {
        metrics,
        faults: faultlog.finish(),
        events,
        rejected_commands: failsafe.rejected().iter().sum(),
        ticks_done: done,
        completed: done == total,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
