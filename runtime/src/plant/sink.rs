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

/// Back to normal scheduling (the plant thread may be SCHED_FIFO / SCHED_RR).
fn leave_realtime(policy: libc::c_int) {
    // SAFETY: sched_setscheduler on the calling thread.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, policy, &param);
    }
}

/// `run.mcap` in the output directory, its writer thread at SCHED_IDLE: it
/// runs only on CPU time no tick needs (its queue holds ~400 000 ticks at
/// the default decimation; the file is finished after the loop). A file
/// that cannot be created is reported and the run goes on without it.
pub(super) fn open_mcap(cfg: &ipc_types::LaunchConfig) -> McapOutput {
    let out = McapOutput::start(&cfg.out_dir, &cfg.scenario, || {
        leave_realtime(libc::SCHED_IDLE)
    });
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
    }
    let e = mcap.finish(faults)?;
    tracing::warn!("run.mcap: {e}");
    Some(e)
}
