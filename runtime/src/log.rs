//! The process logs of the plant and the agents (`<run dir>/logs/*.log`,
//! the child's stderr), through `tracing`.
//!
//! Every line carries the wall-clock time (UTC), the level, the process (its
//! role and pid) and the tick the process was in, then the message and its
//! fields:
//!
//! ```text
//! 2026-12-18T15:20:01.123Z WARN  [agent-2 4242] tick 1804: estimate/3 receive: ...
//! 2026-12-18T15:20:00.004Z INFO  [plant 4240] setup: run.mcap not written: ...
//! ```
//!
//! `setup` stands for the time before the first tick. The level is chosen
//! with `SAFESWARM_LOG` (`error`, `warn`, `info`, `debug`, `trace`; `info`
//! if unset or unreadable). The tick is one relaxed atomic store per tick
//! ([`set_tick`]); nothing is formatted unless a line is written, and the tick
//! loops write none on their normal path.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::LevelFilter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// The environment variable that sets the level.
pub const LEVEL_VAR: &str = "SAFESWARM_LOG";

/// No tick yet.
const SETUP: u64 = u64::MAX;

static TICK: AtomicU64 = AtomicU64::new(SETUP);
static ROLE: OnceLock<String> = OnceLock::new();

/// Install the process's logger on stderr. Called once by
/// [`crate::child::start`]; a second call changes nothing.
pub fn init() {
    let level = std::env::var(LEVEL_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<LevelFilter>().ok())
        .unwrap_or(LevelFilter::INFO);
    let _ = tracing_subscriber::fmt()
        .with_max_level(level)
        .with_writer(|| LossyStderr)
        .with_ansi(false)
        .event_format(Line)
        .try_init();
}

/// stderr that never fails: a line that cannot be written (the run
/// directory's disk is full) is lost, not the process. On a failed write
/// `tracing` complains with `eprintln!`, which panics when stderr fails
/// too: every agent died at its first log line on a full disk.
struct LossyStderr;

impl std::io::Write for LossyStderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let _ = std::io::stderr().write_all(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        let _ = std::io::stderr().flush();
        Ok(())
    }
}

/// Name this process in its log lines (`plant`, `agent-2`); the first name
/// given stays.
pub fn set_role(role: impl Into<String>) {
    let _ = ROLE.set(role.into());
}

/// The tick this process is working on, shown in every later line.
#[inline]
pub fn set_tick(tick: u64) {
    TICK.store(tick, Ordering::Relaxed);
}

/// One log line: time, level, `[role pid]`, tick, message and fields.
struct Line;

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let now = humantime::format_rfc3339_millis(std::time::SystemTime::now());
        let role = ROLE.get().map_or("child", String::as_str);
        write!(
            w,
            "{now} {:<5} [{role} {}] ",
            level_name(*event.metadata().level()),
            std::process::id()
        )?;
        match TICK.load(Ordering::Relaxed) {
            SETUP => write!(w, "setup: ")?,
            k => write!(w, "tick {k}: ")?,
        }
        ctx.format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

fn level_name(l: Level) -> &'static str {
    match l {
        Level::ERROR => "ERROR",
        Level::WARN => "WARN",
        Level::INFO => "INFO",
        Level::DEBUG => "DEBUG",
        Level::TRACE => "TRACE",
    }
}

#[cfg(test)]
mod tests {
    use std::io::Write;
    use std::sync::{Arc, Mutex};

    use super::*;

    /// A writer into a shared buffer, for reading back what was logged.
    #[derive(Clone, Default)]
    struct Buffer(Arc<Mutex<Vec<u8>>>);

    impl Write for Buffer {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_line_has_time_level_process_tick_and_fields() {
        let buf = Buffer::default();
        let out = buf.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_max_level(LevelFilter::INFO)
            .with_writer(move || out.clone())
            .with_ansi(false)
            .event_format(Line)
            .finish();
        set_role("agent-2");
        tracing::subscriber::with_default(subscriber, || {
            TICK.store(SETUP, Ordering::Relaxed);
            tracing::info!("connected");
            set_tick(1804);
            tracing::warn!(link = 3, "estimate missing");
            tracing::debug!("not shown at info");
        });
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{text}");
        let pid = std::process::id();
        // 2026-12-18T15:20:01.123Z: a UTC time with milliseconds first.
        let (time, rest) = lines[0].split_once(' ').unwrap();
        assert!(humantime::parse_rfc3339(time).is_ok(), "{time}");
        assert_eq!(time.len(), 24, "{time}");
        assert_eq!(rest, format!("INFO  [agent-2 {pid}] setup: connected"));
        let rest = lines[1].split_once(' ').unwrap().1;
        assert_eq!(
            rest,
            format!("WARN  [agent-2 {pid}] tick 1804: estimate missing link=3")
        );
    }
}
