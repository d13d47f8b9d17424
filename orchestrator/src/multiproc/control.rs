//! Live requests (`orchestrator kill|restart|stall|delay|drop|partition|status`),
//! answered from the supervisor with what it knows of the run.

use ipc_types::{PlantCommand, PlantRequest};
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

/// The answer to a live request: given now, or once the plant has answered
/// its request `id` (`what`: what was asked, for the reply).
#[derive(Debug)]
pub(super) enum Reply {
    Now(Value),
    Plant { id: u64, what: String },
}

/// What a live request acts on.
pub(super) struct LiveRun<'a> {
    pub sc: &'a Scenario,
    pub mode: Mode,
    pub procs: &'a mut [ChildProc],
    pub slot_agent: &'a [Option<usize>],
    /// A run over several hosts: which follower runs where.
    pub hosts: Option<&'a ipc_types::BridgeLaunch>,
    pub col: &'a Collected,
    /// The id of the next request to the plant.
    pub next_id: &'a mut u64,
}

/// The reply once the plant answered `what` (request `id`) with
/// `accepted` and its `message`.
pub(super) fn plant_reply(what: &str, accepted: bool, message: &str) -> Value {
    if accepted {
        live::ok_reply(&format!("{what}: {message}"))
    } else {
        live::error_reply(&format!("{what}: refused by the plant: {message}"))
    }
}

impl LiveRun<'_> {
    /// One live request (followers 1-based).
    pub(super) fn request(&mut self, req: Request) -> Reply {
        if !self.col.ready && req != Request::Status {
            return Reply::Now(live::error_reply(
                "the run has not started its first tick yet",
            ));
        }
        if self.col.done.is_some() || self.procs[0].reaped.is_some() {
            return Reply::Now(live::error_reply("the run is ending"));
        }
        self.answer(req).unwrap_or_else(Reply::Now)
    }

    /// Handlers return `Err` with the error reply.
    fn answer(&mut self, req: Request) -> Result<Reply, Value> {
        match req {
            Request::Status => Ok(Reply::Now(status_reply(
                self.sc,
                self.mode,
                self.procs,
                self.slot_agent,
                self.col,
            ))),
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

    /// A duration as the user wrote it, in ticks of the scenario (at most
    /// [`live::MAX_SPAN_TICKS`]).
    fn ticks(&self, s: &str) -> Result<u64, Value> {
        live::parse_span(s)
            .and_then(|sp| live::span_ticks(sp, self.sc.dt))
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

    /// Send `command` to the plant; the reply waits for its answer (`what`
    /// is what was asked).
    fn send_plant(&mut self, command: PlantCommand, what: String) -> Result<Reply, Value> {
        let id = *self.next_id;
        *self.next_id += 1;
        let line = ipc_types::events::to_line(&PlantRequest { id, command });
        if self.procs[0].send_line(&line) {
            Ok(Reply::Plant { id, what })
        } else {
            Err(live::error_reply(
                "the plant does not take requests (it is ending)",
            ))
        }
    }

    /// A fault for the plant to apply from its next tick.
    fn send_fault(
        &mut self,
        kind: FaultKind,
        duration_ticks: Option<u64>,
        what: String,
    ) -> Result<Reply, Value> {
        self.send_plant(
            PlantCommand::Fault {
                kind,
                duration_ticks,
            },
            what,
        )
    }

    fn kill(&mut self, agent: usize) -> Result<Reply, Value> {
        let i = self.agent_ix(agent)?;
        // On another host: the plant has that host's daemon kill it.
        if let Some(h) = self.hosts.filter(|h| !h.deployment.on_plant_host(i)) {
            let host = h.deployment.host_of(i).to_string();
            return self.send_fault(
                FaultKind::Kill { agent: i },
                None,
                format!("kill of follower {agent} (on host `{host}`)"),
            );
        }
        let Some(slot) = current_proc(self.procs, self.slot_agent, i) else {
            return Err(live::error_reply(&format!(
                "follower {agent} has no running process"
            )));
        };
        let pid = self.procs[slot].pid;
        // The onset the plant measures the loss from (its answer is not
        // waited for: the kill is this process's own doing).
        let at_ns = runtime::wait::monotonic_ns();
        let _ = self.send_plant(
            PlantCommand::Killed {
                agent: i,
                pid,
                at_ns,
            },
            String::new(),
        );
        self.procs[slot].signal(libc::SIGKILL);
        let mut v = live::ok_reply(&format!("follower {agent}: SIGKILL sent to pid {pid}"));
        v["pid"] = json!(pid);
        Ok(Reply::Now(v))
    }

    fn restart(&mut self, agent: usize) -> Result<Reply, Value> {
        let i = self.agent_ix(agent)?;
        if let Some(slot) = current_proc(self.procs, self.slot_agent, i) {
            return Err(live::error_reply(&format!(
                "follower {agent} is running (pid {}); kill it first",
                self.procs[slot].pid
            )));
        }
        self.send_plant(
            PlantCommand::Restart { agent: i },
            format!("restart of follower {agent}"),
        )
    }

    fn stall(&mut self, agent: usize, duration: &str) -> Result<Reply, Value> {
        let i = self.agent_ix(agent)?;
        let d = self.ticks(duration)?;
        if d == 0 {
            return Err(live::error_reply("a stall needs a duration > 0"));
        }
        self.send_fault(
            FaultKind::Stall { agent: i },
            Some(d),
            format!("stall of follower {agent} for {d} ticks"),
        )
    }

    fn delay(
        &mut self,
        from: usize,
        to: Option<usize>,
        delay: &str,
        for_: Option<&str>,
    ) -> Result<Reply, Value> {
        let links = self.links_of(from, to)?;
        let dl = self.ticks(delay)?;
        let dur = self.duration(for_)?;
        let ticks = u32::try_from(dl).map_err(|_| {
            live::error_reply(&format!(
                "a delay of {dl} ticks is too long: at most {} ticks",
                u32::MAX
            ))
        })?;
        let what = format!(
            "delay of {dl} ticks on {}{}",
            describe(&links),
            dur.map(|d| format!(" for {d} ticks")).unwrap_or_default()
        );
        let kind = FaultKind::Delay { links, ticks };
        self.send_fault(kind, dur, what)
    }

    fn drop_estimates(
        &mut self,
        from: usize,
        to: Option<usize>,
        probability: f64,
        seed: u64,
        for_: Option<&str>,
    ) -> Result<Reply, Value> {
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
        self.send_fault(kind, dur, what)
    }

    fn partition(
        &mut self,
        from: usize,
        to: Option<usize>,
        for_: Option<&str>,
    ) -> Result<Reply, Value> {
        let links = self.links_of(from, to)?;
        let dur = self.duration(for_)?;
        let what = format!("partition of {}", describe(&links));
        self.send_fault(FaultKind::Partition { links }, dur, what)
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
