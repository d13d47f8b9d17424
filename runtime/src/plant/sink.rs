//! Where the plant's recorded ticks go: `trajectory.csv` inline or on a
//! recorder thread, and `run.mcap` on a writer thread of its own.

use std::fs::File;
use std::sync::mpsc::{sync_channel, SyncSender};

use anyhow::{bail, Context, Result};
use dynamics::Plant;
use ipc_types::RunNote;
use recording::McapOutput;
use state::{World, V3};
use swarm::failsafe::Applied;
use swarm::faultlog::FaultReport;
use swarm::record::{Recorder, RunMetrics};
use swarm::tap::Tap;

/// One recorded tick for the recorder thread: world, reports, applied inputs, statuses.
pub(super) type Tick = (
    World,
    Vec<Option<state::AgentOutput>>,
    Vec<V3>,
    Vec<state::FollowerStatus>,
);

/// Where `trajectory.csv` rows go. Lockstep records inline (deterministic,
/// no extra thread competing for the 2 cores); realtime hands ticks to a
/// recorder thread at normal priority, so that file-system stalls (writing
/// `trajectory.csv`) never delay a tick. Same recorder, same rows.
enum Csv {
    Inline(Box<Recorder<File>>),
    Thread {
        tx: Option<SyncSender<Tick>>,
        handle: std::thread::JoinHandle<Result<RunMetrics>>,
    },
}

/// Where recorded ticks go: the CSV, and `run.mcap` when the scenario
/// asks for it (its tick loop side only copies the recorded ticks into
/// the writer thread's queue; [`recording::Mcap`]).
pub(super) struct RecordSink {
    csv: Csv,
    mcap: McapOutput,
}

/// Set the scheduling policy of `thread` (priority 0: `SCHED_OTHER`,
/// `SCHED_BATCH`, `SCHED_IDLE`). Whether it took: leaving `SCHED_IDLE`
/// needs `CAP_SYS_NICE` (or a permissive `RLIMIT_NICE`).
fn set_policy(thread: libc::pthread_t, policy: libc::c_int) -> bool {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `thread` is a live thread of this process; `param` is valid.
    unsafe { libc::pthread_setschedparam(thread, policy, &param) == 0 }
}

/// Leave a realtime policy the plant's thread may have, on the calling thread.
fn leave_realtime(policy: libc::c_int) {
    // SAFETY: pthread_self has no preconditions.
    set_policy(unsafe { libc::pthread_self() }, policy);
}

/// The policy of `run.mcap`'s writer thread, below every tick. Under a
/// realtime plant (SCHED_FIFO / SCHED_RR: every process of the loop is
/// then above any normal thread) it is `SCHED_OTHER`; only a plant at a
/// normal policy (`--rt-priority off`, or not permitted) puts it at
/// `SCHED_IDLE`, where it runs on CPU time no tick needs. Not `SCHED_IDLE`
/// when it need not be: that thread gets next to no CPU while any other
/// work runs on the machine (a build beside the run), and the plant's end
/// waits for it (measured: a 100 s lockstep paper run beside six busy
/// processes had not ended after 120 s).
fn mcap_writer_policy() -> libc::c_int {
    // SAFETY: sched_getscheduler on the calling thread.
    match unsafe { libc::sched_getscheduler(0) } {
        libc::SCHED_FIFO | libc::SCHED_RR => libc::SCHED_OTHER,
        _ => libc::SCHED_IDLE,
    }
}

/// `run.mcap` in the output directory, its writer thread at
/// [`mcap_writer_policy`] (its queue holds ~400 000 ticks at the default
/// decimation; the file is finished after the loop). A file that cannot be
/// created is reported and the run goes on without it.
pub(super) fn open_mcap(cfg: &ipc_types::LaunchConfig) -> McapOutput {
    let policy = mcap_writer_policy();
    let out = McapOutput::start(&cfg.out_dir, &cfg.scenario, move || leave_realtime(policy));
    if let Some(e) = out.start_error() {
        tracing::warn!("run.mcap not written: {e}");
    }
    out
}

impl RecordSink {
    /// `trajectory.csv` written on the plant's thread.
    pub(super) fn inline(rec: Recorder<File>, mcap: McapOutput) -> Self {
        RecordSink {
            csv: Csv::Inline(Box::new(rec)),
            mcap,
        }
    }

    /// `trajectory.csv` written on a recorder thread. `plant` is a copy of
    /// the initial plant: the recorder only uses it for the true
    /// disturbance Θ_i(t), a function of the scenario and t.
    pub(super) fn thread(mut rec: Recorder<File>, plant: Plant, mcap: McapOutput) -> Result<Self> {
        let (tx, rx) = sync_channel::<Tick>(1 << 16);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || -> Result<RunMetrics> {
                leave_realtime(libc::SCHED_OTHER);
                while let Ok((w, r, a, st)) = rx.recv() {
                    rec.record_full(&w, &plant, &r, Some(&a), Some(&st))
                        .context("recording a tick")?;
                }
                rec.finish().context("finishing trajectory.csv")
            })
            .context("starting the recorder thread")?;
        Ok(RecordSink {
            csv: Csv::Thread {
                tx: Some(tx),
                handle,
            },
            mcap,
        })
    }

    pub(super) fn record(&mut self, world: &World, plant: &Plant, t: &Applied) -> Result<()> {
        if let Some(m) = self.mcap.mcap() {
            // The plant does not see the agents' inboxes: no estimates.
            m.tick(world, t, None);
        }
        match &mut self.csv {
            Csv::Inline(r) => r
                .record_full(world, plant, &t.reports, Some(&t.inputs), Some(&t.status))
                .context("recording the tick"),
            Csv::Thread { tx, .. } => {
                let ok = tx.as_ref().is_some_and(|tx| {
                    tx.send((
                        world.clone(),
                        t.reports.clone(),
                        t.inputs.clone(),
                        t.status.clone(),
                    ))
                    .is_ok()
                });
                if ok {
                    Ok(())
                } else {
                    bail!("the recorder thread stopped")
                }
            }
        }
    }

    /// Finish `trajectory.csv`; `run.mcap` is finished by [`finish_mcap`]
    /// once the fault reports exist.
    pub(super) fn finish(self) -> Result<(RunMetrics, McapOutput)> {
        let metrics = match self.csv {
            Csv::Inline(r) => r.finish().context("finishing trajectory.csv")?,
            Csv::Thread { mut tx, handle } => {
                drop(tx.take());
                handle
                    .join()
                    .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))??
            }
        };
        Ok((metrics, self.mcap))
    }
}

/// The plant's run-log lines and the fault reports into `run.mcap`, then
/// close it. `Some`: why it is not written (the run's other results stand).
pub(super) fn finish_mcap(
    mut mcap: McapOutput,
    notes: &[RunNote],
    faults: &[FaultReport],
) -> Option<String> {
    if let Some(m) = mcap.mcap() {
        for n in notes {
            m.note(n.tick, &n.text);
        }
        // The loop is over: what is left of the file is the plant's own
        // end, at a normal policy (from SCHED_IDLE only where permitted).
        if let Some(t) = m.writer_thread() {
            set_policy(t, libc::SCHED_OTHER);
        }
    }
    let e = mcap.finish(faults)?;
    tracing::warn!("run.mcap: {e}");
    Some(e)
}
