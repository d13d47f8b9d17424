//! Where runs keep their iceoryx2 roots, who may use them, and the sweep of
//! dead runs.
//!
//! Every user has one base directory: `$XDG_RUNTIME_DIR/safeswarm` when
//! `XDG_RUNTIME_DIR` is usable (the user's own, owner-only directory), else
//! `/dev/shm/safeswarm-<uid>` (tmpfs: a 64-agent run creates thousands of
//! small iceoryx2 files; its set-up took 2.5–2.7 s with the root on ext4
//! `/tmp`, 1.4–2.1 s on tmpfs), else `/tmp/safeswarm-<uid>`. A run creates it (0700 whatever
//! the umask) with its root, and it is checked before every use: a
//! symlink, another owner or any group/other permission bit is refused
//! ([`check_private`]). The last run to end removes it again
//! ([`RunRoot`]'s drop), so nothing stays in `/dev/shm` between runs.
//!
//! A run's root `<base>/<run_id>/` is created 0700 and holds [`LOCK_NAME`],
//! which the run's orchestrator keeps locked (`flock`) for the whole run: a
//! run is dead exactly when that lock can be taken, whatever its pid looks
//! like from another pid namespace. Creating a root and sweeping are
//! serialised by a second lock, `<base>/sweep.lock`, so the sweep never sees
//! a root whose lock is not taken yet; removing the empty base takes it too,
//! and a lock taken on a file that was unlinked meanwhile is taken again.
//!
//! iceoryx2 0.10 creates its own files with explicit modes (owner-only, or
//! read-only for the group, inside the 0700 root), except one: the node
//! counter segment `/dev/shm/<prefix>…global_mgmt`, which it makes 0666 on
//! purpose. [`RunRoot::create`] creates that segment before any other
//! process of the run exists and makes it 0600.

use std::fs::{DirBuilder, File, OpenOptions, Permissions};
use std::io;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::launch::{list_prefixed, run_id_of, RunIds, SHM_DIR};

/// The lock file in a run's root, held by the run's orchestrator.
pub const LOCK_NAME: &str = "owner.lock";
/// The lock file in the base directory that serialises creating and sweeping.
const SWEEP_LOCK_NAME: &str = "sweep.lock";
/// Parent of the base directory when `XDG_RUNTIME_DIR` is not usable.
const SHM: &str = "/dev/shm";
/// Parent of the base directory when neither is there.
const TMP: &str = "/tmp";
/// The only mode a base directory or run root may have.
const DIR_MODE: u32 = 0o700;
/// Mode of the lock files.
const FILE_MODE: u32 = 0o600;
/// How long creating a root waits for a sweep (or another creation) to end.
const CREATE_WAIT: Duration = Duration::from_secs(10);
/// How long a sweep waits for the sweep lock before it leaves the work to
/// the next run.
const SWEEP_WAIT: Duration = Duration::from_secs(1);

/// Why a base directory or run root cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RootError {
    #[error("{}: {err}", path.display())]
    Io { path: PathBuf, err: io::Error },
    #[error("{}: is a symbolic link; refusing to use it (remove it)", path.display())]
    Symlink { path: PathBuf },
    #[error("{}: is not a directory; refusing to use it (remove it)", path.display())]
    NotDir { path: PathBuf },
    #[error(
        "{}: owned by uid {owner}, not by this user (uid {me}); refusing to use it \
         (another user created it: have it removed, or set XDG_RUNTIME_DIR)",
        path.display()
    )]
    Owner { path: PathBuf, owner: u32, me: u32 },
    #[error(
        "{}: mode {mode:04o} lets group or others in; refusing to use it (chmod 700 it)",
        path.display()
    )]
    Mode { path: PathBuf, mode: u32 },
    #[error("{}: held by another safeswarm process for {} s", path.display(), wait.as_secs())]
    Busy { path: PathBuf, wait: Duration },
    #[error("iceoryx2 node counter of the run: {0}")]
    Iox(String),
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> RootError + '_ {
    move |err| RootError::Io {
        path: path.to_path_buf(),
        err,
    }
}

/// The effective uid of this process.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// `path` is a directory (not a symlink) of this user's that group and
/// others cannot use.
pub fn check_private(path: &Path) -> Result<(), RootError> {
    let m = std::fs::symlink_metadata(path).map_err(io_err(path))?;
    let path = path.to_path_buf();
    if m.file_type().is_symlink() {
        return Err(RootError::Symlink { path });
    }
    if !m.is_dir() {
        return Err(RootError::NotDir { path });
    }
    let me = euid();
    if m.uid() != me {
        return Err(RootError::Owner {
            path,
            owner: m.uid(),
            me,
        });
    }
    let mode = m.mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(RootError::Mode { path, mode });
    }
    Ok(())
}

/// Create directory `path` (its parent must exist) with mode 0700, whatever
/// the umask.
fn create_private_dir(path: &Path) -> io::Result<()> {
    DirBuilder::new().mode(DIR_MODE).create(path)?;
    std::fs::set_permissions(path, Permissions::from_mode(DIR_MODE))
}

/// Create `path` 0700 if it does not exist, then [`check_private`] it (an
/// existing directory is checked, never repaired).
pub fn ensure_private_dir(path: &Path) -> Result<(), RootError> {
    match create_private_dir(path) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
        Err(err) => return Err(io_err(path)(err)),
    }
    check_private(path)
}

/// Which base directory to use, given `XDG_RUNTIME_DIR`, the uid and the
/// tmpfs for shared memory (`None`: none).
fn pick_base(xdg_runtime_dir: Option<&Path>, uid: u32, shm: Option<&Path>) -> PathBuf {
    match xdg_runtime_dir {
        Some(d) if d.is_absolute() && check_private(d).is_ok() => d.join("safeswarm"),
        _ => shm
            .unwrap_or(Path::new(TMP))
            .join(format!("safeswarm-{uid}")),
    }
}

/// This user's base directory (see the module docs). It may not exist:
/// [`RunRoot::create`] creates it, the last run to end removes it.
pub fn base_dir() -> PathBuf {
    let xdg = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from);
    let shm = Path::new(SHM);
    pick_base(xdg.as_deref(), euid(), shm.is_dir().then_some(shm))
}

/// Open (creating it 0600) the lock file `path`.
fn open_lock(path: &Path, create: bool) -> io::Result<File> {
    let f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(create)
        .mode(FILE_MODE)
        .open(path)?;
    if create {
        f.set_permissions(Permissions::from_mode(FILE_MODE))?;
    }
    Ok(f)
}

/// Take the exclusive lock of `f`, trying for up to `wait`; false when
/// someone else still holds it.
fn try_lock_for(f: &File, wait: Duration) -> io::Result<bool> {
    let t = Instant::now();
    loop {
        match f.try_lock() {
            Ok(()) => return Ok(true),
            Err(std::fs::TryLockError::WouldBlock) if t.elapsed() < wait => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(std::fs::TryLockError::WouldBlock) => return Ok(false),
            Err(std::fs::TryLockError::Error(e)) => return Err(e),
        }
    }
}

/// The sweep lock of `base` (creating the base if it is missing), or None
/// if someone else held it for `wait`. The lock taken is that of the file
/// at `<base>/sweep.lock` now: one unlinked while this process waited for
/// it (the base was removed, [`remove_base_if_empty`]) is taken again.
fn lock_base(base: &Path, wait: Duration) -> Result<Option<File>, RootError> {
    let path = base.join(SWEEP_LOCK_NAME);
    let t = Instant::now();
    loop {
        match ensure_private_dir(base) {
            // Removed between its creation and its check: again.
            Err(RootError::Io { err, .. })
                if err.kind() == io::ErrorKind::NotFound && t.elapsed() < wait => {}
            r => r?,
        }
        let f = match open_lock(&path, true) {
            Ok(f) => f,
            // The base was removed after it was ensured: again.
            Err(e) if e.kind() == io::ErrorKind::NotFound && t.elapsed() < wait => continue,
            Err(e) => return Err(io_err(&path)(e)),
        };
        if !try_lock_for(&f, wait.saturating_sub(t.elapsed())).map_err(io_err(&path))? {
            return Ok(None);
        }
        if same_file(&f, &path) {
            return Ok(Some(f));
        }
        if t.elapsed() >= wait {
            return Ok(None);
        }
    }
}

/// `f` is the file at `path` (same device and inode).
fn same_file(f: &File, path: &Path) -> bool {
    match (f.metadata(), std::fs::symlink_metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// With `base`'s sweep lock held: remove the base if nothing but that lock
/// is left in it (no run is live, and none is being created: creating
/// holds the lock). Best effort.
fn remove_base_if_empty(base: &Path) {
    let Ok(entries) = std::fs::read_dir(base) else {
        return;
    };
    if entries.flatten().any(|e| e.file_name() != SWEEP_LOCK_NAME) {
        return;
    }
    let _ = std::fs::remove_file(base.join(SWEEP_LOCK_NAME));
    let _ = std::fs::remove_dir(base);
}

/// A run's iceoryx2 root, created by this process and locked while the value
/// lives. Dropping it removes the run's files, then releases the lock.
#[derive(Debug)]
pub struct RunRoot {
    ids: RunIds,
    _lock: File,
}

impl RunRoot {
    /// The root of a fresh run of `owner_pid` in `base` (0700, its lock
    /// taken), creating the base if it is missing.
    pub fn create(base: &Path, owner_pid: u32) -> Result<Self, RootError> {
        let lock_path = base.join(SWEEP_LOCK_NAME);
        let Some(_base_lock) = lock_base(base, CREATE_WAIT)? else {
            return Err(RootError::Busy {
                path: lock_path,
                wait: CREATE_WAIT,
            });
        };
        let ids = RunIds::new(base, owner_pid);
        create_private_dir(&ids.iox_root).map_err(io_err(&ids.iox_root))?;
        let path = ids.iox_root.join(LOCK_NAME);
        let lock = open_lock(&path, true).map_err(io_err(&path))?;
        if !try_lock_for(&lock, Duration::ZERO).map_err(io_err(&path))? {
            return Err(RootError::Busy {
                path,
                wait: Duration::ZERO,
            });
        }
        let root = Self { ids, _lock: lock };
        seal_node_counter(&root.ids)?;
        Ok(root)
    }

    pub fn ids(&self) -> &RunIds {
        &self.ids
    }
}

/// Create the run's iceoryx2 node counter segment (a node does) and make it
/// owner-only; iceoryx2 creates it 0666 and never changes a mode on open.
fn seal_node_counter(ids: &RunIds) -> Result<(), RootError> {
    use iceoryx2::prelude::{ipc, NodeBuilder, SignalHandlingMode};
    let cfg = ids
        .iox_config()
        .map_err(|e| RootError::Iox(e.to_string()))?;
    let node = NodeBuilder::new()
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| RootError::Iox(format!("creating a node: {e:?}")))?;
    drop(node);
    let suffix = cfg.global.node.global_mgmt_suffix.to_string();
    for p in list_prefixed(Path::new(SHM_DIR), &ids.iox_prefix) {
        if p.to_string_lossy().ends_with(&suffix) {
            std::fs::set_permissions(&p, Permissions::from_mode(FILE_MODE)).map_err(io_err(&p))?;
        }
    }
    Ok(())
}

impl Drop for RunRoot {
    /// The run's files, then the base if this was the last run in it.
    fn drop(&mut self) {
        self.ids.remove_files();
        if let Some(base) = self.ids.iox_root.parent() {
            if let Ok(Some(_lock)) = lock_base(base, SWEEP_WAIT) {
                remove_base_if_empty(base);
            }
        }
    }
}

/// What the lock of a run's root says about the run.
enum LockState {
    /// Someone holds it: the run is live.
    Held,
    /// Nobody holds it (now taken by this process, released when the file
    /// is dropped), or the root has no lock file: the run is dead.
    Free(Option<File>),
    /// It could not be checked.
    Unknown,
}

/// The one rule for whether a run is live: its root's lock is held.
fn lock_state(ids: &RunIds) -> LockState {
    match open_lock(&ids.iox_root.join(LOCK_NAME), false) {
        Ok(f) => match try_lock_for(&f, Duration::ZERO) {
            Ok(true) => LockState::Free(Some(f)),
            Ok(false) => LockState::Held,
            Err(_) => LockState::Unknown,
        },
        // A root without its lock file cannot be live (creation is atomic
        // under the sweep lock).
        Err(e) if e.kind() == io::ErrorKind::NotFound => LockState::Free(None),
        Err(_) => LockState::Unknown,
    }
}

/// Whether the run of `ids` is live (its orchestrator holds the lock).
///
/// Checking takes the lock for an instant when nobody holds it: call it only
/// for a root whose orchestrator has taken its lock already (e.g. one that
/// holds a file the orchestrator writes after [`RunRoot::create`]), so that a
/// root being created is never mistaken for a dead one.
pub fn is_live(ids: &RunIds) -> bool {
    matches!(lock_state(ids), LockState::Held)
}

/// The run roots in `base` (live or not), sorted by run id; none when the
/// base does not exist.
pub fn run_roots(base: &Path) -> Result<Vec<RunIds>, RootError> {
    if !base_exists(base)? {
        return Ok(Vec::new());
    }
    let mut roots = Vec::new();
    for e in std::fs::read_dir(base).map_err(io_err(base))?.flatten() {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        if run_id_of(name).as_deref() != Some(name) || !e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        roots.push(RunIds::from_run_id(base, name));
    }
    roots.sort_by(|a, b| a.run_id.cmp(&b.run_id));
    Ok(roots)
}

/// Remove the files of every run in `base` whose lock nobody holds (its
/// orchestrator is gone, or never took it). Returns the run ids swept; none
/// when another process keeps the sweep lock (the next run sweeps).
pub fn sweep_dead_runs(base: &Path) -> Result<Vec<String>, RootError> {
    if !base_exists(base)? {
        return Ok(Vec::new());
    }
    let Some(_base_lock) = lock_base(base, SWEEP_WAIT)? else {
        return Ok(Vec::new());
    };
    let mut swept = Vec::new();
    for ids in run_roots(base)? {
        let lock = match lock_state(&ids) {
            LockState::Free(lock) => lock,
            // Held: a live run. Unknown: leave it alone.
            LockState::Held | LockState::Unknown => continue,
        };
        ids.remove_files();
        drop(lock);
        swept.push(ids.run_id);
    }
    remove_base_if_empty(base);
    Ok(swept)
}

/// Whether `base` exists, and if it does, that it is private.
fn base_exists(base: &Path) -> Result<bool, RootError> {
    match std::fs::symlink_metadata(base) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        _ => check_private(base).map(|()| true),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::symlink;
    use std::os::unix::process::CommandExt;

    fn mode_of(p: &Path) -> u32 {
        std::fs::symlink_metadata(p).expect("metadata").mode() & 0o7777
    }

    #[test]
    fn a_base_dir_is_created_owner_only_and_checked() {
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("base");
        ensure_private_dir(&base).expect("fresh base");
        assert_eq!(mode_of(&base), 0o700);
        ensure_private_dir(&base).expect("existing base");

        for mode in [0o750, 0o705, 0o770, 0o777, 0o701] {
            std::fs::set_permissions(&base, Permissions::from_mode(mode)).expect("chmod");
            let e = ensure_private_dir(&base).expect_err("group/other bits");
            assert!(matches!(e, RootError::Mode { .. }), "{mode:o}: {e}");
            assert!(e.to_string().contains("chmod 700"), "{e}");
            // Refused, never repaired.
            assert_eq!(mode_of(&base), mode);
        }

        let link = d.path().join("link");
        std::fs::set_permissions(&base, Permissions::from_mode(0o700)).expect("chmod");
        symlink(&base, &link).expect("symlink");
        let e = ensure_private_dir(&link).expect_err("symlink");
        assert!(matches!(e, RootError::Symlink { .. }), "{e}");

        let file = d.path().join("file");
        std::fs::write(&file, b"").expect("file");
        let e = ensure_private_dir(&file).expect_err("file");
        assert!(matches!(e, RootError::NotDir { .. }), "{e}");
    }

    #[test]
    fn a_base_dir_of_another_user_is_refused() {
        if euid() != 0 {
            eprintln!("skipped: only root can give a directory to another user");
            return;
        }
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("base");
        ensure_private_dir(&base).expect("fresh base");
        // nobody
        std::os::unix::fs::chown(&base, Some(65534), Some(65534)).expect("chown");
        let e = ensure_private_dir(&base).expect_err("owned by nobody");
        assert!(matches!(e, RootError::Owner { owner: 65534, .. }), "{e}");
        assert!(e.to_string().contains("another user"), "{e}");
        assert!(RunRoot::create(&base, 1).is_err());
        assert!(sweep_dead_runs(&base).is_err());
    }

    #[test]
    fn xdg_runtime_dir_is_used_only_when_usable() {
        let d = tempfile::tempdir().expect("tempdir");
        let xdg = d.path().join("run-user");
        ensure_private_dir(&xdg).expect("xdg");
        let shm = Some(Path::new("/dev/shm"));
        assert_eq!(pick_base(Some(&xdg), 7, shm), xdg.join("safeswarm"));
        let on_shm = PathBuf::from("/dev/shm/safeswarm-7");
        assert_eq!(pick_base(None, 7, shm), on_shm);
        assert_eq!(pick_base(Some(Path::new("relative")), 7, shm), on_shm);
        assert_eq!(pick_base(Some(&d.path().join("missing")), 7, shm), on_shm);
        assert_eq!(pick_base(None, 7, None), PathBuf::from("/tmp/safeswarm-7"));
        std::fs::set_permissions(&xdg, Permissions::from_mode(0o755)).expect("chmod");
        assert_eq!(pick_base(Some(&xdg), 7, shm), on_shm);
    }

    /// What an orchestrator killed with SIGKILL leaves: the root and its
    /// lock file, unlocked.
    fn dead_root(base: &Path, pid: u32) -> RunIds {
        let ids = RunIds::new(base, pid);
        create_private_dir(&ids.iox_root).expect("root");
        open_lock(&ids.iox_root.join(LOCK_NAME), true).expect("lock file");
        std::fs::write(ids.iox_root.join("node"), b"x").expect("a file");
        ids
    }

    #[test]
    fn the_sweep_removes_unlocked_roots_only() {
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("base");
        ensure_private_dir(&base).expect("base");
        // A pid that cannot exist here: a live run of an orchestrator in
        // another pid namespace looks like this.
        let foreign_pid = 4_194_304 + 17;
        let live = RunRoot::create(&base, foreign_pid).expect("live root");
        let live_root = live.ids().iox_root.clone();
        assert_eq!(mode_of(&live_root), 0o700);
        assert_eq!(mode_of(&live_root.join(LOCK_NAME)), 0o600);
        // Our own pid, but nobody holds the lock: dead.
        let dead = dead_root(&base, std::process::id());
        let no_lock = RunIds::new(&base, 1);
        create_private_dir(&no_lock.iox_root).expect("root without lock");
        let other = base.join("not-a-run");
        std::fs::create_dir(&other).expect("other dir");

        let mut want = vec![dead.run_id.clone(), no_lock.run_id.clone()];
        want.sort();
        assert_eq!(sweep_dead_runs(&base).expect("sweep"), want);
        assert!(live_root.join(LOCK_NAME).exists(), "the live run was swept");
        assert!(!dead.iox_root.exists());
        assert!(!no_lock.iox_root.exists());
        assert!(other.exists(), "only run roots are swept");
        assert!(sweep_dead_runs(&base).expect("sweep").is_empty());

        drop(live);
        assert!(!live_root.exists(), "a run removes its own root");
    }

    #[test]
    fn the_last_run_to_end_removes_the_base_and_the_next_makes_it_again() {
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("base");
        assert!(sweep_dead_runs(&base).expect("no base").is_empty());
        assert!(run_roots(&base).expect("no base").is_empty());
        assert!(!base.exists(), "looking does not create it");
        let a = RunRoot::create(&base, 4_194_304 + 31).expect("first run");
        let b = RunRoot::create(&base, 4_194_304 + 32).expect("second run");
        assert_eq!(mode_of(&base), 0o700);
        drop(a);
        assert!(base.join(SWEEP_LOCK_NAME).exists(), "a run is live in it");
        drop(b);
        assert!(!base.exists(), "the last run to end removed it");
        let c = RunRoot::create(&base, 4_194_304 + 33).expect("made again");
        assert_eq!(run_roots(&base).expect("roots").len(), 1);
        drop(c);
        assert!(!base.exists());
    }

    #[test]
    fn a_lock_on_an_unlinked_sweep_lock_does_not_count() {
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("base");
        let old = lock_base(&base, Duration::ZERO)
            .expect("lock")
            .expect("free");
        let path = base.join(SWEEP_LOCK_NAME);
        assert!(same_file(&old, &path));
        // The base is removed and made again while `old` is still held.
        remove_base_if_empty(&base);
        assert!(!base.exists());
        assert!(!same_file(&old, &path));
        let new = lock_base(&base, Duration::ZERO)
            .expect("lock")
            .expect("the new file's lock is free");
        assert!(same_file(&new, &path));
    }

    #[test]
    fn a_held_lock_is_seen_from_another_process() {
        // The lock belongs to an open file description: a child holding it
        // (as an orchestrator does) keeps its root from being swept.
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("base");
        ensure_private_dir(&base).expect("base");
        let dead = dead_root(&base, 4_194_304 + 18);
        let lock = dead.iox_root.join(LOCK_NAME);
        /// Kills flock(1) and its `sleep` (its own process group) however
        /// the test ends.
        struct Holder(std::process::Child);
        impl Drop for Holder {
            fn drop(&mut self) {
                // SAFETY: the process group of a child this test started.
                unsafe {
                    libc::kill(-(self.0.id() as libc::pid_t), libc::SIGKILL);
                }
                let _ = self.0.wait();
            }
        }
        let Ok(holder) = std::process::Command::new("flock")
            .arg(&lock)
            .args(["sleep", "30"])
            .process_group(0)
            .spawn()
        else {
            eprintln!("skipped: no flock(1)");
            return;
        };
        let holder = Holder(holder);
        let taken = (0..200).any(|_| {
            std::thread::sleep(Duration::from_millis(10));
            let f = File::open(&lock).expect("lock");
            !try_lock_for(&f, Duration::ZERO).expect("try_lock")
        });
        let swept = sweep_dead_runs(&base).expect("sweep");
        drop(holder);
        assert!(taken, "flock(1) never took the lock");
        assert!(swept.is_empty(), "swept {swept:?} while its lock was held");
        assert!(dead.iox_root.exists());
        // The killed `sleep` lets go of the lock once it is gone.
        let swept = (0..200)
            .map(|_| {
                std::thread::sleep(Duration::from_millis(10));
                sweep_dead_runs(&base).expect("sweep")
            })
            .find(|s| !s.is_empty());
        assert_eq!(swept, Some(vec![dead.run_id]));
    }
}
