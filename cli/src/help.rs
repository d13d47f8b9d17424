//! Long help texts of `orchestrator` (examples, exit status) and the value
//! parsers of its arguments, kept out of `main.rs`.

use orchestrator::live;

/// The exit status of every command, as `main` returns it.
pub const EXIT_STATUS: &str = "\
Exit status:
  0    completed (agents killed or crashed during a run are faults, reported in summary.json)
  1    error (bad scenario, I/O, a live request refused, bench: trajectories differ)
  2    usage error (unknown flag, bad value, an --out directory that is not empty,
       belonging to another run, or a symbolic link)
  3    the plant process failed
  4    the simulation diverged (a non-finite state; summary.json `diverged`)
  130  interrupted (Ctrl-C / SIGTERM / SIGHUP; partial results are written)";

/// After the top-level help.
pub const TOP: &str = "\
Examples:
  orchestrator up scenarios/paper.toml                      the paper's Section 5 run
  orchestrator up scenarios/paper.toml --in-process --duration 30s
  orchestrator up scenarios/paper.toml --set safety.enabled=false
  orchestrator check scenarios/paper.toml --print           the resolved scenario, defaults filled in
  orchestrator stall runs/paper-<timestamp> 2 200ms         live fault into a running run
  orchestrator bench --agents 1,4,16 --modes lockstep
  orchestrator completions bash > ~/.local/share/bash-completion/completions/orchestrator

Followers are numbered 1..N everywhere, as in the paper: in commands, messages
and in --set (followers[2] is follower 2, the second [[followers]] table).
Durations take units: 30s, 1m30s, 500ms (live commands also 30ticks).

";

/// After `up --help`.
pub const UP: &str = "\
Examples:
  orchestrator up scenarios/paper.toml
  orchestrator up scenarios/paper.toml --in-process --duration 30s --no-figures
  orchestrator up scenarios/paper.toml --mode realtime --duration 30s --pin one
  orchestrator up scenarios/paper.toml --set followers[2].mass=1.2 --out runs/heavy2

";

/// After `check --help`.
pub const CHECK: &str = "\
Examples:
  orchestrator check scenarios/paper.toml
  orchestrator check scenarios/paper.toml --set safety.enabled=false --print

";

/// After `bench --help`.
pub const BENCH: &str = "\
Examples:
  orchestrator bench --repeat 3 --out runs/bench
  orchestrator bench --agents 1,4 --ticks 2000 --modes lockstep --transports iceoryx2,uds
  orchestrator bench --agents 4 --transports iceoryx2,zenoh,uds
  orchestrator bench --scenario scenarios/paper.toml --repeat 5 --duration 60s

";

/// After the help of the live commands.
pub const LIVE: &str = "\
Examples (RUN is the run directory of a running multi-process run):
  orchestrator status runs/paper-<timestamp>
  orchestrator kill RUN 3
  orchestrator stall RUN 2 200ms
  orchestrator delay RUN 1 3 30ms --for 10s
  orchestrator drop RUN 2 all 0.5 --seed 7
  orchestrator partition RUN 1 3 --for 2s

";

/// After `completions --help`.
pub const COMPLETIONS: &str = "\
Examples:
  orchestrator completions bash > ~/.local/share/bash-completion/completions/orchestrator
  orchestrator completions zsh > ~/.zfunc/_orchestrator
  orchestrator completions fish > ~/.config/fish/completions/orchestrator.fish

";

/// A live-control span: `200ms`, `2s`, `1m30s`, `30ticks` (checked here so
/// a bad one is a usage error; sent as written).
pub fn span(text: &str) -> Result<String, String> {
    live::parse_span(text)
        .map(|_| text.trim().to_string())
        .map_err(|e| format!("{e:#}"))
}

/// The receiving end of a link: a follower number or `all`.
#[derive(Debug, Clone, Copy)]
pub struct LinkTo(pub Option<usize>);

pub fn link_to(text: &str) -> Result<LinkTo, String> {
    let t = text.trim();
    if t.eq_ignore_ascii_case("all") {
        return Ok(LinkTo(None));
    }
    match t.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(LinkTo(Some(n))),
        _ => Err(format!("{t:?} is not a follower number (1..N) or `all`")),
    }
}

/// A follower number, 1..N.
pub fn follower(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "{text:?} is not a follower number (followers are 1..N)"
        )),
    }
}

/// A swarm size of `bench`, 1 to [`scenario::MAX_FOLLOWERS`].
pub fn swarm_size(text: &str) -> Result<usize, String> {
    let max = scenario::MAX_FOLLOWERS;
    match text.trim().parse::<usize>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!("{text:?} is not a swarm size from 1 to {max}")),
    }
}

/// `bench --repeat`, 1..=99.
pub fn repeat(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if (1..=99).contains(&n) => Ok(n),
        _ => Err(format!("{text:?} is not a count from 1 to 99")),
    }
}

/// A probability in [0, 1].
pub fn probability(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("{text:?} is not a probability from 0 to 1")),
    }
}

/// `--duration`: seconds as a plain number, or a duration with a unit
/// (`humantime`: `30s`, `1m30s`, `500ms`); positive and finite.
pub fn seconds(text: &str) -> Result<f64, String> {
    let t = text.trim();
    let s = match t.parse::<f64>() {
        Ok(x) => x,
        Err(_) => humantime::parse_duration(t)
            .map_err(|e| {
                format!("{e} (give seconds, e.g. 30, or a duration, e.g. 30s, 1m30s, 500ms)")
            })?
            .as_secs_f64(),
    };
    if s.is_finite() && s > 0.0 {
        Ok(s)
    } else {
        Err(format!("must be a positive duration, got {text:?}"))
    }
}

/// Print a failed command's error: a scenario error drawn like rustc's
/// (source line, caret, help; coloured on a terminal unless `NO_COLOR`),
/// anything else as `error: ...` with its causes.
/// The exit status of an error: 2 for an `--out` the run cannot have (a
/// bad value of the flag), else 1.
pub fn error_status(e: &anyhow::Error) -> u8 {
    match e.downcast_ref::<orchestrator::rundir::RunDirError>() {
        Some(orchestrator::rundir::RunDirError::Io(..)) | None => 1,
        Some(_) => 2,
    }
}

/// Did the command fail because its output went into a pipe whose reader
/// is gone (`orchestrator hz RUN world | head -3`)? That ends it quietly,
/// as it ends any Unix filter.
pub fn closed_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

pub fn print_error(e: &anyhow::Error) {
    use std::io::IsTerminal;
    match e.downcast_ref::<scenario::ScenarioError>() {
        Some(se) => {
            let styled = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
            eprint!("{}", se.render(styled));
        }
        None => eprintln!("error: {e:#}"),
    }
}
