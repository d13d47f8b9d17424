//! Live requests (`orchestrator kill|restart|stall|delay|drop|partition|status`),
//! answered from the supervisor with what it knows of the run.

use ipc_types::PlantCommand;
use scenario::{FaultKind, Mode, Scenario};
use serde_json::{json, Value};

use super::children::ChildProc;
use super::collect::Collected;
use crate::live::{self, Request};

/// The newest live process of follower `i` (slot index), if any.
pub(super) fn current_proc(
    procs: &[ChildProc],
    slot_agent: &[Option<usize>],
    i: usize,
) -> Option<usize> {
    (0..procs.len())
        .rev()
        .find(|&s| slot_agent[s] == Some(i) && procs[s].reaped.is_none())
}

/// One live request (followers 1-based), answered from the supervisor.
pub(super) fn live_request(
    req: Request,
    sc: &Scenario,
    mode: Mode,
    procs: &mut [ChildProc],
    slot_agent: &[Option<usize>],
    col: &Collected,
) -> Value {
    if !col.ready && req != Request::Status {
        return live::error_reply("the run has not started its first tick yet");
    }
    if col.done.is_some() || procs[0].reaped.is_some() {
        return live::error_reply("the run is ending");
    }
    let mut run = LiveRun {
        sc,
        mode,
        procs,
        slot_agent,
        col,
    };
    run.answer(req).unwrap_or_else(|e| e)
}

/// What a live request acts on. Handlers return `Err` with the error reply.
struct LiveRun<'a> {
    sc: &'a Scenario,
    mode: Mode,
    procs: &'a mut [ChildProc],
    slot_agent: &'a [Option<usize>],
    col: &'a Collected,
}

impl LiveRun<'_> {
    fn answer(&mut self, req: Request) -> Result<Value, Value> {
        match req {
            Request::Status => Ok(status_reply(
                self.sc,
                self.mode,
                self.procs,
                self.slot_agent,
                self.col,
            )),
            Request::Kill { agent } => self.kill(agent),
            Request::Restart { agent } => self.restart(agent),
            Request::Stall { agent, duration } => self.stall(agent, &duration),
            Request::Delay {
                from,
                to,
                delay,
                for_,
            } => self.delay(from, to, &delay, for_.as_deref()),
            Request::Drop {
                from,
                to,
                probability,
                seed,
                for_,
            } => self.drop_estimates(from, to, probability, seed, for_.as_deref()),
            Request::Partition { from, to, for_ } => self.partition(from, to, for_.as_deref()),
        }
    }

    /// Follower `a` (1-based) as a 0-based index.
    fn agent_ix(&self, a: usize) -> Result<usize, Value> {
        let n = self.sc.n_followers();
        if a >= 1 && a <= n {
            Ok(a - 1)
        } else {
            Err(live::error_reply(&format!(
                "no follower {a}: followers are 1..={n}"
            )))
        }
    }

    /// A duration as the user wrote it, in ticks of the scenario.
    fn ticks(&self, s: &str) -> Result<u64, Value> {
        live::parse_span(s)
            .map(|sp| live::span_ticks(sp, self.sc.dt))
            .map_err(|e| live::error_reply(&format!("{e:#}")))
    }

    /// An optional `--for` duration in ticks.
    fn duration(&self, for_: Option<&str>) -> Result<Option<u64>, Value> {
        for_.map(|s| self.ticks(s)).transpose()
    }

    /// The directed links `from → to` (0-based); `to = None`: every link of `from`.
    fn links_of(&self, from: usize, to: Option<usize>) -> Result<Vec<(usize, usize)>, Value> {
        let f = self.agent_ix(from)?;
        let nb = self.sc.graph.neighbours(f);
        match to {
            None if nb.is_empty() => {
                Err(live::error_reply(&format!("follower {from} has no links")))
            }
            None => Ok(nb.into_iter().map(|j| (f, j)).collect()),
            Some(t) => {
                let t = self.agent_ix(t)?;
                if nb.contains(&t) {
                    Ok(vec![(f, t)])
                } else {
                    Err(live::error_reply(&format!(
                        "{from} → {} is not a link of the graph",
                        t + 1
                    )))
                }
            }
        }
    }

    /// Send `cmd` to the plant; `what` is the reply's message.
    fn send_plant(&mut self, cmd: PlantCommand, what: String) -> Value {
        let line = ipc_types::events::to_line(&cmd);
        if self.procs[0].send_line(&line) {
            live::ok_reply(&what)
        } else {
            live::error_reply("the plant does not take commands (it is ending)")
        }
    }

    /// A fault for the plant to apply from its next tick.
    fn send_fault(&mut self, kind: FaultKind, duration_ticks: Option<u64>, what: String) -> Value {
        self.send_plant(
            PlantCommand::Fault {
                kind,
                duration_ticks,
            },
            what,
        )
    }

    fn kill(&mut self, agent: usize) -> Result<Value, Value> {
        let i = self.agent_ix(agent)?;
        let Some(slot) = current_proc(self.procs, self.slot_agent, i) else {
            return Err(live::error_reply(&format!(
                "follower {agent} has no running process"
            )));
        };
        let pid = self.procs[slot].pid;
        self.procs[slot].signal(libc::SIGKILL);
        let mut v = live::ok_reply(&format!("follower {agent}: SIGKILL sent to pid {pid}"));
        v["pid"] = json!(pid);
        Ok(v)
    }

    fn restart(&mut self, agent: usize) -> Result<Value, Value> {
        let i = self.agent_ix(agent)?;
        if let Some(slot) = current_proc(self.procs, self.slot_agent, i) {
            return Err(live::error_reply(&format!(
                "follower {agent} is running (pid {}); kill it first",
                self.procs[slot].pid
            )));
        }
        Ok(self.send_plant(
            PlantCommand::Restart { agent: i },
            format!("restart of follower {agent} requested"),
        ))
    }

    fn stall(&mut self, agent: usize, duration: &str) -> Result<Value, Value> {
        let i = self.agent_ix(agent)?;
        let d = self.ticks(duration)?;
        if d == 0 {
            return Err(live::error_reply("a stall needs a duration > 0"));
        }
        Ok(self.send_fault(
            FaultKind::Stall { agent: i },
            Some(d),
            format!("stall of follower {agent} for {d} ticks from the plant's next tick"),
        ))
    }

    fn delay(
        &mut self,
        from: usize,
        to: Option<usize>,
        delay: &str,
        for_: Option<&str>,
    ) -> Result<Value, Value> {
        let links = self.links_of(from, to)?;
        let dl = self.ticks(delay)?;
        let dur = self.duration(for_)?;
        let what = format!(
            "delay of {dl} ticks on {} from the plant's next tick{}",
            describe(&links),
            dur.map(|d| format!(" for {d} ticks")).unwrap_or_default()
        );
        let kind = FaultKind::Delay {
            links,
            ticks: dl.min(u64::from(u32::MAX)) as u32,
        };
        Ok(self.send_fault(kind, dur, what))
    }

    fn drop_estimates(
        &mut self,
        from: usize,
        to: Option<usize>,
        probability: f64,
        seed: u64,
        for_: Option<&str>,
    ) -> Result<Value, Value> {
        if !(0.0..=1.0).contains(&probability) {
            return Err(live::error_reply("probability must be in [0, 1]"));
        }
        let links = self.links_of(from, to)?;
        let dur = self.duration(for_)?;
        let what = format!("drop p = {probability} on {}", describe(&links));
        let kind = FaultKind::Drop {
            links,
            probability,
            seed,
        };
        Ok(self.send_fault(kind, dur, what))
    }

    fn partition(
        &mut self,
        from: usize,
        to: Option<usize>,
        for_: Option<&str>,
    ) -> Result<Value, Value> {
        let links = self.links_of(from, to)?;
        let dur = self.duration(for_)?;
        let what = format!("partition of {}", describe(&links));
        Ok(self.send_fault(FaultKind::Partition { links }, dur, what))
    }
}

fn describe(links: &[(usize, usize)]) -> String {
    links
        .iter()
        .map(|(a, b)| format!("{}→{}", a + 1, b + 1))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `orchestrator status RUN`: the plant's latest state, each agent's process,
/// each link's staleness as its receiver last reported it.
fn status_reply(
    sc: &Scenario,
    mode: Mode,
    procs: &[ChildProc],
    slot_agent: &[Option<usize>],
    col: &Collected,
) -> Value {
    let ps = col.plant_status.as_ref();
    let agents: Vec<Value> = (0..sc.n_followers())
        .map(|i| agent_status(i, procs, slot_agent, col))
        .collect();
    json!({
        "ok": true,
        "scenario": sc.name,
        "mode": match mode { Mode::Lockstep => "lockstep", Mode::Realtime => "realtime" },
        "tick": ps.map(|p| p.tick).unwrap_or(col.tick),
        "t": ps.map(|p| p.t).unwrap_or(col.tick as f64 * sc.dt),
        "total": sc.ticks(),
        "plant_pid": procs[0].pid,
        "agents": agents,
        "links": link_statuses(sc, col),
        "missed_ticks": ps.map(|p| p.missed_ticks).unwrap_or(0),
        "rejected_commands": ps.map(|p| p.rejected_commands).unwrap_or(0),
    })
}

/// Follower `i`'s entry of `status`: its newest process (the live one, else
/// the last that ran) and its state as the plant last reported it.
fn agent_status(
    i: usize,
    procs: &[ChildProc],
    slot_agent: &[Option<usize>],
    col: &Collected,
) -> Value {
    let slot = current_proc(procs, slot_agent, i)
        .or_else(|| (0..procs.len()).rev().find(|&s| slot_agent[s] == Some(i)));
    let (pid, process) = match slot {
        Some(s) => (
            procs[s].pid,
            match procs[s].reaped {
                None if runtime::child::proc_state(procs[s].pid) == Some('T') => {
                    "stopped".to_string()
                }
                None => "alive".to_string(),
                Some(r) => format!("gone ({})", r.exit),
            },
        ),
        None => (0, "none".into()),
    };
    let live = col.plant_status.as_ref().and_then(|p| p.agents.get(i));
    json!({
        "agent": i + 1,
        "pid": pid,
        "process": process,
        "state": live.map(|l| l.state.clone()).unwrap_or_else(|| "starting".into()),
        "command_age_ticks": live.and_then(|l| l.command_age_ticks),
        "missed": live.map(|l| l.missed).unwrap_or(0),
    })
}

/// The links' entries of `status`: each receiver's last report, or the
/// graph's links into a follower that has not reported yet.
fn link_statuses(sc: &Scenario, col: &Collected) -> Vec<Value> {
    let mut links: Vec<Value> = Vec::new();
    for (to, entry) in col.link_ages.iter().enumerate() {
        if let Some((tick, ages)) = entry {
            for a in ages {
                links.push(json!({
                    "from": a.from + 1,
                    "to": to + 1,
                    "age_ticks": a.age_ticks,
                    "silent": a.silent,
                    "reported_tick": tick,
                }));
            }
        } else {
            for j in sc.graph.neighbours(to) {
                links.push(json!({
                    "from": j + 1, "to": to + 1, "age_ticks": null,
                    "silent": null, "reported_tick": null,
                }));
            }
        }
    }
    links
}
