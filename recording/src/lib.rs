//! `run.mcap`: a recording of a run for Foxglove (File > Open local file)
//! or `rerun run.mcap`, written beside `trajectory.csv`.
//!
//! Channels (JSON messages, JSON-schema encoded; log time = simulated time,
//! ns; one message per channel every `output.mcap_decimation` ticks):
//!
//! | topic | schema | content |
//! | --- | --- | --- |
//! | `/scene` | `foxglove.SceneUpdate` | UAVs (spheres), the leader (cube), every obstacle as a translucent sphere of its safety radius d_ob, the formation targets p_0 + p_i* (small cubes), trails (line strips of the last 10 s, in every 5th scene) |
//! | `/follower/<i>` | `safeswarm.Follower` | p, v, u (applied), u_n, h_min, err, status, QP report (i 1-based) |
//! | `/agent/<i>/estimates` | `safeswarm.AgentEstimates` | the neighbour estimates agent i held, with their age in ticks (`source: "inbox"`); multi-process runs: only its own estimate (`source: "plant"`, the plant does not see the agents' inboxes) |
//! | `/log` | `foxglove.Log` | status changes, kills, restarts, cut-offs, divergence, the start, end and detection of every fault, at their ticks |
//!
//! Off the tick path: [`Mcap`] only copies a recorded tick into a bounded
//! channel; a thread of its own serialises and writes (zstd chunks).

mod scene;
pub mod schema;
mod writer;

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

use scenario::Scenario;
use state::{AgentOutput, FollowerStatus, World, V3};
use swarm::failsafe::Applied;
use swarm::faultlog::FaultReport;
use swarm::inbox::UsedEstimate;
use swarm::tap::Tap;

/// The file name beside `trajectory.csv`.
pub const FILE_NAME: &str = "run.mcap";

/// Recorded ticks the writer thread may lag behind before the tick loop waits.
const QUEUE: usize = 4096;

/// Why `run.mcap` could not be written.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    /// Creating or writing the file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer or reader failed.
    #[error("{path}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// A message could not be serialised.
    #[error("serialising a message: {0}")]
    Json(#[from] serde_json::Error),
    /// The writer thread could not start or panicked.
    #[error("the run.mcap writer thread: {0}")]
    Thread(String),
}

/// What the writer thread wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct McapStats {
    /// Recorded ticks (one message on `/scene`, each `/follower/<i>` and
    /// each `/agent/<i>/estimates` per tick).
    pub frames: u64,
    /// Messages on `/log`.
    pub logs: u64,
}

/// One recorded tick, as the writer thread gets it.
struct Frame {
    world: World,
    reports: Vec<Option<AgentOutput>>,
    inputs: Vec<V3>,
    status: Vec<FollowerStatus>,
    estimates: Option<Vec<Vec<UsedEstimate>>>,
}

/// What travels to the writer thread.
enum Msg {
    Frame(Box<Frame>),
    /// Follower `agent` (0-based) changed status at `tick`.
    Status {
        tick: u64,
        agent: usize,
        from: FollowerStatus,
        to: FollowerStatus,
    },
    Note {
        tick: u64,
        text: String,
    },
    Faults(Vec<FaultReport>),
}

/// The tick loop's end of `run.mcap`: decides which ticks are recorded and
/// hands copies to the writer thread.
pub struct Mcap {
    tx: Option<SyncSender<Msg>>,
    handle: Option<JoinHandle<Result<McapStats, McapError>>>,
    decimation: u64,
    last_status: Vec<FollowerStatus>,
}

impl Mcap {
    /// Create `dir/run.mcap` for `scenario` and start its writer thread;
    /// `on_thread_start` runs first on that thread (e.g. to leave a
    /// realtime scheduling policy the caller's thread has).
    pub fn start(
        dir: &Path,
        scenario: &Scenario,
        on_thread_start: impl FnOnce() + Send + 'static,
    ) -> Result<Self, McapError> {
        let path = dir.join(FILE_NAME);
        let file = swarm::outfile::create(&path).map_err(|source| McapError::Io {
            path: path.clone(),
            source,
        })?;
        let mut w = writer::Writer::new(file, &path, scenario)?;
        let (tx, rx) = sync_channel::<Msg>(QUEUE);
        let handle = std::thread::Builder::new()
            .name("mcap".into())
            .spawn(move || {
                on_thread_start();
                while let Ok(m) = rx.recv() {
                    w.write(m)?;
                }
                w.finish()
            })
            .map_err(|e| McapError::Thread(e.to_string()))?;
        Ok(Mcap {
            tx: Some(tx),
            handle: Some(handle),
            decimation: u64::from(scenario.output.mcap_decimation.max(1)),
            last_status: vec![FollowerStatus::Ok; scenario.n_followers()],
        })
    }

    /// Is tick `k` a recorded tick?
    pub fn records(&self, k: u64) -> bool {
        k.is_multiple_of(self.decimation)
    }

    fn send(&mut self, m: Msg) {
        // A failed writer keeps its error for `finish`; the run goes on.
        if self.tx.as_ref().is_some_and(|tx| tx.send(m).is_err()) {
            self.tx = None;
        }
    }

    /// Finish the file: the fault reports become `/log` lines at their
    /// ticks; waits for the writer thread.
    pub fn finish(mut self, faults: &[FaultReport]) -> Result<McapStats, McapError> {
        self.send(Msg::Faults(faults.to_vec()));
        drop(self.tx.take());
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(McapError::Thread("panicked".into())),
            None => Err(McapError::Thread("already finished".into())),
        }
    }
}

/// `run.mcap` as one of a run's outputs: the file being written, or why it
/// is not (neither: the scenario does not ask for it). The plant and the
/// in-process runner both keep their `run.mcap` in one; a file that cannot
/// be written costs only itself.
pub struct McapOutput {
    mcap: Option<Mcap>,
    error: Option<String>,
}

impl McapOutput {
    /// [`Mcap::start`] when the scenario's `[output] mcap` is on.
    pub fn start(
        dir: &Path,
        scenario: &Scenario,
        on_thread_start: impl FnOnce() + Send + 'static,
    ) -> Self {
        if !scenario.output.mcap {
            return McapOutput {
                mcap: None,
                error: None,
            };
        }
        match Mcap::start(dir, scenario, on_thread_start) {
            Ok(m) => McapOutput {
                mcap: Some(m),
                error: None,
            },
            Err(e) => McapOutput {
                mcap: None,
                error: Some(e.to_string()),
            },
        }
    }

    /// The file being written, if it is.
    pub fn mcap(&mut self) -> Option<&mut Mcap> {
        self.mcap.as_mut()
    }

    /// Why the file could not be started, if it could not.
    pub fn start_error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// Finish the file ([`Mcap::finish`]); `Some`: why it is not written.
    pub fn finish(self, faults: &[FaultReport]) -> Option<String> {
        match self.mcap {
            Some(m) => m.finish(faults).err().map(|e| e.to_string()),
            None => self.error,
        }
    }
}

impl Tap for Mcap {
    fn wants_estimates(&self, tick: u64) -> bool {
        self.records(tick)
    }

    fn tick(&mut self, world: &World, applied: &Applied, estimates: Option<&[Vec<UsedEstimate>]>) {
        let k = world.tick;
        for i in 0..self.last_status.len().min(applied.status.len()) {
            let (from, to) = (self.last_status[i], applied.status[i]);
            if from != to {
                self.last_status[i] = to;
                self.send(Msg::Status {
                    tick: k,
                    agent: i,
                    from,
                    to,
                });
            }
        }
        // The tick a run diverged is always recorded (its last).
        if self.records(k) || applied.status.contains(&FollowerStatus::Diverged) {
            self.send(Msg::Frame(Box::new(Frame {
                world: world.clone(),
                reports: applied.reports.clone(),
                inputs: applied.inputs.clone(),
                status: applied.status.clone(),
                estimates: estimates.map(<[_]>::to_vec),
            })));
        }
    }

    fn note(&mut self, tick: u64, text: &str) {
        self.send(Msg::Note {
            tick,
            text: text.to_string(),
        });
    }
}

/// Channels of an MCAP file as a reader sees them: topic → (schema name,
/// message count), and the log time range (ns).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Contents {
    /// topic → (schema name, messages).
    pub channels: std::collections::BTreeMap<String, (String, u64)>,
    /// First and last log time (ns).
    pub time_ns: Option<(u64, u64)>,
}

/// Read `bytes` (a whole MCAP file) with the `mcap` crate's reader.
pub fn contents(bytes: &[u8], path: &Path) -> Result<Contents, McapError> {
    let err = |source| McapError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let mut c = Contents::default();
    for m in mcap::MessageStream::new(bytes).map_err(err)? {
        let m = m.map_err(err)?;
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        let e = c
            .channels
            .entry(m.channel.topic.clone())
            .or_insert((schema, 0));
        e.1 += 1;
        let (lo, hi) = c.time_ns.unwrap_or((m.log_time, m.log_time));
        c.time_ns = Some((lo.min(m.log_time), hi.max(m.log_time)));
    }
    Ok(c)
}

/// Every message of `topic` in `bytes`, parsed as JSON, in file order.
pub fn messages(
    bytes: &[u8],
    path: &Path,
    topic: &str,
) -> Result<Vec<serde_json::Value>, McapError> {
    let err = |source| McapError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(bytes).map_err(err)? {
        let m = m.map_err(err)?;
        if m.channel.topic == topic {
            out.push(serde_json::from_slice(&m.data)?);
        }
    }
    Ok(out)
}
