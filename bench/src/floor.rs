//! The `floor` row: what a tick costs this machine when nothing is sent.
//!
//! The same processes as the `uds` row (`bench-node`, the same pinning and
//! scheduling policy), waiting as the runtime's processes wait
//! ([`runtime::wait`]: in lockstep yield-polling, the agent yielding once
//! after its tick; in realtime the plant sleeping until each deadline, the
//! agents sleeping until [`REALTIME_WAKE_AHEAD`] before the next tick, then
//! polling), but with no transport and no controller: the plant releases a
//! tick by storing its number in one shared page (a memfd every node
//! inherits), each agent that sees it stamps it done and waits for the
//! next. What is left is the part of a tick no transport can avoid on this
//! machine (every process woken and switched in once, a cache line passed
//! between cores), so the table's `× iceoryx2` column shows how far a
//! transport is from what the machine allows, measured in the same run.
//!
//! Round trip: lockstep, the release → the plant sees every agent done;
//! realtime, the release → the last agent's done stamp (as the runtime's
//! realtime round trip ends at the commands' send stamps), looked at just
//! before the next deadline; a tick some agent has not done by then is
//! missed.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use ipc_types::bell::Chime;
use ipc_types::MAX_FOLLOWERS;
use runtime::wait::{self, Backoff, WaitPolicy, REALTIME_WAKE_AHEAD};

use super::common::Watch;
use super::proto::{self, now_ns, BenchMode, HistData, NodeConfig, NodeReport};

/// `Page::released` after the last tick.
const STOP: u64 = u64::MAX;

/// One agent's slot, a cache line of its own (no false sharing between
/// agents on different cores).
#[repr(C, align(64))]
struct Slot {
    /// The last released tick this agent has done (0: none).
    tick: AtomicU64,
    /// When (CLOCK_MONOTONIC ns).
    ns: AtomicU64,
}

/// The shared page. All zeros is the initial state (a fresh memfd).
#[repr(C)]
struct Page {
    /// Agents that have mapped the page and wait for the first tick.
    ready: AtomicU64,
    /// Ticks released (tick k of the run is release k + 1), or [`STOP`].
    released: AtomicU64,
    /// Completions so far: release r is done by all when `done` = r·n.
    done: AtomicU64,
    /// Realtime: release r + 1 is due at `start_ns` + r·dt (set before
    /// the first release).
    start_ns: AtomicU64,
    /// Rung after every release: a waiter whose polling ran out naps on
    /// it, as the runtime's agents nap on their tick bell.
    bell: Chime,
    agents: [Slot; MAX_FOLLOWERS],
}

/// The page, created by the orchestrator: an anonymous memfd (nothing on a
/// file system to leave behind), close-on-exec; the spawner lets each node
/// inherit it.
pub fn create_page() -> Result<OwnedFd> {
    // SAFETY: a valid NUL-terminated name and flags.
    let fd = unsafe { libc::memfd_create(c"safeswarm-bench-floor".as_ptr(), libc::MFD_CLOEXEC) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error()).context("memfd_create for the floor's page");
    }
    // SAFETY: fd was just created and is owned by nobody else.
    let fd = unsafe { OwnedFd::from_raw_fd(fd) };
    // SAFETY: a valid fd and length.
    if unsafe { libc::ftruncate(fd.as_raw_fd(), std::mem::size_of::<Page>() as libc::off_t) } != 0 {
        return Err(std::io::Error::last_os_error()).context("sizing the floor's page");
    }
    Ok(fd)
}

/// A node's mapping of the page.
struct Mapped {
    page: *const Page,
}

impl Mapped {
    fn of(cfg: &NodeConfig) -> Result<Self> {
        let Some(fd) = cfg.page_fd else {
            bail!("the floor row needs its shared page (started by `orchestrator bench`)");
        };
        let len = std::mem::size_of::<Page>();
        // SAFETY: mapping `len` bytes of an inherited memfd of that size.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd,
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error()).context("mapping the floor's page");
        }
        Ok(Self {
            page: p as *const Page,
        })
    }

    fn page(&self) -> &Page {
        // SAFETY: the mapping lives as long as self and is page-aligned;
        // every bit pattern (zeros first) is a valid Page of atomics.
        unsafe { &*self.page }
    }
}

impl Drop for Mapped {
    fn drop(&mut self) {
        // SAFETY: unmapping what `of` mapped, once.
        unsafe {
            libc::munmap(self.page as *mut libc::c_void, std::mem::size_of::<Page>());
        }
    }
}

/// The plant: wait for every agent, release the ticks, time them.
pub fn plant(cfg: &NodeConfig) -> Result<NodeReport> {
    let n = cfg.n as usize;
    if n == 0 || n > MAX_FOLLOWERS {
        bail!("{n} agents: the floor's page holds 1..={MAX_FOLLOWERS}");
    }
    let map = Mapped::of(cfg)?;
    let page = map.page();
    let mut watch = Watch::new(cfg.orchestrator_pid, 0);
    let setup = Instant::now();
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    while page.ready.load(Ordering::Acquire) < n as u64 {
        watch.check()?;
        if setup.elapsed() > Duration::from_secs(30) {
            bail!(
                "{} of {n} agents ready after 30 s",
                page.ready.load(Ordering::Relaxed)
            );
        }
        backoff.idle_sleep();
    }
    let mut round_trip = proto::histogram();
    let mut record = |k: u64, ns: u64| {
        if k >= cfg.warmup {
            let _ = round_trip.record(ns.max(1));
        }
    };
    let (mut missed, mut overruns) = (0, 0);
    let started = Instant::now();
    match cfg.mode {
        BenchMode::Lockstep => {
            for k in 0..cfg.ticks {
                let t0 = now_ns();
                page.released.store(k + 1, Ordering::Release);
                page.bell.ring();
                let all = (k + 1) * n as u64;
                let mut backoff = Backoff::new(WaitPolicy::LOCKSTEP);
                while page.done.load(Ordering::Acquire) < all {
                    watch.check()?;
                    backoff.idle_sleep();
                }
                record(k, now_ns().saturating_sub(t0));
            }
        }
        BenchMode::Realtime => {
            let dt = cfg.dt_ns;
            let start = now_ns() + 1_000_000;
            page.start_ns.store(start, Ordering::Release);
            for k in 0..cfg.ticks {
                let due = start + k * dt;
                wait::sleep_until_monotonic_ns(due);
                let t0 = now_ns();
                if t0.saturating_sub(due) > dt && k >= cfg.warmup {
                    overruns += 1;
                }
                page.released.store(k + 1, Ordering::Release);
                page.bell.ring();
                // One look just before the next deadline (the plant sleeps
                // above the agents, as the runtime's does).
                wait::sleep_until_monotonic_ns((due + dt).saturating_sub(30_000).max(t0));
                let slots = &page.agents[..n];
                if slots.iter().all(|s| s.tick.load(Ordering::Acquire) > k) {
                    let last = slots
                        .iter()
                        .map(|s| s.ns.load(Ordering::Relaxed))
                        .max()
                        .unwrap_or(t0);
                    record(k, last.saturating_sub(t0));
                } else if k >= cfg.warmup {
                    missed += 1;
                }
                watch.check()?;
            }
        }
    }
    let loop_s = started.elapsed().as_secs_f64();
    page.released.store(STOP, Ordering::Release);
    page.bell.ring();
    Ok(NodeReport {
        ticks: cfg.ticks,
        round_trip: HistData::of(&round_trip),
        missed,
        overruns,
        loop_s,
        ..Default::default()
    })
}

/// Agent `i`: wait for each release, stamp it done.
pub fn agent(cfg: &NodeConfig, i: usize) -> Result<NodeReport> {
    if i >= MAX_FOLLOWERS {
        bail!("agent {i}: the floor's page holds {MAX_FOLLOWERS} agents");
    }
    let map = Mapped::of(cfg)?;
    let page = map.page();
    let slot = &page.agents[i];
    let mut watch = Watch::new(cfg.orchestrator_pid, cfg.plant_pid);
    let (realtime, policy) = match cfg.mode {
        BenchMode::Lockstep => (false, WaitPolicy::LOCKSTEP),
        BenchMode::Realtime => (true, WaitPolicy::REALTIME_AGENT),
    };
    page.ready.fetch_add(1, Ordering::AcqRel);
    let mut seen = 0;
    loop {
        let start = page.start_ns.load(Ordering::Acquire);
        if realtime && seen > 0 && start > 0 {
            // Release seen + 1 is due at start + seen·dt.
            let due = start + seen * cfg.dt_ns;
            wait::sleep_until_monotonic_ns(
                due.saturating_sub(REALTIME_WAKE_AHEAD.as_nanos() as u64),
            );
        }
        let mut backoff = Backoff::new(policy);
        let r = loop {
            // Read before the poll: a ring after it moves the word.
            let rung = page.bell.current();
            let r = page.released.load(Ordering::Acquire);
            if r != seen {
                break r;
            }
            if let Err(e) = watch.check() {
                // The plant may have stopped and exited since the load.
                if page.released.load(Ordering::Acquire) == STOP {
                    break STOP;
                }
                return Err(e);
            }
            backoff.idle(|nap| page.bell.wait(rung, nap));
        };
        if r == STOP {
            break;
        }
        seen = r;
        slot.ns.store(now_ns(), Ordering::Relaxed);
        slot.tick.store(r, Ordering::Release);
        page.done.fetch_add(1, Ordering::AcqRel);
        if !realtime {
            // As the runtime's agent: the next release needs every other
            // agent first, so hand the core on before the first poll.
            wait::yield_now();
        }
    }
    Ok(NodeReport {
        ticks: seen,
        ..Default::default()
    })
}
