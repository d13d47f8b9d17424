//! Helpers for tests that start the real `orchestrator` binary.
//!
//! Every run is wrapped in an [`Orch`] guard: bounded in time (killed after a
//! timeout), and on drop (including a panicking test) it kills the
//! orchestrator and any plant/agent process it started, and removes the
//! run's shared memory (`/dev/shm/ss<pid>x*`) and iceoryx2 root
//! (`<base>/ss<pid>x*`, `ipc_types::root::base_dir`).

#![allow(dead_code)]

use std::ffi::OsStr;
use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde_json::Value;

/// Runs are serialised: the machine class has 2 cores and some checks
/// (children gone within ~1 s) must not compete with another run.
static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// `target/<profile>/` (this test executable lives in `target/<profile>/deps/`).
pub fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let deps = exe.parent().expect("deps dir");
    deps.parent().expect("profile dir").to_path_buf()
}

/// The built `orchestrator` binary, with a clear error when it is missing.
pub fn orchestrator_bin() -> PathBuf {
    let p = target_dir().join("orchestrator");
    for b in ["orchestrator", "plant", "agent", "bridge"] {
        let q = target_dir().join(b);
        assert!(
            q.is_file(),
            "{} not found: build the workspace first (cargo build --workspace), then cargo test --workspace",
            q.display()
        );
    }
    p
}

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

pub fn paper() -> PathBuf {
    repo().join("scenarios/paper.toml")
}

/// Is `pid` a live (non-zombie) process?
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => match s.rfind(')') {
            Some(i) => !matches!(s[i + 1..].trim_start().chars().next(), Some('Z' | 'X')),
            None => true,
        },
        Err(_) => false,
    }
}

fn stat_field(pid: u32, idx_after_comm: usize) -> Option<String> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let i = s.rfind(')')?;
    s[i + 1..]
        .split_whitespace()
        .nth(idx_after_comm)
        .map(str::to_string)
}

/// Has every thread of `pid` stopped (SIGSTOP taken: none is inside a
/// system call any more)?
pub fn stopped(pid: u32) -> bool {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return false;
    };
    tasks.flatten().all(|t| {
        std::fs::read_to_string(t.path().join("stat")).is_ok_and(|s| {
            s.rfind(')')
                .and_then(|i| s[i + 1..].split_whitespace().next().map(str::to_string))
                .is_some_and(|st| st == "T" || st == "t")
        })
    })
}

pub fn ppid(pid: u32) -> Option<u32> {
    stat_field(pid, 1)?.parse().ok()
}

pub fn comm(pid: u32) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/comm"))
        .unwrap_or_default()
        .trim()
        .to_string()
}

/// Live processes whose parent is `parent`.
pub fn children_of(parent: u32) -> Vec<u32> {
    let mut v = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/proc") {
        for e in rd.flatten() {
            if let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() {
                if ppid(pid) == Some(parent) && alive(pid) {
                    v.push(pid);
                }
            }
        }
    }
    v.sort_unstable();
    v
}

/// Files of runs owned by orchestrator `pid` in /dev/shm and the iceoryx2 roots.
pub fn run_files(pid: u32) -> Vec<PathBuf> {
    let prefix = format!("ss{pid}x");
    let base = ipc_types::root::base_dir();
    let mut v = Vec::new();
    for dir in [Path::new("/dev/shm"), &base] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    v.push(e.path());
                }
            }
        }
    }
    v
}

fn remove_run_files(pid: u32) {
    for p in run_files(pid) {
        if p.is_dir() {
            let _ = std::fs::remove_dir_all(&p);
        } else {
            let _ = std::fs::remove_file(&p);
        }
    }
}

pub fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < timeout {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    cond()
}

/// A running `orchestrator` with clean-up on drop.
pub struct Orch {
    run: Started,
    pub out: PathBuf,
    /// [`ProcessSetting::Terminal`]: the test's ends of its stdout and
    /// stderr, until [`Orch::hang_up`].
    terminal: Option<(std::process::ChildStdout, std::process::ChildStderr)>,
}

impl std::ops::Deref for Orch {
    type Target = Started;
    fn deref(&self) -> &Started {
        &self.run
    }
}

impl std::ops::DerefMut for Orch {
    fn deref_mut(&mut self) -> &mut Started {
        &mut self.run
    }
}

/// A started `orchestrator` command (`up` or `join`) and the processes it
/// was seen to start: on a timeout or a drop it and they are killed, and
/// its iceoryx2 root (`ss<pid>x*`) is swept.
pub struct Started {
    child: Option<Child>,
    pub pid: u32,
    pub log: PathBuf,
    /// Children seen while it ran.
    seen: Vec<u32>,
    status: Option<ExitStatus>,
    /// `up` or `join`, for messages.
    what: &'static str,
}

impl Started {
    fn new(child: Child, log: &Path, what: &'static str) -> Started {
        Started {
            pid: child.id(),
            child: Some(child),
            log: log.to_path_buf(),
            seen: Vec::new(),
            status: None,
            what,
        }
    }

    /// Remember its current children (for clean-up); they are returned.
    pub fn note_children(&mut self) -> Vec<u32> {
        let kids = children_of(self.pid);
        for &k in &kids {
            if !self.seen.contains(&k) {
                self.seen.push(k);
            }
        }
        kids
    }

    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Wait for the exit (panics after `timeout`, killing everything).
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        if let Some(s) = self.status {
            return s;
        }
        let t = Instant::now();
        loop {
            self.note_children();
            let c = self.child.as_mut().expect("child");
            if let Some(s) = c.try_wait().expect("try_wait") {
                self.status = Some(s);
                return s;
            }
            if t.elapsed() > timeout {
                self.kill_all();
                panic!(
                    "orchestrator {} ({}) did not finish within {timeout:?}; its output:\n{}",
                    self.what,
                    self.pid,
                    self.output()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Kill it and every run process (plant, agent, bridge) it was seen to start.
    fn kill_all(&mut self) {
        self.note_children();
        if let Some(c) = self.child.as_mut() {
            if self.status.is_none() {
                let _ = c.kill();
                self.status = c.wait().ok();
            }
        }
        for &k in &self.seen {
            let name = comm(k);
            if alive(k) && (name == "plant" || name == "agent" || name == "bridge") {
                // SAFETY: a process this test's orchestrator started.
                unsafe {
                    libc::kill(k as libc::pid_t, libc::SIGKILL);
                }
            }
        }
    }
}

impl Drop for Started {
    fn drop(&mut self) {
        self.kill_all();
        // Children exit on their own (PDEATHSIG); give them a moment, then sweep.
        let seen = self.seen.clone();
        wait_until(Duration::from_secs(2), || seen.iter().all(|&p| !alive(p)));
        remove_run_files(self.pid);
    }
}

/// How the orchestrator of a test is started (its children inherit it).
#[derive(Debug, Clone, Copy)]
pub enum ProcessSetting {
    /// This umask.
    Umask(libc::mode_t),
    /// No file may grow past this many bytes (RLIMIT_FSIZE, SIGXFSZ
    /// ignored): a write past it fails as on a full disk.
    FileSizeLimit(u64),
    /// Stdout and stderr are pipes the test holds, as a terminal, and no
    /// `-q` ([`Orch::hang_up`] closes them; the log stays empty).
    Terminal,
}

impl Orch {
    /// `orchestrator up <scenario> --out <out> -q --no-figures <extra...>`.
    pub fn up(scenario: &Path, out: &Path, extra: &[&str]) -> Orch {
        Self::up_with(scenario, out, extra, None)
    }

    /// [`Orch::up`], the orchestrator (and so its children) started under
    /// `setting`.
    pub fn up_with(
        scenario: &Path,
        out: &Path,
        extra: &[&str],
        setting: Option<ProcessSetting>,
    ) -> Orch {
        std::fs::create_dir_all(out.parent().unwrap_or(Path::new("/tmp"))).expect("out parent");
        let log = out.with_extension("orchestrator.log");
        let mut args: Vec<&OsStr> = vec![OsStr::new("--out"), out.as_os_str()];
        args.extend(extra.iter().map(OsStr::new));
        Self::spawn(scenario, &args, None, out, &log, setting)
    }

    /// `orchestrator up <scenario> -q --no-figures <extra...>` started in
    /// `cwd`, in its default run directory (`out` is `cwd/runs/latest`).
    pub fn up_in(cwd: &Path, scenario: &Path, extra: &[&str]) -> Orch {
        let args: Vec<&OsStr> = extra.iter().map(OsStr::new).collect();
        let out = cwd.join("runs/latest");
        let log = cwd.join("orchestrator.log");
        Self::spawn(scenario, &args, Some(cwd), &out, &log, None)
    }

    /// `orchestrator up <scenario> -q --no-figures <args...>` started in
    /// `cwd` (None: the test's own), its output in `log`; `out` is where
    /// its run directory is expected.
    pub fn up_args(
        scenario: &Path,
        args: &[&OsStr],
        cwd: Option<&Path>,
        out: &Path,
        log: &Path,
    ) -> Orch {
        Self::spawn(scenario, args, cwd, out, log, None)
    }

    fn spawn(
        scenario: &Path,
        args: &[&OsStr],
        cwd: Option<&Path>,
        out: &Path,
        log: &Path,
        setting: Option<ProcessSetting>,
    ) -> Orch {
        let bin = orchestrator_bin();
        let logf = File::create(log).expect("log file");
        let logf2 = logf.try_clone().expect("log file");
        let mut cmd = Command::new(&bin);
        let terminal = matches!(setting, Some(ProcessSetting::Terminal));
        cmd.arg("up")
            .arg(scenario)
            // On a terminal the report is printed there.
            .args(if terminal {
                &["--no-figures"][..]
            } else {
                &["-q", "--no-figures"]
            })
            .args(args)
            .stdin(Stdio::null());
        if terminal {
            cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
        } else {
            cmd.stdout(Stdio::from(logf)).stderr(Stdio::from(logf2));
        }
        if let Some(d) = cwd {
            cmd.current_dir(d);
        }
        if let Some(setting) = setting.filter(|s| !matches!(s, ProcessSetting::Terminal)) {
            // SAFETY: umask, setrlimit and signal are async-signal-safe.
            unsafe {
                cmd.pre_exec(move || {
                    match setting {
                        ProcessSetting::Umask(mask) => {
                            libc::umask(mask);
                        }
                        ProcessSetting::FileSizeLimit(bytes) => {
                            let lim = libc::rlimit {
                                rlim_cur: bytes,
                                rlim_max: bytes,
                            };
                            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                                return Err(std::io::Error::last_os_error());
                            }
                            // A write past the limit then fails (EFBIG),
                            // as on a full disk, instead of killing.
                            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                        }
                        ProcessSetting::Terminal => {}
                    }
                    Ok(())
                });
            }
        }
        let mut child = cmd.spawn().expect("starting the orchestrator");
        let terminal = child.stdout.take().zip(child.stderr.take());
        Orch {
            run: Started::new(child, log, "up"),
            out: out.to_path_buf(),
            terminal,
        }
    }

    /// [`ProcessSetting::Terminal`]: the terminal goes away (its ends of
    /// stdout and stderr closed: every later write there fails), then
    /// SIGHUP, as when an ssh connection drops.
    pub fn hang_up(&mut self) {
        drop(self.terminal.take());
        self.signal(libc::SIGHUP);
    }

    /// Wait until the plant and `n` agents are running (true) or timeout.
    pub fn wait_for_children(&mut self, n: usize, timeout: Duration) -> bool {
        let pid = self.pid;
        let mut ok = false;
        wait_until(timeout, || {
            let kids = children_of(pid);
            ok = kids.iter().filter(|&&k| comm(k) == "agent").count() == n
                && kids.iter().any(|&k| comm(k) == "plant");
            ok
        });
        self.note_children();
        ok
    }

    /// [`Orch::wait_for_children`] with the 20 s limit of every test; panics
    /// with the orchestrator's output when they do not all start.
    pub fn expect_children(&mut self, n: usize) {
        assert!(
            self.wait_for_children(n, Duration::from_secs(20)),
            "children did not start:\n{}",
            self.output()
        );
    }

    pub fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: our own unreaped child.
            unsafe {
                libc::kill(self.pid as libc::pid_t, sig);
            }
        }
    }

    /// For a failed run's assertion message: the orchestrator's output and
    /// the last lines of every process log of the run (plant first), so a
    /// rare failure leaves its cause in the test output.
    pub fn failure_report(&self) -> String {
        let mut r = self.output();
        let mut logs: Vec<PathBuf> = std::fs::read_dir(self.out.join("logs"))
            .map(|d| d.flatten().map(|e| e.path()).collect())
            .unwrap_or_default();
        logs.sort_by_key(|p| (!p.ends_with("plant.log"), p.clone()));
        for p in logs {
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            let tail = lines[lines.len().saturating_sub(20)..].join("\n");
            r.push_str(&format!(
                "\n--- {} (last 20 lines) ---\n{tail}",
                p.display()
            ));
        }
        r
    }

    pub fn summary(&self) -> Value {
        let p = self.out.join("summary.json");
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| {
            panic!(
                "{}: {e}; orchestrator output:\n{}",
                p.display(),
                self.output()
            )
        });
        serde_json::from_str(&text).expect("summary.json is JSON")
    }

    pub fn trajectory(&self) -> Vec<u8> {
        std::fs::read(self.out.join("trajectory.csv")).expect("trajectory.csv")
    }

    /// Assert the run left nothing: no process, no shared memory, no iceoryx2 root.
    pub fn assert_clean(&mut self, pids: &[u32]) {
        self.note_children();
        let mut all: Vec<u32> = pids.to_vec();
        all.extend(self.seen.iter().copied());
        let gone = wait_until(Duration::from_secs(3), || all.iter().all(|&p| !alive(p)));
        let still: Vec<(u32, String)> = all
            .iter()
            .filter(|&&p| alive(p))
            .map(|&p| (p, comm(p)))
            .collect();
        assert!(gone, "processes of the run still alive: {still:?}");
        let files = run_files(self.pid);
        assert!(files.is_empty(), "files of the run left behind: {files:?}");
    }
}

/// A running `orchestrator join` (another "host": its own iceoryx2 root,
/// `ss<its pid>x*`), with clean-up on drop like [`Orch`].
pub struct Join {
    run: Started,
}

impl std::ops::Deref for Join {
    type Target = Started;
    fn deref(&self) -> &Started {
        &self.run
    }
}

impl std::ops::DerefMut for Join {
    fn deref_mut(&mut self) -> &mut Started {
        &mut self.run
    }
}

impl Join {
    /// `orchestrator join <scenario> --connect <endpoint> --host <host>
    /// --out <out> <extra...>`.
    pub fn start(scenario: &Path, endpoint: &str, host: &str, out: &Path, extra: &[&str]) -> Join {
        std::fs::create_dir_all(out).expect("join out dir");
        let log = out.with_extension("join.log");
        let logf = File::create(&log).expect("log file");
        let logf2 = logf.try_clone().expect("log file");
        let child = Command::new(orchestrator_bin())
            .arg("join")
            .arg(scenario)
            .args(["--connect", endpoint, "--host", host, "--wait", "20"])
            .arg("--out")
            .arg(out)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::from(logf))
            .stderr(Stdio::from(logf2))
            .spawn()
            .expect("starting orchestrator join");
        Join {
            run: Started::new(child, &log, "join"),
        }
    }

    /// Wait until `n` agents of this join have been seen (true) or timeout.
    pub fn wait_for_agents(&mut self, n: usize, timeout: Duration) -> bool {
        wait_until(timeout, || {
            self.note_children();
            self.seen.iter().filter(|&&k| comm(k) == "agent").count() >= n
        })
    }

    /// The agents this join started (seen while waiting).
    pub fn agents(&self) -> Vec<u32> {
        self.seen.clone()
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    l.local_addr().expect("local address").port()
}

/// pids from summary.json: (plant, agents).
pub fn pids(summary: &Value) -> (u32, Vec<u32>) {
    let plant = summary["processes"]["plant"]
        .as_u64()
        .unwrap_or_else(|| panic!("no processes.plant in {summary}")) as u32;
    let agents = summary["processes"]["agents"]
        .as_array()
        .unwrap_or_else(|| panic!("no processes.agents in {summary}"))
        .iter()
        .map(|v| v.as_u64().expect("pid") as u32)
        .collect();
    (plant, agents)
}

/// A copy of `src` with `from` replaced by `to` (must occur exactly once).
pub fn edited_scenario(src: &Path, dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(src).expect("scenario");
    assert_eq!(
        text.matches(from).count(),
        1,
        "{from:?} must occur exactly once in {}",
        src.display()
    );
    let p = dir.join(name);
    std::fs::write(&p, text.replace(from, to)).expect("write scenario");
    p
}

pub fn exit_code(s: &ExitStatus) -> Option<i32> {
    s.code()
}
