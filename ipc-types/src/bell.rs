//! The tick bell of a realtime run: one 32-bit word in a shared file of the
//! run's root, which the plant rings (bumps and `FUTEX_WAKE`s) after it
//! publishes a world or the stop, and on which every waiting agent sleeps
//! (`FUTEX_WAIT`). One system call of the plant wakes the whole swarm;
//! an agent that waits burns no CPU.
//!
//! Measured on this project's machine class (2 vCPUs; `cargo run --release
//! -p safeswarm-runtime --example wake_floor -- STRATEGY 64 10000 5 20 2
//! pin 1000`: 64 agent processes at 1 kHz, 5 µs of work each): agents that
//! sleep to 200 µs before the tick and then poll missed 0.17–0.34 % of the
//! ticks and used 112 % of a core; agents blocked on one futex word missed
//! 0.34–0.37 % and used 68 %. The iceoryx2 event the bell replaces sent one
//! datagram per listener per tick.
//!
//! The word only says "look now": an agent reads it, polls its subscriber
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

/// A mapping of the run's bell word.
#[derive(Debug)]
pub struct Bell {
    word: NonNull<AtomicU32>,
}

// SAFETY: the mapping is shared memory that is only accessed through the
// atomic word; it lives as long as the `Bell`.
unsafe impl Send for Bell {}

impl Bell {
    /// The plant: create the bell in `root` (a new file, owner-only).
    pub fn create(root: &Path) -> Result<Bell, BellError> {
        Self::map(root, true)
    }

    /// An agent: map the bell the plant created in `root`.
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
        let word = NonNull::new(ptr.cast::<AtomicU32>())
            .ok_or_else(|| io_err(io::Error::other("mmap returned null")))?;
        Ok(Bell { word })
    }

    fn word(&self) -> &AtomicU32 {
        // SAFETY: the mapping is page-aligned, at least 4 bytes and lives
        // while `self` does; a zero page is a valid AtomicU32.
        unsafe { self.word.as_ref() }
    }

    /// The word now: pass it to [`Bell::wait`] after a poll found nothing.
    #[inline]
    pub fn current(&self) -> u32 {
        self.word().load(Ordering::Acquire)
    }

    /// Wake every waiter (after the world or the stop was published).
    #[inline]
    pub fn ring(&self) {
        self.word().fetch_add(1, Ordering::Release);
        // Errors: none that a caller could act on (the waiters time out).
        let _ = futex::wake(self.word(), futex::Flags::empty(), i32::MAX as u32);
    }

    /// Sleep while the word still equals `seen`, at most `timeout`. Returns
    /// early on a ring (or a signal); the caller polls again either way.
    #[inline]
    pub fn wait(&self, seen: u32, timeout: Duration) {
        let ts = futex::Timespec {
            tv_sec: timeout.as_secs() as i64,
            tv_nsec: timeout.subsec_nanos() as i64,
        };
        let _ = futex::wait(self.word(), futex::Flags::empty(), seen, Some(&ts));
    }
}

impl Drop for Bell {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `map`, unmapped once.
        unsafe {
            let _ = munmap(self.word.as_ptr().cast(), LEN);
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
        let seen = agent.current();
        let t = std::thread::spawn(move || {
            let t0 = Instant::now();
            while agent.current() == seen {
                agent.wait(seen, Duration::from_secs(10));
            }
            t0.elapsed()
        });
        std::thread::sleep(Duration::from_millis(50));
        plant.ring();
        let waited = t.join().unwrap();
        assert!(
            waited < Duration::from_secs(5),
            "woken by the ring, not the timeout"
        );
        assert_eq!(plant.current(), seen.wrapping_add(1));
    }

    #[test]
    fn a_stale_word_returns_at_once_and_a_quiet_bell_times_out() {
        let dir = tempfile::tempdir().unwrap();
        let b = Bell::create(dir.path()).unwrap();
        let seen = b.current();
        b.ring();
        let t0 = Instant::now();
        b.wait(seen, Duration::from_secs(10));
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the word moved: no sleep"
        );
        let t0 = Instant::now();
        b.wait(b.current(), Duration::from_millis(20));
        assert!(
            t0.elapsed() >= Duration::from_millis(15),
            "slept until the timeout"
        );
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
