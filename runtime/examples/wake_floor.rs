//! The floor under a lockstep tick with more processes than cores: one
//! "plant" and N "agent" processes (forked, sharing one anonymous page)
//! that do only the unavoidable part of a tick — the plant releases the
//! tick and works `plant_us`, every agent wakes, works `agent_us` (a busy
//! loop standing in for its receives, step and sends), reports done, and
//! waits for the next tick — with one of three ways of waiting:
//!
//! - `poll`: every waiter polls with `sched_yield` between polls (what the
//!   runtime did before the wake table);
//! - `broadcast`: agents block on one futex word; the plant wakes them all
//!   with one `FUTEX_WAKE`; the last agent wakes the plant;
//! - `chain`: agents block on a futex word each; the plant wakes the head
//!   of each of `chains` chains, each agent wakes the next one of its chain
//!   when done, each tail wakes the plant (with `pin`, chain c runs on
//!   CPU c, so every wake-up but the heads' stays on its core);
//! - `sleep` (realtime only): agents sleep until `SAFESWARM_FLOOR_AHEAD_US`
//!   (default 200) before the tick is due, then poll (what the runtime's
//!   realtime agents do).
//!
//! With a `PERIOD_US` the floor is that of a realtime run instead: the
//! plant releases tick k at t0 + k·period (an absolute sleep, SCHED_FIFO
//! 11; agents SCHED_FIFO 10, as the runtime's defaults) without waiting for
//! the agents, and a tick whose agents are not all done when the next one
//! is due is missed.
//!
//! ```sh
//! cargo run --release -p safeswarm-runtime --example wake_floor -- \
//!     STRATEGY AGENTS [TICKS] [AGENT_US] [PLANT_US] [CHAINS] [pin|free] [PERIOD_US]
//! ```
//!
//! Prints the median and p99 of the tick (release to all done) in µs, and
//! realtime the ticks missed, the plant's overruns and the CPU used.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

use rustix::thread::futex;

const MAX: usize = 256;

#[repr(C)]
struct Shared {
    /// Tick released by the plant (broadcast and poll wait on it).
    tick: AtomicU32,
    /// Agents done with the current tick.
    done: AtomicU32,
    /// Chain tails done with the current tick.
    tails: AtomicU32,
    /// The plant's wake-up word.
    plant: AtomicU32,
    /// Per agent: its wake-up word (chain).
    agent: [AtomicU32; MAX],
    /// Realtime: per agent, the last tick done and when (CLOCK_MONOTONIC).
    done_tick: [AtomicU32; MAX],
    done_ns: [AtomicU64; MAX],
    /// Realtime: tick k is due at `t0_ns` + k·period.
    t0_ns: AtomicU64,
}

#[derive(Clone, Copy, PartialEq)]
enum Strategy {
    Poll,
    Broadcast,
    Chain,
    Sleep,
}

struct Setup {
    strategy: Strategy,
    n: usize,
    ticks: u32,
    agent_us: f64,
    plant_us: f64,
    chains: usize,
    pin: bool,
    /// 0: lockstep.
    period_ns: u64,
}

fn busy(us: f64) {
    if us <= 0.0 {
        return;
    }
    let t0 = runtime::wait::monotonic_ns();
    let ns = (us * 1000.0) as u64;
    while runtime::wait::monotonic_ns() - t0 < ns {
        std::hint::spin_loop();
    }
}

fn wait_changed(word: &AtomicU32, seen: u32) {
    let timeout = rustix::thread::futex::Timespec {
        tv_sec: 0,
        tv_nsec: 10_000_000,
    };
    while word.load(Ordering::Acquire) == seen {
        let _ = futex::wait(word, futex::Flags::empty(), seen, Some(&timeout));
    }
}

fn bump_and_wake(word: &AtomicU32) {
    word.fetch_add(1, Ordering::Release);
    let _ = futex::wake(word, futex::Flags::empty(), 1);
}

/// `SAFESWARM_FLOOR_RR=1`: every process SCHED_RR priority 1 (needs
/// CAP_SYS_NICE), where `sched_yield` is a strict round robin.
fn maybe_rr() {
    if std::env::var_os("SAFESWARM_FLOOR_RR").is_some() {
        let p = libc::sched_param { sched_priority: 1 };
        // SAFETY: valid parameter for this process.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_RR, &p) };
    }
}

fn pin_to(cpu: usize) {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    let _ = rustix::thread::sched_setaffinity(None, &set);
}

/// Chain c holds agents c, c + chains, c + 2·chains, …
fn next_in_chain(i: usize, s: &Setup) -> Option<usize> {
    let j = i + s.chains;
    (j < s.n).then_some(j)
}

fn agent(sh: &Shared, i: usize, s: &Setup) {
    let cpus = runtime::wait::online_cpus();
    if s.pin {
        pin_to((i % s.chains) % cpus);
    }
    maybe_rr();
    if s.period_ns > 0 {
        return realtime_agent(sh, i, s);
    }
    let n = s.n as u32;
    for k in 1..=s.ticks {
        match s.strategy {
            Strategy::Poll | Strategy::Sleep => {
                while sh.tick.load(Ordering::Acquire) < k {
                    runtime::wait::yield_now();
                }
            }
            Strategy::Broadcast => loop {
                let t = sh.tick.load(Ordering::Acquire);
                if t >= k {
                    break;
                }
                let timeout = futex::Timespec {
                    tv_sec: 0,
                    tv_nsec: 10_000_000,
                };
                let _ = futex::wait(&sh.tick, futex::Flags::empty(), t, Some(&timeout));
            },
            Strategy::Chain => {
                while sh.agent[i].load(Ordering::Acquire) < k {
                    wait_changed(&sh.agent[i], k - 1);
                }
            }
        }
        busy(s.agent_us);
        let before = sh.done.fetch_add(1, Ordering::AcqRel);
        match s.strategy {
            Strategy::Poll | Strategy::Sleep => {}
            Strategy::Broadcast => {
                if before + 1 == n {
                    bump_and_wake(&sh.plant);
                }
            }
            Strategy::Chain => match next_in_chain(i, s) {
                Some(j) => bump_and_wake(&sh.agent[j]),
                None => {
                    let t = sh.tails.fetch_add(1, Ordering::AcqRel);
                    if t + 1 == s.chains.min(s.n) as u32 {
                        bump_and_wake(&sh.plant);
                    }
                }
            },
        }
    }
}

/// SCHED_FIFO at `p` (the runtime's realtime policy); ignored if refused.
fn fifo(p: i32) {
    let p = libc::sched_param { sched_priority: p };
    // SAFETY: valid parameter for this process.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
}

fn broadcast_wait(word: &AtomicU32, k: u32) {
    loop {
        let t = word.load(Ordering::Acquire);
        if t >= k {
            return;
        }
        let timeout = futex::Timespec {
            tv_sec: 0,
            tv_nsec: 10_000_000,
        };
        let _ = futex::wait(word, futex::Flags::empty(), t, Some(&timeout));
    }
}

fn realtime_agent(sh: &Shared, i: usize, s: &Setup) {
    fifo(10);
    let ahead_ns = std::env::var("SAFESWARM_FLOOR_AHEAD_US")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(200_000, |us| (us * 1000.0) as u64);
    let mut k = 1;
    while k <= s.ticks {
        match s.strategy {
            Strategy::Broadcast | Strategy::Chain => broadcast_wait(&sh.tick, k),
            Strategy::Poll | Strategy::Sleep => {
                if s.strategy == Strategy::Sleep {
                    let due = sh.t0_ns.load(Ordering::Acquire) + k as u64 * s.period_ns;
                    runtime::wait::sleep_until_monotonic_ns(due.saturating_sub(ahead_ns));
                }
                while sh.tick.load(Ordering::Acquire) < k {
                    runtime::wait::yield_now();
                }
            }
        }
        // Late: skip to the newest tick, as a realtime agent does.
        let k_now = sh.tick.load(Ordering::Acquire);
        busy(s.agent_us);
        sh.done_ns[i].store(runtime::wait::monotonic_ns(), Ordering::Release);
        sh.done_tick[i].store(k_now, Ordering::Release);
        k = k_now + 1;
    }
}

/// Realtime: (round trips of the complete ticks, missed, overruns).
fn realtime_plant(sh: &Shared, s: &Setup) -> (Vec<u64>, u64, u64) {
    fifo(11);
    let n = s.n;
    let mut rts = Vec::with_capacity(s.ticks as usize);
    let (mut missed, mut overruns) = (0, 0);
    let t0 = runtime::wait::monotonic_ns() + 100_000_000;
    sh.t0_ns.store(t0, Ordering::Release);
    let mut released = 0u64;
    for k in 1..=s.ticks + 1 {
        let due = t0 + k as u64 * s.period_ns;
        runtime::wait::sleep_until_monotonic_ns(due);
        let now = runtime::wait::monotonic_ns();
        if now.saturating_sub(due) > s.period_ns {
            overruns += 1;
        }
        if k > 1 {
            let prev = k - 1;
            let all = (0..n).all(|i| sh.done_tick[i].load(Ordering::Acquire) >= prev);
            if all {
                let last = (0..n)
                    .map(|i| sh.done_ns[i].load(Ordering::Acquire))
                    .max()
                    .unwrap_or(0);
                rts.push(last.saturating_sub(released));
            } else {
                missed += 1;
            }
        }
        if k > s.ticks {
            break;
        }
        busy(s.plant_us);
        released = runtime::wait::monotonic_ns();
        sh.tick.store(k, Ordering::Release);
        if matches!(s.strategy, Strategy::Broadcast | Strategy::Chain) {
            let _ = futex::wake(&sh.tick, futex::Flags::empty(), u32::MAX >> 1);
        }
    }
    (rts, missed, overruns)
}

fn plant(sh: &Shared, s: &Setup) -> Vec<u64> {
    if s.pin {
        pin_to(0);
    }
    maybe_rr();
    let n = s.n as u32;
    let mut ticks_ns = Vec::with_capacity(s.ticks as usize);
    std::thread::sleep(Duration::from_millis(100));
    for k in 1..=s.ticks {
        busy(s.plant_us);
        let t0 = runtime::wait::monotonic_ns();
        sh.done.store(0, Ordering::Release);
        sh.tails.store(0, Ordering::Release);
        let plant_seen = sh.plant.load(Ordering::Acquire);
        sh.tick.store(k, Ordering::Release);
        match s.strategy {
            Strategy::Poll | Strategy::Sleep => {}
            Strategy::Broadcast => {
                let _ = futex::wake(&sh.tick, futex::Flags::empty(), u32::MAX >> 1);
            }
            Strategy::Chain => {
                for c in 0..s.chains.min(s.n) {
                    bump_and_wake(&sh.agent[c]);
                }
            }
        }
        match s.strategy {
            Strategy::Poll | Strategy::Sleep => {
                while sh.done.load(Ordering::Acquire) < n {
                    runtime::wait::yield_now();
                }
            }
            _ => {
                while sh.done.load(Ordering::Acquire) < n {
                    wait_changed(&sh.plant, plant_seen);
                }
            }
        }
        ticks_ns.push(runtime::wait::monotonic_ns() - t0);
    }
    ticks_ns
}

fn parse() -> Result<Setup, String> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let get = |i: usize, d: &str| a.get(i).cloned().unwrap_or_else(|| d.to_string());
    let strategy = match get(0, "chain").as_str() {
        "poll" => Strategy::Poll,
        "broadcast" => Strategy::Broadcast,
        "chain" => Strategy::Chain,
        "sleep" => Strategy::Sleep,
        other => return Err(format!("unknown strategy {other}")),
    };
    let num = |i: usize, d: &str| -> Result<f64, String> {
        get(i, d)
            .parse::<f64>()
            .map_err(|e| format!("argument {}: {e}", i + 1))
    };
    let n = num(1, "64")? as usize;
    if n == 0 || n > MAX {
        return Err(format!("agents: 1 to {MAX}"));
    }
    Ok(Setup {
        strategy,
        n,
        ticks: num(2, "5000")? as u32,
        agent_us: num(3, "2")?,
        plant_us: num(4, "10")?,
        chains: (num(5, "2")? as usize).max(1),
        pin: get(6, "pin") == "pin",
        period_ns: (num(7, "0")? * 1000.0) as u64,
    })
}

fn main() {
    let s = match parse() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("wake_floor: {e}");
            std::process::exit(2);
        }
    };
    let size = std::mem::size_of::<Shared>();
    // SAFETY: a fresh anonymous shared mapping (memmap2's anonymous maps
    // are private: a fork would copy them).
    let ptr = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            size,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED | libc::MAP_ANONYMOUS,
            -1,
            0,
        )
    };
    if ptr == libc::MAP_FAILED {
        eprintln!("wake_floor: mmap failed");
        std::process::exit(1);
    }
    // SAFETY: a zeroed page is a valid `Shared` (atomics of zero); the map
    // lives until the process exits.
    let sh: &Shared = unsafe { &*(ptr as *const Shared) };
    let mut pids = Vec::with_capacity(s.n);
    for i in 0..s.n {
        // SAFETY: the child runs only its own loop and `_exit`s.
        let pid = unsafe { libc::fork() };
        if pid == 0 {
            // SAFETY: prctl with constant arguments; ends the child with the parent.
            unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
            agent(sh, i, &s);
            // SAFETY: ends the child without running the parent's destructors.
            unsafe { libc::_exit(0) };
        }
        if pid < 0 {
            eprintln!("wake_floor: fork failed");
            break;
        }
        pids.push(pid);
    }
    let usage0 = children_cpu_s();
    let (mut ticks, realtime) = if s.period_ns > 0 {
        let (rts, missed, overruns) = {
            if s.pin {
                pin_to(0);
            }
            realtime_plant(sh, &s)
        };
        (rts, Some((missed, overruns)))
    } else {
        (plant(sh, &s), None)
    };
    for pid in pids {
        let mut status = 0;
        // SAFETY: waiting on our own child.
        unsafe { libc::waitpid(pid, &mut status, 0) };
    }
    let cpu_s = children_cpu_s() - usage0 + self_cpu_s();
    let mean = ticks.iter().sum::<u64>() as f64 / ticks.len().max(1) as f64 / 1000.0;
    ticks.sort_unstable();
    let q = |x: f64| ticks[((ticks.len() - 1) as f64 * x) as usize] as f64 / 1000.0;
    let name = match s.strategy {
        Strategy::Poll => "poll",
        Strategy::Broadcast => "broadcast",
        Strategy::Chain => "chain",
        Strategy::Sleep => "sleep",
    };
    println!(
        "{name:9} agents {:3} chains {} {} agent {:.1} µs plant {:.1} µs: tick mean {:7.1} p50 {:7.1} p99 {:7.1} µs",
        s.n,
        s.chains,
        if s.pin { "pin " } else { "free" },
        s.agent_us,
        s.plant_us,
        mean,
        q(0.5),
        q(0.99)
    );
    if let Some((missed, overruns)) = realtime {
        let wall_s = s.ticks as f64 * s.period_ns as f64 * 1e-9;
        println!(
            "realtime, period {:.0} µs: missed {missed} of {} ticks ({:.2} %), plant overruns {overruns}, CPU {:.0} % of one core",
            s.period_ns as f64 / 1000.0,
            s.ticks,
            100.0 * missed as f64 / s.ticks.max(1) as f64,
            100.0 * cpu_s / wall_s
        );
    }
}

fn rusage_s(who: i32) -> f64 {
    // SAFETY: a zeroed rusage is valid output space.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid out-pointer.
    unsafe { libc::getrusage(who, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// CPU seconds of the waited-for children.
fn children_cpu_s() -> f64 {
    rusage_s(libc::RUSAGE_CHILDREN)
}

fn self_cpu_s() -> f64 {
    rusage_s(libc::RUSAGE_SELF)
}
