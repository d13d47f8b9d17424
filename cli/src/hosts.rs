//! Runs over several hosts: `up --deploy FILE --listen ENDPOINT` and
//! `join` (the daemon of another host; `bridge::join`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;
use ipc_types::BridgeLaunch;
use scenario::Scenario;

/// The Zenoh endpoint `up --deploy` listens on when `--listen` is not given.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The deployment of `up --deploy FILE`, validated against the scenario.
pub fn deployment(
    file: Option<PathBuf>,
    listen: Option<String>,
    s: &Scenario,
) -> Result<Option<BridgeLaunch>> {
    let Some(file) = file else {
        if listen.is_some() {
            bail!("--listen needs --deploy FILE (which followers run on which host)");
        }
        return Ok(None);
    };
    let deployment = scenario::load_deployment(&file, s.n_followers())?;
    // A restart starts a local process: not yet for another host's follower.
    for (n, f) in s.faults.iter().enumerate() {
        if let (scenario::FaultKind::Kill { agent }, Some(_)) = (&f.kind, f.end_tick) {
            if !deployment.on_plant_host(*agent) {
                bail!(
                    "faults[{}]: a kill with a duration (a restart) of follower {}, which {} puts \
                     on host `{}`: restarts on other hosts are not supported yet",
                    n + 1,
                    agent + 1,
                    file.display(),
                    deployment.host_of(*agent)
                );
            }
        }
    }
    Ok(Some(BridgeLaunch {
        deployment,
        listen: listen.unwrap_or_else(|| DEFAULT_LISTEN.to_string()),
    }))
}

// The arguments of `join`.
#[derive(Args)]
pub struct JoinArgs {
    /// The scenario file (TOML): the same file, and the same --set, as the
    /// run's (compared by a digest of the resolved scenario).
    scenario: PathBuf,
    /// The plant host's endpoint (`up --listen`), e.g. tcp/10.0.0.1:7447.
    #[arg(long, value_name = "tcp/HOST:PORT")]
    connect: String,
    /// This host's id in the run's deployment file.
    #[arg(long, value_name = "ID")]
    host: String,
    /// Override one value of the scenario file, as for `up` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<scenario::Override>,
    /// Override the duration, as for `up`.
    #[arg(long, value_parser = crate::help::seconds)]
    duration: Option<f64>,
    /// Where the agents' logs go (default runs/join-<host>-<UTC timestamp>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// How long to keep trying to reach the run (seconds or with a unit).
    #[arg(long, value_parser = crate::help::seconds, default_value = "30")]
    wait: f64,
}

/// `join`: run this host's followers of the run at `--connect`.
pub fn join(a: JoinArgs, stop: &std::sync::atomic::AtomicBool) -> Result<ExitCode> {
    scenario::check_host_id(&a.host).map_err(|e| anyhow::anyhow!("--host: {e}"))?;
    let s = crate::load_scenario(&a.scenario, &a.set, a.duration)?;
    let out = match a.out {
        Some(d) => d,
        None => orchestrator::rundir::claim(None, &format!("join-{}", a.host))?,
    };
    let opts = bridge::join::JoinOptions {
        connect: a.connect,
        host: a.host,
        out_dir: out.clone(),
        bin_dir: None,
        wait: std::time::Duration::from_secs_f64(a.wait),
    };
    let o = bridge::join::run(&s, &opts, stop).context("joining the run")?;
    for (i, exit) in &o.agents {
        println!("follower {}: agent {exit}", i + 1);
    }
    if !o.leftovers.is_empty() {
        eprintln!("warning: files left: {:?}", o.leftovers);
    }
    println!("run {} done; logs in {}", o.run_id, out.display());
    Ok(if o.run_lost {
        eprintln!("the run's host went away before its end");
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}
