//! How rows reach `trajectory.csv`: buffered in memory and handed to the
//! file in whole lines only, when [`FLUSH_BYTES`] wait, at least once a
//! second of wall time while rows come, and at the end. A process killed
//! at any moment leaves a file of whole lines, at most about a second
//! behind.
//!
//! A write that fails (a full disk) stops the file, not the run: the file
//! is cut back to its whole lines ([`CutBack`]), no row is written after
//! it, and [`CsvStopped`] says from which tick on the rows are missing
//! (the run's metrics still see every tick).

use std::io::Write;
use std::time::{Duration, Instant};

/// Bytes of rows that are written out at once, whatever the time.
pub const FLUSH_BYTES: usize = 1 << 20;
/// Longest wall time rows wait in memory (while rows keep coming).
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// A sink of rows that can be cut back to a length: after a failed write
/// the file keeps only its whole lines (a torn last row would read as a
/// row with wrong numbers).
pub trait CutBack {
    /// Shorten to `len` bytes; the next write goes there.
    fn cut_back(&mut self, len: u64) -> std::io::Result<()>;
}

impl CutBack for std::fs::File {
    fn cut_back(&mut self, len: u64) -> std::io::Result<()> {
        use std::io::{Seek, SeekFrom};
        self.set_len(len)?;
        self.seek(SeekFrom::Start(len)).map(|_| ())
    }
}

impl CutBack for Vec<u8> {
    fn cut_back(&mut self, len: u64) -> std::io::Result<()> {
        self.truncate(usize::try_from(len).unwrap_or(usize::MAX));
        Ok(())
    }
}

impl CutBack for std::io::Sink {
    fn cut_back(&mut self, _len: u64) -> std::io::Result<()> {
        Ok(())
    }
}

impl<T: CutBack + ?Sized> CutBack for &mut T {
    fn cut_back(&mut self, len: u64) -> std::io::Result<()> {
        (**self).cut_back(len)
    }
}

/// `trajectory.csv` stopped: a write failed, and from `from_tick` on no
/// row is in the file (the rows before it are, in whole lines).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CsvStopped {
    /// The first tick whose rows are not in the file.
    pub from_tick: u64,
    /// What the write said (e.g. "No space left on device (os error 28)").
    pub error: String,
    /// Cutting the file back to its whole lines failed too: why (its last
    /// row may then be torn).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cut_back_error: Option<String>,
}

/// Rows on their way to the file (see the module docs).
pub(super) struct WholeLines<W: Write + CutBack> {
    out: W,
    buf: Vec<u8>,
    last_write: Instant,
    /// Bytes of whole lines in the file.
    whole: u64,
    /// The first tick with a row in `buf`.
    pending_from: Option<u64>,
    /// Rows in `buf`, and rows in the file.
    pending_rows: u64,
    rows_out: u64,
    stopped: Option<CsvStopped>,
}

impl<W: Write + CutBack> WholeLines<W> {
    pub(super) fn new(out: W) -> Self {
        WholeLines {
            out,
            buf: Vec::with_capacity(FLUSH_BYTES + (64 << 10)),
            last_write: Instant::now(),
            whole: 0,
            pending_from: None,
            pending_rows: 0,
            rows_out: 0,
            stopped: None,
        }
    }

    /// The header, written out at once: a file that cannot take it is an
    /// error of the run's start.
    pub(super) fn header(&mut self, line: &str) -> std::io::Result<()> {
        self.out.write_all(line.as_bytes())?;
        self.out.write_all(b"\n")?;
        self.out.flush()?;
        self.whole += line.len() as u64 + 1;
        Ok(())
    }

    /// Whether rows still go to the file.
    pub(super) fn open(&self) -> bool {
        self.stopped.is_none()
    }

    /// Where one row of tick `tick` is written (in memory).
    pub(super) fn row(&mut self, tick: u64) -> &mut Vec<u8> {
        self.pending_from.get_or_insert(tick);
        self.pending_rows += 1;
        &mut self.buf
    }

    /// After whole lines: write them out if enough wait or a second has
    /// passed since the last write (one look at the clock).
    pub(super) fn line_end(&mut self) {
        if self.buf.len() >= FLUSH_BYTES || self.last_write.elapsed() >= FLUSH_EVERY {
            self.write_out();
        }
    }

    /// Everything buffered to the file, now; a failure stops the file.
    pub(super) fn write_out(&mut self) {
        self.last_write = Instant::now();
        if self.buf.is_empty() || self.stopped.is_some() {
            return;
        }
        match self
            .out
            .write_all(&self.buf)
            .and_then(|()| self.out.flush())
        {
            Ok(()) => {
                self.whole += self.buf.len() as u64;
                self.rows_out += self.pending_rows;
                self.buf.clear();
            }
            Err(e) => {
                self.stopped = Some(CsvStopped {
                    from_tick: self.pending_from.unwrap_or(0),
                    error: e.to_string(),
                    cut_back_error: self.out.cut_back(self.whole).err().map(|e| e.to_string()),
                });
                self.buf = Vec::new();
            }
        }
        self.pending_from = None;
        self.pending_rows = 0;
    }

    /// Rows in the file.
    pub(super) fn rows_out(&self) -> u64 {
        self.rows_out
    }

    /// Why the file stopped, if it did.
    pub(super) fn stopped(&self) -> Option<&CsvStopped> {
        self.stopped.as_ref()
    }
}

/// The end of a `trajectory.csv`: its length and its last bytes.
struct Tail {
    file: std::fs::File,
    len: u64,
    /// Offset of `bytes` in the file.
    from: u64,
    bytes: Vec<u8>,
}

impl Tail {
    /// A row is ~200 bytes; the last 64 KiB hold many.
    fn read(path: &std::path::Path, write: bool) -> std::io::Result<Tail> {
        use std::io::{Read, Seek, SeekFrom};
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(write)
            .open(path)?;
        let len = file.metadata()?.len();
        let from = len.saturating_sub(64 << 10);
        file.seek(SeekFrom::Start(from))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        Ok(Tail {
            file,
            len,
            from,
            bytes,
        })
    }

    /// Bytes of `bytes` up to and with its last newline (None: no newline).
    fn whole(&self) -> Option<usize> {
        self.bytes.iter().rposition(|&b| b == b'\n').map(|i| i + 1)
    }
}

/// The tick of the last whole row of the `trajectory.csv` at `path`
/// (None: no row yet), read from the file's end: what a run that lost its
/// plant knows it recorded.
pub fn last_recorded_tick(path: &std::path::Path) -> std::io::Result<Option<u64>> {
    let tail = Tail::read(path, false)?;
    let Some(end) = tail.whole() else {
        return Ok(None);
    };
    let whole = &tail.bytes[..end - 1];
    let line = match whole.iter().rposition(|&b| b == b'\n') {
        Some(i) => &whole[i + 1..],
        None => whole,
    };
    let first = line.split(|&b| b == b',').next().unwrap_or_default();
    Ok(std::str::from_utf8(first).ok().and_then(|t| t.parse().ok()))
}

/// Once the process that wrote the `trajectory.csv` at `path` is gone:
/// cut off a torn last row, so the file holds whole lines only. Rows are
/// handed to the file in whole lines, but a write that a SIGKILL
/// interrupts is cut short wherever the kernel was copying (Linux checks
/// for a fatal signal between pages). Returns the bytes cut (0: the file
/// was whole; a file without a newline in its last 64 KiB is left alone).
pub fn cut_torn_row(path: &std::path::Path) -> std::io::Result<u64> {
    let tail = Tail::read(path, true)?;
    let Some(end) = tail.whole() else {
        return Ok(0);
    };
    let whole = tail.from + end as u64;
    if whole < tail.len {
        tail.file.set_len(whole)?;
    }
    Ok(tail.len - whole)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_whole_row_gives_the_tick() {
        let dir = std::env::temp_dir().join(format!("ss-lines-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("trajectory.csv");
        std::fs::write(&p, "tick,t,agent\n").expect("write");
        assert_eq!(
            last_recorded_tick(&p).expect("read"),
            None,
            "the header only"
        );
        std::fs::write(&p, "tick,t,agent\n10,0.01,1\n10,0.01,2\n20,0.0").expect("write");
        assert_eq!(
            last_recorded_tick(&p).expect("read"),
            Some(10),
            "a torn row is skipped"
        );
        assert_eq!(cut_torn_row(&p).expect("cut"), 6, "the torn row is cut");
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            "tick,t,agent\n10,0.01,1\n10,0.01,2\n"
        );
        assert_eq!(cut_torn_row(&p).expect("cut"), 0, "a whole file stays");
        assert_eq!(last_recorded_tick(&p).expect("read"), Some(10));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Rows reach the writer only in whole ticks: when a second has
    /// passed, when enough wait, or when asked.
    #[test]
    fn rows_reach_the_file_in_whole_lines_by_time_or_size() {
        let mut out = Vec::new();
        {
            let mut w = WholeLines::new(&mut out);
            w.row(1).extend_from_slice(b"a,1\n");
            w.line_end();
            assert_eq!(w.out.len(), 0, "a fresh line waits");
            w.last_write -= FLUSH_EVERY;
            w.row(2).extend_from_slice(b"b,2\n");
            w.line_end();
            assert_eq!(&w.out[..], b"a,1\nb,2\n", "a second later: written");
            w.row(3).extend(std::iter::repeat_n(b'x', FLUSH_BYTES));
            w.buf.push(b'\n');
            w.line_end();
            assert_eq!(w.out.len(), 8 + FLUSH_BYTES + 1, "a full buffer: written");
            w.row(4).extend_from_slice(b"c,3\n");
            w.write_out();
            assert_eq!(w.rows_out(), 4);
            assert!(w.open());
        }
        assert!(out.ends_with(b"\nc,3\n"));
    }

    /// A disk that takes `room` bytes, then fails (partway through a write).
    struct FullDisk {
        data: Vec<u8>,
        room: usize,
    }

    impl Write for FullDisk {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            let n = b.len().min(self.room - self.data.len());
            if n == 0 {
                return Err(std::io::Error::from_raw_os_error(28));
            }
            self.data.extend_from_slice(&b[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl CutBack for FullDisk {
        fn cut_back(&mut self, len: u64) -> std::io::Result<()> {
            self.data.cut_back(len)
        }
    }

    /// A write that fails stops the file at its last whole line, says from
    /// which tick the rows are missing, and writes nothing after it.
    #[test]
    fn a_full_disk_stops_the_file_at_its_last_whole_line() {
        let mut disk = FullDisk {
            data: Vec::new(),
            room: 20,
        };
        let mut w = WholeLines::new(&mut disk);
        w.header("tick,x").expect("the header fits");
        w.row(0).extend_from_slice(b"0,1.5\n");
        w.write_out();
        assert!(w.open());
        // 13 of its 20 bytes are taken; the rows of ticks 10 and 20 (14
        // bytes) do not fit.
        w.row(10).extend_from_slice(b"10,2.5\n");
        w.row(20).extend_from_slice(b"20,3.5\n");
        w.write_out();
        assert!(!w.open());
        let stopped = w.stopped().cloned().expect("stopped");
        assert_eq!(stopped.from_tick, 10);
        assert!(stopped.error.contains("No space left"), "{stopped:?}");
        assert_eq!(stopped.cut_back_error, None);
        w.row(30).extend_from_slice(b"30,4.5\n");
        w.write_out();
        assert_eq!(w.rows_out(), 1, "only the row of tick 0 is in the file");
        assert_eq!(disk.data, b"tick,x\n0,1.5\n", "cut back to whole lines");
    }
}
