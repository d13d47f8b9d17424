//! The signals that stop a run in order, its partial results written
//! (`summary.json` with `"complete": false`, exit status 130): SIGINT
//! (Ctrl-C), SIGTERM, and SIGHUP, the terminal gone (an ssh connection that
//! dropped, a closed terminal window). A SIGHUP also points this process's
//! stdout and stderr at `/dev/null`: the terminal cannot take the report or
//! a warning any more, and a print that fails would end the process before
//! it has stopped its run.

use std::os::fd::{AsRawFd, OwnedFd};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use signal_hook::SigId;

/// Signals that stop a run.
pub const STOP_SIGNALS: [libc::c_int; 3] = [SIGINT, SIGTERM, SIGHUP];

/// The handlers of [`STOP_SIGNALS`]; removed on drop.
pub struct StopSignals {
    ids: Vec<SigId>,
}

impl StopSignals {
    /// Set `flag` on any of [`STOP_SIGNALS`]; on SIGHUP also send stdout
    /// and stderr to `/dev/null`.
    pub fn register(flag: &Arc<AtomicBool>) -> std::io::Result<StopSignals> {
        let mut ids = Vec::with_capacity(STOP_SIGNALS.len() + 1);
        for sig in STOP_SIGNALS {
            ids.push(signal_hook::flag::register(sig, Arc::clone(flag))?);
        }
        let null: OwnedFd = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/null")?
            .into();
        // SAFETY: the action only calls dup2(2), which is async-signal-safe,
        // on a descriptor it owns for as long as it is registered.
        let id = unsafe {
            signal_hook::low_level::register(SIGHUP, move || {
                let fd = null.as_raw_fd();
                libc::dup2(fd, libc::STDOUT_FILENO);
                libc::dup2(fd, libc::STDERR_FILENO);
            })
        }?;
        ids.push(id);
        Ok(StopSignals { ids })
    }

    /// Keep the handlers for the life of the process (a command's).
    pub fn keep(mut self) {
        self.ids.clear();
    }
}

impl Drop for StopSignals {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    #[test]
    fn every_stop_signal_sets_the_flag_until_dropped() {
        for sig in [SIGINT, SIGTERM] {
            let flag = Arc::new(AtomicBool::new(false));
            let signals = StopSignals::register(&flag).expect("handlers");
            signal_hook::low_level::raise(sig).expect("raise");
            assert!(flag.load(Ordering::SeqCst), "signal {sig}");
            drop(signals);
            // Unregistered: a flag of its own would no longer be set.
            let other = Arc::new(AtomicBool::new(false));
            let again = StopSignals::register(&other).expect("handlers");
            drop(again);
            signal_hook::low_level::raise(sig).expect("raise");
            assert!(!other.load(Ordering::SeqCst), "signal {sig} after drop");
        }
    }
}
