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

use agent::{AgentInput, Controller, LeaderView, NeighbourEstimate, ObstacleView, PeerView, V3};
use plant::record::{AgentReport, Recorder, RunMetrics};
use plant::{Plant, World};
use scenario::Scenario;

/// How an in-process run ended.
pub struct InProcessOutcome {
    pub metrics: RunMetrics,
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
pub fn run(
    scenario: &Scenario,
    out_dir: &Path,
    mut progress: impl FnMut(u64, u64),
    stop: &AtomicBool,
) -> Result<InProcessOutcome> {
    let n = scenario.n_followers();
    let total = scenario.ticks();
    let csv_path = out_dir.join("trajectory.csv");
    let csv = File::create(&csv_path).with_context(|| format!("creating {}", csv_path.display()))?;
    let mut recorder = Recorder::new(scenario, BufWriter::with_capacity(1 << 20, csv))
        .context("starting the recorder")?;
    let mut plant = Plant::new(scenario);
    let mut controllers: Vec<Controller> = (0..n).map(|i| Controller::new(scenario, i)).collect();
    let neighbours: Vec<Vec<usize>> = (0..n).map(|i| scenario.graph.neighbours(i)).collect();
    let leader_edge: Vec<bool> = (0..n).map(|i| scenario.graph.has_leader_edge(i)).collect();
    let avoidance = scenario.safety.follower_avoidance;

    // Estimates published at tick k-1 (None before anything was published).
    let mut published: Vec<Option<(V3, V3)>> = vec![None; n];
    let mut next_published: Vec<Option<(V3, V3)>> = vec![None; n];
    let mut reports: Vec<Option<AgentReport>> = vec![None; n];
    let mut inputs: Vec<V3> = vec![V3::zeros(); n];
    let mut nb_buf: Vec<NeighbourEstimate> = Vec::with_capacity(n);

    let started = Instant::now();
    let mut done = 0u64;
    let stride = (total / 200).max(1);
    for k in 0..total {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let world = plant.world();
        let leader = LeaderView {
            p: world.leader.p,
            v: world.leader.v,
        };
        let all_obstacles = obstacle_views(&world);
        for i in 0..n {
            let me = world.followers[i];
            nb_buf.clear();
            for &j in &neighbours[i] {
                if let Some((chi, zeta)) = published[j] {
                    nb_buf.push(NeighbourEstimate { id: j, chi, zeta });
                }
            }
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
                neighbours: &nb_buf,
                obstacles: &all_obstacles,
                peers: &peers,
            };
            let out = controllers[i].step(&input);
            inputs[i] = out.u;
            next_published[i] = Some((out.chi, out.zeta));
            reports[i] = Some(report_of(&out));
        }
        recorder
            .record(&world, &plant, &reports)
            .context("writing trajectory.csv")?;
        std::mem::swap(&mut published, &mut next_published);
        plant.step(&inputs);
        done = k + 1;
        if done % stride == 0 {
            progress(done, total);
        }
    }
    progress(done, total);
    let metrics = recorder.finish().context("finishing trajectory.csv")?;
    Ok(InProcessOutcome {
        metrics,
        ticks_done: done,
        completed: done == total,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
