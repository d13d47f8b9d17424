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

/// Back to normal scheduling on the calling thread (the plant's thread may
/// be SCHED_FIFO / SCHED_RR).
fn leave_realtime() {
    // SAFETY: sched_setscheduler on the calling thread.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
    }
}

/// `run.mcap` in the output directory, its writer thread at the normal
/// policy (its queue holds ~400 000 ticks at the default decimation; the
/// file is finished after the loop). A file that cannot be created is
/// reported and the run goes on without it.
///
/// Not `SCHED_IDLE`, as it was: that thread then got next to no CPU while
/// any other work ran on the machine (a build beside the run), and the
/// plant's end waited for it (a 30 s lockstep paper run, ~1 s of loop,
/// beside six busy processes took 38 and 50 s), and without
/// `CAP_SYS_NICE` a thread cannot leave `SCHED_IDLE` again. Under a
/// realtime plant every process of the loop is above it anyway; at the
/// normal policy (`--rt-priority off`) it measured no worse than at
/// `SCHED_IDLE` (3 alternated pairs each: realtime paper 20 s 0–1 missed
/// ticks in both, lockstep paper 100 s loop median 2.09 against 2.15 s).
pub(super) fn open_mcap(cfg: &ipc_types::LaunchConfig) -> McapOutput {
    let out = McapOutput::start(&cfg.out_dir, &cfg.scenario, leave_realtime);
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
                leave_realtime();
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
    }
    let e = mcap.finish(faults)?;
    tracing::warn!("run.mcap: {e}");
    Some(e)
}
