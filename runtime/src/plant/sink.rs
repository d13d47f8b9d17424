//! Where the plant's recorded ticks go: inline or a recorder thread.

use std::fs::File;
use std::io::BufWriter;
use std::sync::mpsc::{sync_channel, SyncSender};

use anyhow::{bail, Context, Result};
use dynamics::Plant;
use state::{World, V3};
use swarm::failsafe::Applied;
use swarm::record::{Recorder, RunMetrics};

/// One recorded tick for the recorder thread: world, reports, applied inputs, statuses.
pub(super) type Tick = (
    World,
    Vec<Option<state::AgentOutput>>,
    Vec<V3>,
    Vec<state::FollowerStatus>,
);

/// Where recorded ticks go. Lockstep records inline (deterministic, no extra
/// thread competing for the 2 cores); realtime hands ticks to a recorder
/// thread at normal priority, so that file-system stalls (writing
/// `trajectory.csv`) never delay a tick. Same recorder, same rows.
pub(super) enum RecordSink {
    Inline(Box<Recorder<BufWriter<File>>>),
    Thread {
        tx: Option<SyncSender<Tick>>,
        handle: std::thread::JoinHandle<Result<RunMetrics>>,
    },
}

impl RecordSink {
    /// `plant` is a copy of the initial plant: the recorder only uses it for
    /// the true disturbance Θ_i(t), a function of the scenario and t.
    pub(super) fn thread(mut rec: Recorder<BufWriter<File>>, plant: Plant) -> Result<Self> {
        let (tx, rx) = sync_channel::<Tick>(1 << 16);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || -> Result<RunMetrics> {
                // Back to normal scheduling (the plant thread may be SCHED_FIFO).
                // SAFETY: sched_setscheduler on the calling thread.
                unsafe {
                    let param = libc::sched_param { sched_priority: 0 };
                    libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
                }
                while let Ok((w, r, a, st)) = rx.recv() {
                    rec.record_full(&w, &plant, &r, Some(&a), Some(&st))
                        .context("writing trajectory.csv")?;
                }
                rec.finish().context("finishing trajectory.csv")
            })
            .context("starting the recorder thread")?;
        Ok(RecordSink::Thread {
            tx: Some(tx),
            handle,
        })
    }

    pub(super) fn record(&mut self, world: &World, plant: &Plant, t: &Applied) -> Result<()> {
        match self {
            RecordSink::Inline(r) => r
                .record_full(world, plant, &t.reports, Some(&t.inputs), Some(&t.status))
                .context("writing trajectory.csv"),
            RecordSink::Thread { tx, .. } => {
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

    pub(super) fn finish(self) -> Result<RunMetrics> {
        match self {
            RecordSink::Inline(r) => r.finish().context("finishing trajectory.csv"),
            RecordSink::Thread { mut tx, handle } => {
                drop(tx.take());
                handle
                    .join()
                    .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?
            }
        }
    }
}
