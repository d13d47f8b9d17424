//! What each child process receives at start (over its stdin), the per-run
//! iceoryx2 isolation (prefix + root directory) and the clean-up of a run's
//! files (where roots live and when a run is dead: [`crate::root`]).
//!
//! Wire format on the child's stdin: a little-endian `u64` byte count, then
//! the [`LaunchConfig`] encoded with bincode 2 (serde, `config::standard()`).
//! The pipe stays open afterwards: a line `stop` asks the child to stop, end
//! of file means the orchestrator is gone.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, Path as IoxPath, SemanticString};
use scenario::{Mode, Scenario};
use serde::{Deserialize, Serialize};

use crate::IpcError;

/// Version of the launch/message protocol; a child refuses a different one.
pub const PROTOCOL_VERSION: u32 = 8;

/// Where POSIX shared memory lives on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Identity and iceoryx2 isolation of one run.
///
/// The prefix is `ss<orchestrator pid>x<nonce>_`; every shared-memory segment
/// iceoryx2 creates for the run starts with it, and the root directory is
/// `<base>/<run_id>/` in the user's base directory ([`crate::root`]). The pid
/// only keeps names apart and lets tests find a run's files; whether a run
/// is alive is decided by its lock, never by the pid.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunIds {
    /// `ss<pid>x<nonce>` (also used in service names).
    pub run_id: String,
    /// `<run_id>_`: the iceoryx2 file prefix.
    pub iox_prefix: String,
    /// The iceoryx2 root path of this run.
    pub iox_root: PathBuf,
}

impl RunIds {
    /// Fresh ids for a run owned by process `owner_pid`, rooted in `base`
    /// (unique within the process too: a counter and the clock make the nonce).
    pub fn new(base: &Path, owner_pid: u32) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let c = COUNTER.fetch_add(1, Ordering::Relaxed);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        // 32 bits of the clock and the counter: short names, no collision in
        // practice (the pid separates concurrent orchestrators of one pid
        // namespace, the nonce those of different ones; `RunRoot::create`
        // refuses a root that exists).
        let nonce = (now ^ (c.wrapping_mul(0x9E37_79B9_7F4A_7C15))) & 0xffff_ffff;
        let run_id = format!("ss{owner_pid}x{nonce:08x}");
        Self::from_run_id(base, &run_id)
    }

    /// Ids of an existing run id rooted in `base`.
    pub fn from_run_id(base: &Path, run_id: &str) -> Self {
        Self {
            run_id: run_id.to_string(),
            iox_prefix: format!("{run_id}_"),
            iox_root: base.join(run_id),
        }
    }

    /// The iceoryx2 configuration every process of this run uses.
    pub fn iox_config(&self) -> Result<Config, IpcError> {
        let mut cfg = Config::default();
        // A subscriber keeps this many slots for publishers that went away
        // with samples still queued (iceoryx2's default is 128) and walks
        // all of them on every receive: an empty receive cost 85 ns with
        // 128, 41 ns with 4 (measured in one process). Publishers leave a
        // run only when an agent is killed or restarted, and a slot is held
        // only while the departed publisher's samples are unread; iceoryx2
        // wants at least the subscriber's 2 borrowable samples.
        cfg.defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = 4;
        // iceoryx2 looks for dead nodes when a node is created or dropped
        // (every node of the run) and when a service is opened (every node
        // attached to it), reading and parsing each one's details: with 65
        // processes that is quadratic, and it was most of a 64-agent run's
        // set-up (1.3 s of 1.4 s) and shutdown. A run's nodes die only by a
        // kill (a fault): a restarted agent, which takes a dead one's
        // ports, searches ([`RunIds::iox_config_replacing`]); every run's
        // files go with its root at the end.
        cfg.global.node.cleanup_dead_nodes_on_creation = false;
        cfg.global.node.cleanup_dead_nodes_on_destruction = false;
        cfg.global.service.cleanup_dead_nodes_on_open = false;
        cfg.global.prefix =
            FileName::new(self.iox_prefix.as_bytes()).map_err(|e| IpcError::Config {
                message: format!("prefix {:?}: {e:?}", self.iox_prefix),
            })?;
        let root = self.iox_root.to_string_lossy();
        let mut root_s = root.to_string();
        if !root_s.ends_with('/') {
            root_s.push('/');
        }
        let p = IoxPath::new(root_s.as_bytes()).map_err(|e| IpcError::Config {
            message: format!("root {root_s:?}: {e:?}"),
        })?;
        cfg.global.set_root_path(&p);
        Ok(cfg)
    }

    /// [`RunIds::iox_config`] for a process that takes the place of a dead
    /// one (a restarted agent): iceoryx2 removes the dead nodes' ports when
    /// it creates this node and opens a service, so that their publisher
    /// slots are free.
    pub fn iox_config_replacing(&self) -> Result<Config, IpcError> {
        let mut cfg = self.iox_config()?;
        cfg.global.node.cleanup_dead_nodes_on_creation = true;
        cfg.global.service.cleanup_dead_nodes_on_open = true;
        Ok(cfg)
    }

    /// Remove every file of this run: `/dev/shm/<prefix>*` (including the
    /// `global_mgmt` segment iceoryx2 leaves even after a clean shutdown) and
    /// the root directory. Returns how many entries were removed.
    pub fn remove_files(&self) -> usize {
        remove_prefixed(Path::new(SHM_DIR), &self.iox_prefix)
            + remove_dir(&self.iox_root)
            + remove_prefixed(Path::new("/tmp"), &self.iox_prefix)
    }

    /// Files of this run that still exist (for checks and tests).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut v = list_prefixed(Path::new(SHM_DIR), &self.iox_prefix);
        if self.iox_root.exists() {
            v.push(self.iox_root.clone());
        }
        v.extend(list_prefixed(Path::new("/tmp"), &self.iox_prefix));
        v
    }
}

/// The run id `ss<pid>x<8 hex digits>` at the start of `name`, if any.
pub fn run_id_of(name: &str) -> Option<String> {
    let rest = name.strip_prefix("ss")?;
    let x = rest.find('x')?;
    if x == 0 || !rest[..x].bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let hex = rest[x + 1..].get(..8)?;
    if !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    Some(name[..2 + x + 1 + 8].to_string())
}

pub(crate) fn list_prefixed(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                v.push(e.path());
            }
        }
    }
    v
}

fn remove_prefixed(dir: &Path, prefix: &str) -> usize {
    let mut n = 0;
    for p in list_prefixed(dir, prefix) {
        let ok = if p.is_dir() {
            std::fs::remove_dir_all(&p).is_ok()
        } else {
            std::fs::remove_file(&p).is_ok()
        };
        n += ok as usize;
    }
    n
}

fn remove_dir(p: &Path) -> usize {
    if p.exists() && std::fs::remove_dir_all(p).is_ok() {
        1
    } else {
        0
    }
}

/// Which process a child is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Role {
    Plant,
    /// Follower with this 0-based index.
    Agent(u32),
    /// The plant host's bridge to the other hosts of a deployment
    /// ([`LaunchConfig::bridge`]).
    Bridge,
}

/// The control law an agent process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum LawChoice {
    /// The paper's controller (`control::Controller`).
    #[default]
    Paper,
    /// The bench's stand-in (`control::trivial::Trivial`): the runtime's
    /// loops measured without the controller's cost.
    Trivial,
}

/// Everything a child process needs, sent by the orchestrator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaunchConfig {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol: u32,
    pub role: Role,
    /// The resolved scenario (with the command line's overrides applied).
    pub scenario: Scenario,
    /// Lockstep or realtime (overrides `scenario.mode`).
    pub mode: Mode,
    pub run: RunIds,
    /// The run directory (the plant writes `trajectory.csv` there).
    pub out_dir: PathBuf,
    /// The orchestrator's pid: a child exits when it is gone.
    pub orchestrator_pid: u32,
    /// The plant's pid (agents exit when it is gone); 0 for the plant itself.
    pub plant_pid: u32,
    /// Pin the process to this CPU (None: let the scheduler place it).
    pub cpu: Option<usize>,
    /// Run at this realtime priority (1–99) if the system permits it (else
    /// the normal policy, with a warning in the log): lockstep SCHED_RR for
    /// every process, realtime SCHED_FIFO with the plant one above the
    /// agents (`runtime::sched`).
    pub rt_priority: Option<i32>,
    /// An agent started again during a run (restart after a kill): it joins
    /// at the plant's current tick, with a fresh controller and inbox, and
    /// does not wait for neighbours that may be dead.
    pub restart: bool,
    /// Agents: the control law to run.
    pub law: LawChoice,
    /// Plant: keep the figures' series in its final report
    /// (`RunMetrics::series`, ~8 MB of JSON at 64 followers); false: a run
    /// without figures leaves them empty.
    #[serde(default = "yes")]
    pub series: bool,
    /// Agents: the plant's publishers, the only senders they accept on the
    /// plant's services (the plant's own: default, unused).
    pub plant_ports: crate::PlantPorts,
    /// A run over several hosts: the deployment and where the plant host's
    /// bridge listens (`None` for a run on one host); the plant learns from
    /// it which followers are on other hosts.
    pub bridge: Option<BridgeLaunch>,
}

fn yes() -> bool {
    true
}

/// What the plant host's bridge needs beyond the run itself.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BridgeLaunch {
    pub deployment: scenario::Deployment,
    /// The Zenoh endpoint it listens on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: String,
}

impl LaunchConfig {
    /// Length-prefixed bincode frame (see the module docs).
    pub fn encode(&self) -> Result<Vec<u8>, IpcError> {
        let body = bincode::serde::encode_to_vec(self, bincode::config::standard())
            .map_err(|e| IpcError::Launch(format!("encode: {e}")))?;
        let mut out = Vec::with_capacity(body.len() + 8);
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Write the frame to `w` (the child's stdin) and flush.
    pub fn write_to(&self, w: &mut impl Write) -> Result<(), IpcError> {
        let bytes = self.encode()?;
        w.write_all(&bytes)
            .and_then(|_| w.flush())
            .map_err(|e| IpcError::Launch(format!("write: {e}")))
    }

    /// Read one frame from `r` (the child's stdin) and check the protocol version.
    pub fn read_from(r: &mut impl Read) -> Result<Self, IpcError> {
        let mut len = [0u8; 8];
        r.read_exact(&mut len)
            .map_err(|e| IpcError::Launch(format!("read length: {e}")))?;
        let len = u64::from_le_bytes(len);
        if len > 64 << 20 {
            return Err(IpcError::Launch(format!(
                "launch config of {len} bytes: not a safeswarm launch frame"
            )));
        }
        let mut body = vec![0u8; len as usize];
        r.read_exact(&mut body)
            .map_err(|e| IpcError::Launch(format!("read body: {e}")))?;
        let (cfg, used): (LaunchConfig, usize) =
            bincode::serde::decode_from_slice(&body, bincode::config::standard())
                .map_err(|e| IpcError::Launch(format!("decode: {e}")))?;
        if used != body.len() {
            return Err(IpcError::Launch(format!(
                "decode: {used} of {} bytes used",
                body.len()
            )));
        }
        if cfg.protocol != PROTOCOL_VERSION {
            return Err(IpcError::Launch(format!(
                "protocol {} but this binary speaks {PROTOCOL_VERSION} (mixed builds?)",
                cfg.protocol
            )));
        }
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_name_the_owner_pid_and_sit_in_the_base() {
        let base = Path::new("/tmp/safeswarm-test");
        let a = RunIds::new(base, 4242);
        let b = RunIds::new(base, 4242);
        assert_ne!(a.run_id, b.run_id);
        assert!(a.run_id.starts_with("ss4242x"), "{}", a.run_id);
        assert_eq!(
            run_id_of(&format!("{}abc.dynamic", a.iox_prefix)).as_deref(),
            Some(a.run_id.as_str())
        );
        assert_eq!(run_id_of(&a.run_id).as_deref(), Some(a.run_id.as_str()));
        assert!(a.iox_prefix.ends_with('_'));
        assert_eq!(a.iox_root, base.join(&a.run_id));
        assert_eq!(run_id_of("iox2_something"), None);
        assert_eq!(run_id_of("ss12xzz"), None);
        assert_eq!(run_id_of("ssx0123abcd"), None);
        assert_eq!(run_id_of("ss1x0123abc"), None);
        assert!(a.iox_config().is_ok());
    }
}
