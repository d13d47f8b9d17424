//! Spawning, signalling and reaping the plant and agent processes.
//!
//! Every child:
//! - runs in its own process group (a terminal's Ctrl-C reaches only the
//!   orchestrator, which then shuts the run down in order);
//! - sets `PR_SET_PDEATHSIG = SIGTERM` for itself as it starts
//!   ([`runtime::child::start`]), so it is told to stop when the
//!   orchestrator dies, even by SIGKILL (it also watches its stdin for EOF
//!   and its parent pid);
//! - receives its launch configuration on stdin (which then stays open for
//!   the `stop` line), reports JSON lines on stdout (read by a thread here),
//!   and writes diagnostics to `<run dir>/logs/<name>.log`.
//!
//! Children are reaped with `wait4` (never through `std::process::Child`),
//! which also yields their CPU time.

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, Stdio};
use std::thread::JoinHandle;

use anyhow::{Context, Result};
use crossbeam_channel::Sender;
use ipc_types::LaunchConfig;

/// A line from a child's stdout (or its end).
#[derive(Debug)]
pub enum Line {
    Text(usize, String),
    Eof,
}

/// How a child ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Exit {
    Code(i32),
    Signal(i32),
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Exit::Code(c) => write!(f, "exited with status {c}"),
            Exit::Signal(s) => write!(f, "killed by signal {s} ({})", signal_name(*s)),
        }
    }
}

fn signal_name(s: i32) -> &'static str {
    match s {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGINT => "SIGINT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGPIPE => "SIGPIPE",
        _ => "signal",
    }
}

/// CPU time and exit of a reaped child.
#[derive(Debug, Clone, Copy)]
pub struct Reaped {
    pub exit: Exit,
    pub user_s: f64,
    pub sys_s: f64,
    pub max_rss_kb: u64,
}

/// One running (or reaped) child.
pub struct ChildProc {
    pub name: String,
    pub pid: u32,
    pub stdin: Option<ChildStdin>,
    pub log: PathBuf,
    pub reaped: Option<Reaped>,
    reader: Option<JoinHandle<()>>,
}

impl ChildProc {
    /// Start `exe`, send `cfg`, and forward its stdout lines as `Line`s tagged `slot`.
    pub fn spawn(
        name: &str,
        exe: &Path,
        cfg: &LaunchConfig,
        log_dir: &Path,
        slot: usize,
        lines: Sender<Line>,
    ) -> Result<Self> {
        let log = log_dir.join(format!("{name}.log"));
        let log_file =
            swarm::outfile::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let mut cmd = Command::new(exe);
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log_file))
            .env("RUST_BACKTRACE", "1")
            // Nothing runs between fork and exec, so std starts the child
            // with posix_spawn (no copy of this process's address space:
            // 64 agents start faster); the child arranges its own
            // PR_SET_PDEATHSIG ([`runtime::child::start`]).
            .process_group(0);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {name} ({})", exe.display()))?;
        let pid = child.id();
        let mut stdin = child.stdin.take();
        let stdout = child.stdout.take();
        // The child is reaped with wait4 below; `child` itself is not needed
        // (dropping a std Child neither kills nor waits).
        drop(child);
        let mut me = ChildProc {
            name: name.to_string(),
            pid,
            stdin: None,
            log,
            reaped: None,
            reader: None,
        };
        if let Some(out) = stdout {
            me.reader = Some(
                std::thread::Builder::new()
                    .name(format!("{name}-stdout"))
                    .spawn(move || {
                        let mut r = BufReader::new(out);
                        let mut line = String::new();
                        loop {
                            line.clear();
                            match r.read_line(&mut line) {
                                Ok(0) | Err(_) => break,
                                Ok(_) => {
                                    if lines.send(Line::Text(slot, line.clone())).is_err() {
                                        break;
                                    }
                                }
                            }
                        }
                        let _ = lines.send(Line::Eof);
                    })
                    .context("starting a reader thread")?,
            );
        }
        if let Some(s) = stdin.as_mut() {
            if let Err(e) = cfg.write_to(s) {
                // The child died at once; its exit will be reported by reaping.
                let _ = e;
            }
        }
        me.stdin = stdin;
        Ok(me)
    }

    /// Ask the child to stop (a `stop` line on its stdin).
    pub fn request_stop(&mut self) {
        if let Some(s) = self.stdin.as_mut() {
            let _ = s.write_all(b"stop\n");
            let _ = s.flush();
        }
    }

    /// Write one line (a command) on the child's stdin.
    pub fn send_line(&mut self, line: &str) -> bool {
        match self.stdin.as_mut() {
            Some(s) => {
                let mut l = line.trim_end().to_string();
                l.push('\n');
                s.write_all(l.as_bytes()).and_then(|_| s.flush()).is_ok()
            }
            None => false,
        }
    }

    pub fn signal(&self, sig: i32) {
        if self.reaped.is_none() {
            // SAFETY: kill on our own unreaped child's pid (cannot be reused yet).
            unsafe {
                libc::kill(self.pid as libc::pid_t, sig);
            }
        }
    }

    /// Reap without blocking; true if the child has exited (now or before).
    pub fn try_reap(&mut self) -> bool {
        if self.reaped.is_some() {
            return true;
        }
        let mut status: libc::c_int = 0;
        // SAFETY: zeroed rusage is a valid out-parameter.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        let r =
            unsafe { libc::wait4(self.pid as libc::pid_t, &mut status, libc::WNOHANG, &mut ru) };
        if r == self.pid as libc::pid_t {
            let exit = if libc::WIFEXITED(status) {
                Exit::Code(libc::WEXITSTATUS(status))
            } else if libc::WIFSIGNALED(status) {
                Exit::Signal(libc::WTERMSIG(status))
            } else {
                return false;
            };
            let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
            self.reaped = Some(Reaped {
                exit,
                user_s: tv(ru.ru_utime),
                sys_s: tv(ru.ru_stime),
                max_rss_kb: ru.ru_maxrss as u64,
            });
            self.stdin = None;
            return true;
        }
        if r < 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ECHILD) {
            // Not our child any more (should not happen): treat as gone.
            self.reaped = Some(Reaped {
                exit: Exit::Code(-1),
                user_s: 0.0,
                sys_s: 0.0,
                max_rss_kb: 0,
            });
            return true;
        }
        false
    }

    /// Wait for the stdout reader to finish (after the child is reaped).
    pub fn join_reader(&mut self) {
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }

    /// The last `n` lines of the child's log (for error messages).
    pub fn log_tail(&self, n: usize) -> String {
        let Ok(mut f) = File::open(&self.log) else {
            return String::new();
        };
        let len = f.metadata().map(|m| m.len()).unwrap_or(0);
        let _ = f.seek(SeekFrom::Start(len.saturating_sub(8192)));
        let mut s = String::new();
        let _ = f.read_to_string(&mut s);
        let lines: Vec<&str> = s.lines().filter(|l| !l.trim().is_empty()).collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }
}

impl Drop for ChildProc {
    /// Never leave a child behind: kill and reap it if it is still running.
    fn drop(&mut self) {
        if self.reaped.is_none() && !self.try_reap() {
            self.signal(libc::SIGKILL);
            let mut status = 0;
            // SAFETY: blocking wait on our own child.
            unsafe {
                libc::waitpid(self.pid as libc::pid_t, &mut status, 0);
            }
        }
        self.stdin = None;
        self.join_reader();
    }
}
