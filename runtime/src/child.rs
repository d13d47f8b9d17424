//! Plumbing shared by the `plant` and `agent` processes: reading the launch
//! configuration, the report channel to the orchestrator ([`EventWriter`],
//! non-blocking), stop requests and
//! liveness of the orchestrator and of peers.
//!
//! A child stops when any of these happens:
//! - SIGTERM or SIGINT (a child sets `PR_SET_PDEATHSIG = SIGTERM` first
//!   thing, so the death of the process that started it delivers one),
//! - a line `stop` on stdin, or end of file on stdin (the orchestrator's end
//!   of the pipe closed: it is gone),
//! - the orchestrator (or, for agents, the plant) is no longer alive
//!   ([`Liveness::check`], polled during every wait).

use std::fs::File;
use std::io::BufRead;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use ipc_types::launch::LaunchConfig;
use ipc_types::IpcError;

use crate::sched;

/// Why a child stops early.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    /// `stop` line on stdin.
    Requested,
    /// SIGTERM/SIGINT.
    Signal,
    /// The orchestrator is gone (stdin closed, parent changed or died).
    OrchestratorGone,
    /// The plant is gone (agents).
    PlantGone,
}

impl StopCause {
    pub fn as_str(self) -> &'static str {
        match self {
            StopCause::Requested => "stop requested",
            StopCause::Signal => "signal",
            StopCause::OrchestratorGone => "orchestrator gone",
            StopCause::PlantGone => "plant gone",
        }
    }
}

static SIGNALLED: AtomicBool = AtomicBool::new(false);
/// Set by SIGCONT: the process was stopped (a `stall`) and resumed.
static CONTINUED: AtomicBool = AtomicBool::new(false);
/// 0 = none, else a `StopCause` code set by the stdin watcher.
static STDIN_STOP: AtomicU8 = AtomicU8::new(0);
/// Other lines from the orchestrator (commands), and a cheap "any?" flag.
static COMMANDS: Mutex<Vec<String>> = Mutex::new(Vec::new());
static HAS_COMMANDS: AtomicBool = AtomicBool::new(false);

/// Lines other than `stop` the orchestrator wrote on stdin since the last
/// call (e.g. [`ipc_types::PlantCommand`]s). One atomic load when there are none.
pub fn take_commands() -> Vec<String> {
    if !HAS_COMMANDS.load(Ordering::Acquire) {
        return Vec::new();
    }
    let mut q = COMMANDS.lock().unwrap_or_else(|e| e.into_inner());
    HAS_COMMANDS.store(false, Ordering::Release);
    std::mem::take(&mut *q)
}

extern "C" fn on_term(_sig: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

extern "C" fn on_cont(_sig: libc::c_int) {
    CONTINUED.store(true, Ordering::SeqCst);
}

/// True (once) if the process was resumed by SIGCONT since the last call:
/// it was stopped (a `stall`), and its peers went on without it. One atomic
/// load when it was not.
#[inline]
pub fn take_continued() -> bool {
    CONTINUED.load(Ordering::Relaxed) && CONTINUED.swap(false, Ordering::AcqRel)
}

/// A pending stop request, if any (cheap: two atomic loads).
#[inline]
pub fn stop_requested() -> Option<StopCause> {
    if SIGNALLED.load(Ordering::Relaxed) {
        return Some(StopCause::Signal);
    }
    match STDIN_STOP.load(Ordering::Relaxed) {
        0 => None,
        1 => Some(StopCause::Requested),
        _ => Some(StopCause::OrchestratorGone),
    }
}

pub use crate::outbox::EventWriter;

/// Start-up of a child process: signal handlers, a private report channel
/// (the real stdout; fd 1 is then pointed at stderr so that stray prints
/// cannot corrupt the event stream), the launch configuration from stdin, a
/// watcher thread on the rest of stdin, and optional CPU pinning. The
/// process log ([`crate::log`]) is ready from the first line.
pub fn start() -> Result<(LaunchConfig, EventWriter), IpcError> {
    // SIGTERM when the thread that started this process dies, even by
    // SIGKILL: set here, not between fork and exec, so that the starter can
    // use posix_spawn. Whether it died before this took effect is checked
    // once the launch configuration names it (below).
    // SAFETY: prctl with plain integers.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGTERM as libc::c_ulong,
            0,
            0,
            0,
        );
    }
    crate::log::init();
    // SAFETY: installing a handler that only stores to an atomic is
    // async-signal-safe; the fd juggling happens before any other thread exists.
    let events = unsafe {
        libc::signal(libc::SIGTERM, on_term as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_term as *const () as libc::sighandler_t);
        // A handler does not change what SIGCONT does (the process resumes).
        libc::signal(libc::SIGCONT, on_cont as *const () as libc::sighandler_t);
        let fd = libc::dup(1);
        if fd < 0 {
            return Err(IpcError::Launch("cannot duplicate stdout".into()));
        }
        libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC);
        libc::dup2(2, 1);
        EventWriter::new(File::from_raw_fd(fd))
    };
    let stdin = std::io::stdin();
    let mut lock = stdin.lock();
    let cfg = LaunchConfig::read_from(&mut lock)?;
    drop(lock);
    // SAFETY: getppid has no preconditions.
    let parent = unsafe { libc::getppid() } as u32;
    if cfg.orchestrator_pid != 0 && parent != cfg.orchestrator_pid {
        return Err(IpcError::Launch(format!(
            "started by process {} which is gone (now a child of {parent})",
            cfg.orchestrator_pid
        )));
    }
    let who = match cfg.role {
        ipc_types::Role::Plant => "plant".to_string(),
        ipc_types::Role::Agent(i) => ipc_types::agent_node_name(i as usize),
        ipc_types::Role::Bridge => "bridge".to_string(),
    };
    crate::log::set_role(who);
    tracing::info!(
        "started: run {}, {:?}, {} followers{}",
        cfg.run.run_id,
        cfg.mode,
        cfg.scenario.n_followers(),
        if cfg.restart { ", restarted" } else { "" }
    );
    std::thread::Builder::new()
        .name("stdin-watch".into())
        .spawn(|| {
            // SIGCONT's handler must run on the main thread: a resumed
            // process's threads all continue at once, and were the handler
            // to run here the main thread could take a world before the
            // flag is set (`take_continued`; seen as a rare stall mismatch).
            // SAFETY: a signal set on the stack, this thread's own mask.
            unsafe {
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::sigaddset(&mut set, libc::SIGCONT);
                libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            }
            let stdin = std::io::stdin();
            let mut lines = stdin.lock();
            let mut line = String::new();
            loop {
                line.clear();
                match lines.read_line(&mut line) {
                    Ok(0) | Err(_) => {
                        STDIN_STOP.store(2, Ordering::SeqCst);
                        return;
                    }
                    Ok(_) if line.trim() == "stop" => {
                        // Keep watching: EOF afterwards is expected.
                        let _ =
                            STDIN_STOP.compare_exchange(0, 1, Ordering::SeqCst, Ordering::SeqCst);
                    }
                    Ok(_) if !line.trim().is_empty() => {
                        let mut q = COMMANDS.lock().unwrap_or_else(|e| e.into_inner());
                        q.push(line.trim().to_string());
                        HAS_COMMANDS.store(true, Ordering::Release);
                    }
                    Ok(_) => {}
                }
            }
        })
        .map_err(|e| IpcError::Launch(format!("cannot start the stdin watcher: {e}")))?;
    if let Some(cpu) = cfg.cpu {
        pin_to_cpu(cpu);
    }
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    Ok((cfg, events))
}

/// Enter the tick loop's scheduling policy (`crate::sched`): the plant
/// when its loop begins, an agent once it has announced its ports (it then
/// only naps until the first world). Not at start: during set-up (65
/// processes opening their ports) a realtime policy would only starve the
/// orchestrator that is still starting the others.
pub fn enter_tick_loop(cfg: &LaunchConfig) {
    let seat = match cfg.role {
        ipc_types::Role::Plant => sched::Seat::Plant,
        ipc_types::Role::Bridge => sched::Seat::Bridge,
        ipc_types::Role::Agent(_) => sched::Seat::Agent,
    };
    let policy = sched::policy_for(cfg.mode, seat, cfg.rt_priority);
    if let Err((_, e)) = sched::apply(policy, cfg.mode == scenario::Mode::Realtime) {
        tracing::warn!(
            "scheduling: {policy:?} not permitted ({e}); running under the normal policy"
        );
    }
}

/// Pin the calling thread (the process' main thread) to one CPU. Best effort.
pub fn pin_to_cpu(cpu: usize) {
    // SAFETY: plain libc calls on a zeroed cpu_set_t.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// True if process `pid` exists and is not a zombie (a dead child its parent
/// has not reaped yet still answers `kill(pid, 0)`, so read `/proc`).
pub fn pid_alive(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => match s.rfind(')') {
            Some(i) => !matches!(
                s[i + 1..].trim_start().chars().next(),
                Some('Z' | 'X' | 'x')
            ),
            None => true,
        },
        Err(_) => false,
    }
}

/// The scheduler state letter of process `pid` (`R`, `S`, `T` stopped,
/// `t` traced, `Z` zombie, ...), None if it does not exist.
pub fn proc_state(pid: u32) -> Option<char> {
    if pid == 0 {
        return None;
    }
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let i = s.rfind(')')?;
    s[i + 1..].trim_start().chars().next()
}

/// Whether `sig`, sent to `pid`, has taken effect: `Kill` the process is
/// gone (a zombie counts as gone), `Stop` it is no longer running (stopped,
/// or gone), `Cont` at once.
pub fn took_effect(pid: u32, sig: ipc_types::RemoteSignal) -> bool {
    match sig {
        ipc_types::RemoteSignal::Kill => !pid_alive(pid),
        ipc_types::RemoteSignal::Stop => !matches!(proc_state(pid), Some('R' | 'S' | 'D')),
        ipc_types::RemoteSignal::Cont => true,
    }
}

/// Send `sig` to `pid` (no-op for pid 0). True if the signal was sent.
pub fn send_signal(pid: u32, sig: i32) -> bool {
    if pid == 0 {
        return false;
    }
    // SAFETY: kill(2) with plain integers.
    unsafe { libc::kill(pid as libc::pid_t, sig) == 0 }
}

/// Watches one process through a pidfd (`pidfd_open(2)`): whether it has
/// ended is one `poll(2)` with no wait, where [`pid_alive`] reads `/proc`
/// (an open, a stat, up to five reads and a close: ~14 system calls, which
/// cost 64 agents ~100 µs a tick on this project's VM). Falls back to
/// [`pid_alive`] where pidfds are missing.
#[derive(Debug)]
pub struct Watch {
    pid: u32,
    fd: Option<OwnedFd>,
}

impl Watch {
    pub fn new(pid: u32) -> Self {
        // SAFETY: pidfd_open with plain integers; a non-negative result is
        // a new descriptor that this process owns.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        let fd = (pid != 0 && fd >= 0).then(|| {
            // SAFETY: a fresh descriptor, owned from here on.
            unsafe { OwnedFd::from_raw_fd(fd as i32) }
        });
        Self { pid, fd }
    }

    /// True while the process runs (a zombie has ended).
    pub fn alive(&self) -> bool {
        let Some(fd) = &self.fd else {
            return pid_alive(self.pid);
        };
        let mut p = libc::pollfd {
            fd: fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, no wait.
        let r = unsafe { libc::poll(&mut p, 1, 0) };
        // A pidfd turns readable when its process ends.
        !(r > 0 && p.revents != 0)
    }
}

/// Periodic liveness check of the orchestrator (and the plant, for agents).
pub struct Liveness {
    orchestrator: u32,
    plant: Option<Watch>,
    last: Instant,
    every: Duration,
}

impl Liveness {
    pub fn new(cfg: &LaunchConfig) -> Self {
        Self {
            orchestrator: cfg.orchestrator_pid,
            plant: (cfg.plant_pid != 0).then(|| Watch::new(cfg.plant_pid)),
            last: Instant::now(),
            every: Duration::from_millis(10),
        }
    }

    /// Stop requests (cheap, every call) and liveness (every 10 ms).
    pub fn check(&mut self) -> Result<(), StopCause> {
        if let Some(c) = stop_requested() {
            return Err(c);
        }
        if self.last.elapsed() < self.every {
            return Ok(());
        }
        self.check_now()
    }

    /// Liveness now, regardless of the period.
    pub fn check_now(&mut self) -> Result<(), StopCause> {
        self.last = Instant::now();
        if let Some(c) = stop_requested() {
            return Err(c);
        }
        // The orchestrator is this process' parent: when it ends, this
        // process is given another parent at once (before the orchestrator
        // is even a zombie), so the parent's pid is the whole check.
        // SAFETY: getppid has no preconditions.
        let ppid = unsafe { libc::getppid() } as u32;
        if self.orchestrator != 0 && ppid != self.orchestrator {
            return Err(StopCause::OrchestratorGone);
        }
        if let Some(p) = &self.plant {
            if !p.alive() {
                return Err(StopCause::PlantGone);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_watch_sees_a_process_end() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep(1) starts");
        let w = Watch::new(child.id());
        assert!(w.fd.is_some(), "pidfd_open works here");
        assert!(w.alive());
        child.kill().expect("kill");
        let deadline = Instant::now() + Duration::from_secs(10);
        while w.alive() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(
            !w.alive(),
            "a killed (zombie, not yet reaped) child has ended"
        );
        let _ = child.wait();
        assert!(!w.alive(), "and stays ended once reaped");
        assert!(
            !Watch::new(4_194_304 + 17).alive(),
            "a free pid is not alive"
        );
        assert!(Watch::new(std::process::id()).alive());
    }

    #[test]
    fn own_pid_is_alive_and_a_free_pid_is_not() {
        assert!(pid_alive(std::process::id()));
        assert!(!pid_alive(0));
        // pid_max is at most 2^22 on Linux.
        assert!(!pid_alive(4_194_304 + 17));
        assert!(matches!(proc_state(std::process::id()), Some('R' | 'S')));
        assert_eq!(proc_state(4_194_304 + 17), None);
    }
}
