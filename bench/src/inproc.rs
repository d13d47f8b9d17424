//! The in-process baseline: the plant and every agent as threads of one
//! process, the same tick protocol and the same message structs over
//! crossbeam channels (the world is shared behind an `Arc`, as a zero-copy
//! sample is shared; everything else is copied). The commands go up
//! through a [`Mailbox`] rather than a channel (see there why).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use crossbeam_channel::{unbounded, Receiver, Sender};
use ipc_types::{CommandMsg, EstimateMsg, LeaderMsg, WorldMsg};
use runtime::wait::{Backoff, WaitPolicy};

use super::common::{AgentCore, Tracks};
use super::proto::{self, now_ns, BenchMode, NodeReport};

enum Down {
    Leader(LeaderMsg),
    World(Arc<WorldMsg>),
    Stop,
}

/// The agents' commands on their way to the plant: a queue behind a mutex,
/// and a condition variable the realtime plant sleeps on.
///
/// Not a lock-free channel: in realtime the plant runs above the agents
/// (SCHED_FIFO, as the runtime's plant), and the reader of crossbeam's
/// queues spins and yields on a slot that a sender has reserved but not
/// written yet. When that sender is an agent preempted by the plant on the
/// plant's own core, a yield never reaches it: at 64 agents the bench hung
/// this way (the plant in `wait_write`, 64 agents blocked behind it). A
/// contended mutex puts the plant to sleep instead, and the agent finishes.
struct Mailbox {
    state: Mutex<Up>,
    wake: Condvar,
}

struct Up {
    commands: Vec<CommandMsg>,
    /// The plant sleeps on `wake` (only then does a sender notify).
    plant_waiting: bool,
    /// Agent threads still running.
    agents: usize,
}

enum Take {
    Got,
    Empty,
    AllGone,
}

impl Mailbox {
    fn new(agents: usize) -> Self {
        Self {
            state: Mutex::new(Up {
                commands: Vec::with_capacity(agents),
                plant_waiting: false,
                agents,
            }),
            wake: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Up> {
        // A panicking agent thread is reported by its join; the queue
        // itself stays consistent (a push or a swap).
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn send(&self, c: CommandMsg) {
        let mut up = self.lock();
        up.commands.push(c);
        let wake = up.plant_waiting;
        drop(up);
        if wake {
            self.wake.notify_one();
        }
    }

    /// An agent thread ends (also when it unwinds).
    fn leave(&self) {
        let mut up = self.lock();
        up.agents = up.agents.saturating_sub(1);
        let wake = up.plant_waiting;
        drop(up);
        if wake {
            self.wake.notify_one();
        }
    }

    /// Move what has arrived into `out`; with `until`, sleep until
    /// something arrives or that instant passes.
    fn take(&self, out: &mut Vec<CommandMsg>, until: Option<Instant>) -> Take {
        let mut up = self.lock();
        loop {
            if !up.commands.is_empty() {
                std::mem::swap(&mut up.commands, out);
                return Take::Got;
            }
            if up.agents == 0 {
                return Take::AllGone;
            }
            let left = until.map_or(Duration::ZERO, |u| {
                u.saturating_duration_since(Instant::now())
            });
            if left.is_zero() {
                return Take::Empty;
            }
            up.plant_waiting = true;
            up = self
                .wake
                .wait_timeout(up, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
            up.plant_waiting = false;
        }
    }
}

/// Calls [`Mailbox::leave`] when an agent thread ends, however it ends.
struct Leave(Arc<Mailbox>);

impl Drop for Leave {
    fn drop(&mut self) {
        self.0.leave();
    }
}

/// Per-thread CPU placement and the runtime's scheduling policy.
fn setup_thread(cpu: Option<usize>, mode: BenchMode, seat: runtime::sched::Seat) {
    if let Some(c) = cpu {
        runtime::child::pin_to_cpu(c);
    }
    super::schedule_like_the_runtime(mode, seat);
}

/// Run one measurement; returns (plant report, agent reports).
pub fn run(
    n: usize,
    mode: BenchMode,
    ticks: u64,
    warmup: u64,
    dt_ns: u64,
    cpus: &[Option<usize>],
    interrupted: &AtomicBool,
) -> Result<(NodeReport, Vec<NodeReport>)> {
    let mailbox = Arc::new(Mailbox::new(n));
    let mut down_tx: Vec<Sender<Down>> = Vec::with_capacity(n);
    let mut down_rx: Vec<Option<Receiver<Down>>> = Vec::with_capacity(n);
    for _ in 0..n {
        let (t, r) = unbounded();
        down_tx.push(t);
        down_rx.push(Some(r));
    }
    // Directed links j -> i.
    let mut est_tx: Vec<Vec<Sender<EstimateMsg>>> = vec![Vec::new(); n];
    let mut est_rx: Vec<Vec<Receiver<EstimateMsg>>> = (0..n).map(|_| Vec::new()).collect();
    for (i, rx) in est_rx.iter_mut().enumerate() {
        for j in proto::neighbours(i, n) {
            let (t, r) = unbounded();
            est_tx[j].push(t);
            rx.push(r);
        }
    }
    let cpu_of = |slot: usize| cpus.get(slot).copied().flatten();
    let mut handles = Vec::with_capacity(n);
    for i in 0..n {
        let rx = down_rx[i].take().ok_or_else(|| anyhow!("channel taken"))?;
        let my_tx = std::mem::take(&mut est_tx[i]);
        let my_rx = std::mem::take(&mut est_rx[i]);
        let leave = Leave(Arc::clone(&mailbox));
        let cpu = cpu_of(i + 1);
        handles.push(
            std::thread::Builder::new()
                .name(format!("bench-agent-{i}"))
                .spawn(move || -> NodeReport {
                    let leave = leave;
                    setup_thread(cpu, mode, runtime::sched::Seat::Agent);
                    let mut core = AgentCore::new(i, my_rx.len(), warmup);
                    loop {
                        let w = match rx.recv() {
                            Ok(Down::World(w)) => w,
                            Ok(Down::Leader(l)) => {
                                core.leader(l);
                                continue;
                            }
                            Ok(Down::Stop) | Err(_) => break,
                        };
                        for (slot, r) in my_rx.iter().enumerate() {
                            while let Ok(e) = r.try_recv() {
                                core.estimate(slot, e);
                            }
                        }
                        let (est, c) = core.step(&w);
                        for t in &my_tx {
                            let _ = t.send(est);
                        }
                        leave.0.send(c);
                        core.after_send();
                    }
                    core.report()
                })
                .map_err(|e| anyhow!("starting an agent thread: {e}"))?,
        );
    }
    // The plant is a thread of its own too: the caller's placement and
    // scheduling stay untouched.
    let cpu = cpu_of(0);
    let plant = std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name("bench-plant".into())
            .spawn_scoped(scope, || {
                setup_thread(cpu, mode, runtime::sched::Seat::Plant);
                let r = plant(mode, ticks, warmup, dt_ns, &down_tx, &mailbox, interrupted);
                for t in &down_tx {
                    let _ = t.send(Down::Stop);
                }
                r
            })
            .map_err(|e| anyhow!("starting the plant thread: {e}"))?
            .join()
            .map_err(|_| anyhow!("the plant thread panicked"))
    })?;
    let mut agents = Vec::with_capacity(n);
    for h in handles {
        agents.push(h.join().map_err(|_| anyhow!("an agent thread panicked"))?);
    }
    Ok((plant?, agents))
}

fn plant(
    mode: BenchMode,
    ticks: u64,
    warmup: u64,
    dt_ns: u64,
    down: &[Sender<Down>],
    cmds: &Mailbox,
    interrupted: &AtomicBool,
) -> Result<NodeReport> {
    let n = down.len();
    let realtime = mode == BenchMode::Realtime;
    let dt = dt_ns as f64 * 1e-9;
    let period = Duration::from_nanos(dt_ns);
    let mut tracks = Tracks::new(n, warmup);
    let mut msg = WorldMsg::default();
    let mut got = Vec::with_capacity(n);
    let t0 = Instant::now();
    let start = Instant::now() + Duration::from_millis(1);
    for k in 0..ticks {
        if interrupted.load(Ordering::Relaxed) {
            bail!("interrupted");
        }
        let deadline = start + period * (k as u32);
        if realtime {
            tracks.start_realtime_tick(k, deadline, period);
        }
        proto::fill_world(&mut msg, k, n, dt);
        let l = proto::leader(k, dt);
        for (i, t) in down.iter().enumerate() {
            if proto::has_leader_edge(i) {
                let _ = t.send(Down::Leader(l));
            }
        }
        let t_pub = now_ns();
        let shared = Arc::new(msg);
        for t in down {
            if t.send(Down::World(Arc::clone(&shared))).is_err() {
                bail!("an agent thread is gone");
            }
        }
        tracks.publish(k, t_pub);
        // As the runtime's plant: lockstep yield-polls (every thread of
        // the round at one priority), realtime sleeps until a command
        // arrives or the next deadline nears.
        let next = deadline + period - Duration::from_micros(30);
        let mut backoff = Backoff::new(WaitPolicy::LOCKSTEP);
        loop {
            if !realtime && tracks.outstanding(k) == 0 {
                break;
            }
            let until = realtime.then_some(next);
            match cmds.take(&mut got, until) {
                Take::Got => {
                    for c in got.drain(..) {
                        tracks.command(&c, now_ns);
                        proto::apply_command(&mut msg, &c, dt);
                    }
                    backoff = Backoff::new(WaitPolicy::LOCKSTEP);
                }
                Take::Empty if realtime => break,
                Take::Empty if backoff.elapsed() > Duration::from_secs(5) => {
                    bail!("tick {k}: commands missing for 5 s")
                }
                Take::Empty => backoff.idle_sleep(),
                Take::AllGone => bail!("every agent thread is gone"),
            }
        }
        if realtime {
            tracks.deadline(k);
        }
    }
    Ok(tracks.report(ticks, t0.elapsed().as_secs_f64()))
}
