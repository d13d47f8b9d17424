//! The report channel to the orchestrator: JSON lines on the child's
//! original stdout, a pipe the orchestrator reads. The pipe is
//! non-blocking, so a child never waits on it (an orchestrator that is
//! stopped, e.g. SIGSTOP, stops reading and the pipe fills):
//!
//! - [`EventWriter::send`]: a report that matters (final report, faults,
//!   deaths, restart requests, errors). What the pipe does not take now is
//!   kept, in order, and written as soon as it can be (at every later
//!   report, at [`EventWriter::pump`], and blocking when the writer is
//!   dropped at the end of the process);
//! - [`EventWriter::offer`]: a periodic progress or status report. It is
//!   dropped (and counted, [`EventWriter::dropped`]) when the pipe is full
//!   or reports are already waiting.
//!
//! Lines are never torn: a line the pipe took in part is finished before
//! anything else is written.

use std::fs::File;
use std::io::{ErrorKind, Write};
use std::os::fd::AsRawFd;

use serde::Serialize;

/// The channel to the orchestrator (see the module docs).
pub struct EventWriter {
    out: File,
    /// Bytes owed to the pipe, in order: the rest of a line it took in
    /// part, then whole reports that must not be lost.
    pending: Vec<u8>,
    /// Periodic reports dropped because the pipe was full.
    dropped: u64,
    /// The orchestrator's end is closed: nothing more is written.
    closed: bool,
}

/// Set or clear `O_NONBLOCK` on `f`. Best effort: if it fails the pipe
/// stays as it was (blocking), as before this writer existed.
fn set_nonblocking(f: &File, on: bool) {
    let fd = f.as_raw_fd();
    // SAFETY: fcntl on a file descriptor this process owns.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags >= 0 {
            let flags = if on {
                flags | libc::O_NONBLOCK
            } else {
                flags & !libc::O_NONBLOCK
            };
            libc::fcntl(fd, libc::F_SETFL, flags);
        }
    }
}

impl EventWriter {
    /// A writer on `out` (the pipe to the orchestrator), made non-blocking.
    pub fn new(out: File) -> Self {
        set_nonblocking(&out, true);
        EventWriter {
            out,
            pending: Vec::new(),
            dropped: 0,
            closed: false,
        }
    }

    /// Send a report that must arrive (kept until the pipe takes it). If
    /// the orchestrator is gone the report is discarded: the child learns
    /// it from stdin/liveness and stops anyway.
    pub fn send<T: Serialize>(&mut self, ev: &T) {
        if self.closed {
            return;
        }
        let line = ipc_types::events::to_line(ev);
        self.pump();
        if self.pending.is_empty() {
            let n = self.write_some(line.as_bytes());
            if !self.closed {
                self.pending.extend_from_slice(&line.as_bytes()[n..]);
            }
        } else {
            self.pending.extend_from_slice(line.as_bytes());
        }
    }

    /// Send a periodic report if the pipe takes it now; else drop it (and
    /// count it). True if it was sent (or started: its rest is kept).
    pub fn offer<T: Serialize>(&mut self, ev: &T) -> bool {
        if self.closed {
            return false;
        }
        self.pump();
        if !self.pending.is_empty() {
            self.dropped += 1;
            return false;
        }
        let line = ipc_types::events::to_line(ev);
        let n = self.write_some(line.as_bytes());
        if n == 0 {
            if !self.closed {
                self.dropped += 1;
            }
            return false;
        }
        self.pending.extend_from_slice(&line.as_bytes()[n..]);
        true
    }

    /// Write what is waiting, as far as the pipe takes it now (nothing to
    /// do, no system call, when nothing waits).
    pub fn pump(&mut self) {
        if self.pending.is_empty() || self.closed {
            return;
        }
        let pending = std::mem::take(&mut self.pending);
        let n = self.write_some(&pending);
        if !self.closed {
            self.pending = pending;
            self.pending.drain(..n);
        }
    }

    /// Periodic reports dropped so far because the pipe was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Say in the process's log how many periodic reports (`what`) were
    /// skipped. Not a fault: a lockstep swarm of many agents keeps both
    /// cores under the run's realtime policy, so the orchestrator (normal
    /// policy) reads its pipes late; final reports are never skipped.
    pub fn log_skipped(&self, what: &str) {
        if self.dropped > 0 {
            tracing::info!(
                "{} periodic {what} reports skipped: the orchestrator had not read the one before (it runs below the run's realtime processes); final reports are never skipped",
                self.dropped
            );
        }
    }

    /// Reports waiting for the pipe (bytes).
    pub fn waiting(&self) -> usize {
        self.pending.len()
    }

    /// Write everything that waits, blocking until the orchestrator has
    /// read it (or is gone). Called at the end of the process.
    pub fn finish(&mut self) {
        if self.pending.is_empty() || self.closed {
            return;
        }
        set_nonblocking(&self.out, false);
        let pending = std::mem::take(&mut self.pending);
        let _ = self.out.write_all(&pending);
        set_nonblocking(&self.out, true);
    }

    /// Write as much of `buf` as the pipe takes now; the number of bytes
    /// written. A closed pipe (or another error) closes the writer.
    fn write_some(&mut self, buf: &[u8]) -> usize {
        let mut done = 0;
        while done < buf.len() {
            match self.out.write(&buf[done..]) {
                Ok(0) => break,
                Ok(n) => done += n,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(_) => {
                    self.closed = true;
                    self.pending.clear();
                    break;
                }
            }
        }
        done
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;
    use std::os::fd::FromRawFd;

    /// (read end, write end) of a fresh pipe.
    fn pipe() -> (File, File) {
        let mut fds = [0; 2];
        // SAFETY: pipe2 fills two descriptors this test then owns.
        let r = unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) };
        assert_eq!(r, 0, "pipe2");
        // SAFETY: fresh descriptors, owned by the Files from here on.
        unsafe { (File::from_raw_fd(fds[0]), File::from_raw_fd(fds[1])) }
    }

    fn read_all(mut r: File) -> String {
        let mut s = String::new();
        r.read_to_string(&mut s).expect("read the pipe");
        s
    }

    #[derive(Serialize)]
    struct Ev {
        seq: u64,
        pad: String,
    }

    /// Nobody reads: periodic reports are dropped and counted, every kept
    /// report arrives whole and in order once the reader reads, and no
    /// call ever blocks.
    #[test]
    fn a_full_pipe_drops_progress_keeps_what_matters_and_never_tears_a_line() {
        let (r, w) = pipe();
        let mut ev = EventWriter::new(w);
        let pad = "x".repeat(3000);
        let mut offered = 0u64;
        let mut sent = Vec::new();
        for seq in 0..200u64 {
            if seq.is_multiple_of(10) {
                ev.send(&Ev {
                    seq,
                    pad: pad.clone(),
                });
                sent.push(seq);
            } else if ev.offer(&Ev {
                seq,
                pad: pad.clone(),
            }) {
                offered += 1;
            }
        }
        // A pipe holds 64 KiB: most of the 600 KB could not go.
        assert!(ev.dropped() > 100, "dropped {}", ev.dropped());
        assert_eq!(offered + ev.dropped(), 180);
        assert!(ev.waiting() > 0);
        let reader = std::thread::spawn(move || read_all(r));
        drop(ev); // blocking flush of what is kept, then the pipe closes
        let text = reader.join().expect("reader");
        let mut kept = Vec::new();
        let mut lines = 0u64;
        for line in text.lines() {
            let v: serde_json::Value = serde_json::from_str(line).expect("a whole JSON line");
            let seq = v["seq"].as_u64().expect("seq");
            if seq.is_multiple_of(10) {
                kept.push(seq);
            }
            lines += 1;
        }
        assert_eq!(kept, sent, "every kept report, in order");
        assert_eq!(lines, sent.len() as u64 + offered);
        assert!(text.ends_with('\n'));
    }

    /// A reader that went away: sends return at once and do nothing.
    #[test]
    fn a_closed_pipe_is_not_an_error() {
        let (r, w) = pipe();
        drop(r);
        let mut ev = EventWriter::new(w);
        ev.send(&Ev {
            seq: 1,
            pad: String::new(),
        });
        assert!(!ev.offer(&Ev {
            seq: 2,
            pad: String::new(),
        }));
        assert_eq!(ev.waiting(), 0);
    }
}
