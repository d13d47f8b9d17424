//! The bells of a run: one shared page in the run's root holding two
//! chimes, each a 32-bit futex word and a count of its sleepers.
//!
//! - **The tick chime.** The plant (on another host: that host's bridge)
//!   rings it after it publishes a world or the stop, and every waiting
//!   agent sleeps on it (`FUTEX_WAIT`): a realtime agent whose world is
//!   late, a lockstep one whose polling ran out (a stalled peer), and in
//!   both modes an announced agent until the first world. One system call
//!   wakes the whole swarm; an agent that waits burns no CPU.
//! - **The bridge chime** (a run over several hosts). Every process of the
//!   host rings it after it publishes what a bridge may carry (the plant
//!   its world, an agent its estimate and command), and so do the bridge's
//!   own Zenoh callbacks when a sample of another host arrives; the
//!   bridge sleeps on it between passes instead of polling.
//!
//! A ring bumps the word and makes the `FUTEX_WAKE` system call only when
//! somebody sleeps on that chime, so ringing a chime nobody waits on (the
//! bridge chime of a run on one host) costs two atomic operations.
//!
//! Measured on this project's machine class (2 vCPUs; `cargo run --release
//! -p safeswarm-runtime --example wake_floor -- STRATEGY 64 10000 5 20 2
//! pin 1000`: 64 agent processes at 1 kHz, 5 µs of work each): agents that
//! sleep to 200 µs before the tick and then poll missed 0.17–0.34 % of the
//! ticks and used 112 % of a core; agents blocked on one futex word missed
//! 0.34–0.37 % and used 68 %. The iceoryx2 event the bell replaces sent one
//! datagram per listener per tick.
//!
//! The word only says "look now": a waiter reads it, polls its subscribers
//! and sleeps only while the word is unchanged, so a ring between the poll
//! and the sleep is never lost; a sleep also ends after a timeout, so a
//! missed ring costs at most that.

use std::fs::OpenOptions;
use std::io;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use rustix::mm::{mmap, munmap, MapFlags, ProtFlags};
use rustix::thread::futex;

/// The bell's file name in the run's root.
pub const BELL_FILE: &str = "tick.bell";
/// Size of the file and its mapping (one page).
const LEN: usize = 4096;

/// Why the bell cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum BellError {
    #[error("the tick bell {}: {err}", path.display())]
    Io { path: PathBuf, err: io::Error },
}

/// One chime: the word a waiter sleeps on and how many sleep on it.
#[derive(Debug)]
#[repr(C, align(64))]
pub struct Chime {
    word: AtomicU32,
    sleepers: AtomicU32,
}

impl Chime {
    /// The word now: pass it to [`Chime::wait`] after a poll found nothing.
    #[inline]
    pub fn current(&self) -> u32 {
        self.word.load(Ordering::SeqCst)
    }

    /// Wake every waiter (after something they wait for was published).
    #[inline]
    pub fn ring(&self) {
        self.word.fetch_add(1, Ordering::SeqCst);
        // A sleeper counts itself before it compares the word in the
        // kernel: if it is not counted yet, it will see the new word.
        if self.sleepers.load(Ordering::SeqCst) != 0 {
            // Errors: none that a caller could act on (the waiters time out).
            let _ = futex::wake(&self.word, futex::Flags::empty(), i32::MAX as u32);
        }
    }

    /// Sleep while the word still equals `seen`, at most `timeout`. Returns
    /// early on a ring (or a signal); the caller polls again either way.
    #[inline]
    pub fn wait(&self, seen: u32, timeout: Duration) {
        let ts = futex::Timespec {
            tv_sec: timeout.as_secs() as i64,
            tv_nsec: timeout.subsec_nanos() as i64,
        };
        self.sleepers.fetch_add(1, Ordering::SeqCst);
        let _ = futex::wait(&self.word, futex::Flags::empty(), seen, Some(&ts));
        self.sleepers.fetch_sub(1, Ordering::SeqCst);
    }
}

/// The shared page's layout.
#[repr(C)]
struct Page {
    tick: Chime,
    bridge: Chime,
}

const _: () = assert!(size_of::<Page>() <= LEN);

/// A mapping of the run's bells.
#[derive(Debug)]
pub struct Bell {
    page: NonNull<Page>,
}

// SAFETY: the mapping is shared memory that is only accessed through
// atomics; it lives as long as the `Bell`.
unsafe impl Send for Bell {}
// SAFETY: as above: every access is atomic.
unsafe impl Sync for Bell {}

impl Bell {
    /// The plant (or a joining host's bridge): create the bells in `root`
    /// (a new file, owner-only).
    pub fn create(root: &Path) -> Result<Bell, BellError> {
        Self::map(root, true)
    }

    /// Any other process of the host: map the bells created in `root`.
    pub fn open(root: &Path) -> Result<Bell, BellError> {
        Self::map(root, false)
    }

    fn map(root: &Path, create: bool) -> Result<Bell, BellError> {
        let path = root.join(BELL_FILE);
        let io_err = |err: io::Error| BellError::Io {
            path: path.clone(),
            err,
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(create)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&path)
            .map_err(io_err)?;
        if create {
            file.set_len(LEN as u64).map_err(io_err)?;
        } else if file.metadata().map_err(io_err)?.len() < LEN as u64 {
            return Err(io_err(io::Error::new(
                io::ErrorKind::InvalidData,
                "shorter than one page (not made by a plant of this build)",
            )));
        }
        // SAFETY: a fresh shared mapping of a file of at least LEN bytes;
        // the file may be closed once mapped.
        let ptr = unsafe {
            mmap(
                std::ptr::null_mut(),
                LEN,
                ProtFlags::READ | ProtFlags::WRITE,
                MapFlags::SHARED,
                &file,
                0,
            )
        }
        .map_err(|e| io_err(e.into()))?;
        let page = NonNull::new(ptr.cast::<Page>())
            .ok_or_else(|| io_err(io::Error::other("mmap returned null")))?;
        Ok(Bell { page })
    }

    fn page(&self) -> &Page {
        // SAFETY: the mapping is page-aligned, at least size_of::<Page>()
        // bytes and lives while `self` does; a zero page is a valid Page
        // (atomics only).
        unsafe { self.page.as_ref() }
    }

    /// The tick chime: a world or the stop was published.
    #[inline]
    pub fn tick(&self) -> &Chime {
        &self.page().tick
    }

    /// The bridge chime: something a bridge may carry was published or
    /// arrived.
    #[inline]
    pub fn bridge(&self) -> &Chime {
        &self.page().bridge
    }
}

impl Drop for Bell {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `map`, unmapped once.
        unsafe {
            let _ = munmap(self.page.as_ptr().cast(), LEN);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_ring_wakes_a_waiter_of_another_mapping() {
        let dir = tempfile::tempdir().unwrap();
        let plant = Bell::create(dir.path()).unwrap();
        let agent = Bell::open(dir.path()).unwrap();
        assert!(
            Bell::create(dir.path()).is_err(),
            "a second plant cannot take over the bell"
        );
        let seen = agent.tick().current();
        let t = std::thread::spawn(move || {
            let t0 = Instant::now();
            while agent.tick().current() == seen {
                agent.tick().wait(seen, Duration::from_secs(10));
            }
            t0.elapsed()
        });
        std::thread::sleep(Duration::from_millis(50));
        plant.tick().ring();
        let waited = t.join().unwrap();
        assert!(
            waited < Duration::from_secs(5),
            "woken by the ring, not the timeout"
        );
        assert_eq!(plant.tick().current(), seen.wrapping_add(1));
    }

    #[test]
    fn a_stale_word_returns_at_once_and_a_quiet_bell_times_out() {
        let dir = tempfile::tempdir().unwrap();
        let b = Bell::create(dir.path()).unwrap();
        let seen = b.tick().current();
        b.tick().ring();
        let t0 = Instant::now();
        b.tick().wait(seen, Duration::from_secs(10));
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the word moved: no sleep"
        );
        let t0 = Instant::now();
        b.tick().wait(b.tick().current(), Duration::from_millis(20));
        assert!(
            t0.elapsed() >= Duration::from_millis(15),
            "slept until the timeout"
        );
    }

    #[test]
    fn the_bridge_chime_wakes_its_sleeper_and_leaves_the_tick_alone() {
        let dir = tempfile::tempdir().unwrap();
        let agent = Bell::create(dir.path()).unwrap();
        let bridge = Bell::open(dir.path()).unwrap();
        let tick = agent.tick().current();
        let seen = bridge.bridge().current();
        let t = std::thread::spawn(move || {
            let t0 = Instant::now();
            while bridge.bridge().current() == seen {
                bridge.bridge().wait(seen, Duration::from_secs(10));
            }
            (t0.elapsed(), bridge)
        });
        // Ring only once the bridge sleeps: the wake-up is the system call.
        let t0 = Instant::now();
        while agent.bridge().sleepers.load(Ordering::SeqCst) == 0 {
            assert!(t0.elapsed() < Duration::from_secs(5), "never slept");
            std::thread::yield_now();
        }
        agent.bridge().ring();
        let (waited, bridge) = t.join().unwrap();
        assert!(waited < Duration::from_secs(5), "woken by the ring");
        assert_eq!(agent.tick().current(), tick, "the tick chime did not move");
        assert_eq!(bridge.bridge().sleepers.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn a_missing_or_short_bell_is_an_error_with_its_path() {
        let dir = tempfile::tempdir().unwrap();
        let e = Bell::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains(BELL_FILE), "{e}");
        std::fs::write(dir.path().join(BELL_FILE), b"x").unwrap();
        let e = Bell::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("shorter than one page"), "{e}");
    }
}
