//! The tick loops: lockstep and realtime, and what they share per tick.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use anyhow::Result;
use dynamics::Plant;
use ipc_types::{command_flags, AgentLive, CommandMsg, PlantStatus, RemoteSignal, WorldMsg};
use state::{World, V3};
use swarm::failsafe::{Applied, Delivered};

use super::ports::{drain_commands, publish};
use super::sink::RecordSink;
use super::{AgentState, Event, Rt, TickTrack};
use crate::child::{self, EventWriter, StopCause};
use crate::wait::{self, Backoff, WaitPolicy};

/// Decide tick `k` from what the agents delivered: a live agent's command
/// counts only if it is of tick `k`. An agent under a scripted
/// `out_of_order` corruption (lockstep) sent one message for this tick with
/// a wrong stamp: its diagnostics are recorded, its command is not used (as
/// in the reference).
fn decide(applied: &mut Applied, k: u64, world: &World, agents: &mut [AgentState]) {
    for (i, a) in agents.iter_mut().enumerate() {
        let fresh = match (a.dead || a.stalled || a.ooo, a.latest) {
            (false, Some(c)) if c.tick == k => Some(c),
            _ => None,
        };
        let msg = if a.ooo { a.tick_msg.take() } else { fresh };
        let got = Delivered {
            command: fresh.map(|c| V3::from(c.u)),
            report: if a.dead || a.stalled {
                None
            } else {
                msg.as_ref().map(CommandMsg::report)
            },
            stale: fresh.is_some_and(|c| c.flags & command_flags::STALE != 0),
            dead: a.dead,
        };
        applied.decide(i, k, world, got);
    }
}

fn new_track(tick: u64, published_ns: u64, agents: &[AgentState]) -> TickTrack {
    let got: Vec<bool> = agents.iter().map(|a| !a.expected()).collect();
    let remaining = got.iter().filter(|g| !**g).count();
    TickTrack {
        tick,
        published_ns,
        got,
        remaining,
    }
}

/// Every 1/200 of the run: a progress report (dropped if the pipe is full).
fn progress(k: u64, total: u64, events: &mut EventWriter) {
    let stride = (total / 200).max(1);
    if k.is_multiple_of(stride) {
        events.offer(&Event::Progress { tick: k, total });
    }
}

/// How often the plant sends the fault reports so far
/// ([`Event::Faults`]: what the orchestrator reports if the plant dies).
const FAULTS_EVERY: Duration = Duration::from_secs(1);

impl Rt<'_> {
    /// The end of tick `k` in both modes: decide every UAV's input, record
    /// the tick, observe the faults, integrate to tick k+1. A stop request
    /// (SIGTERM, also the orchestrator's death) is looked at between
    /// followers of the integration, which can be long work: `Some` if it
    /// came, and the integration was abandoned.
    fn close_tick(
        &mut self,
        k: u64,
        world: &World,
        applied: &mut Applied,
        plant: &mut Plant,
        recorder: &mut RecordSink,
    ) -> Result<Option<StopCause>> {
        decide(applied, k, world, &mut self.agents);
        recorder.record(world, plant, applied)?;
        self.end_tick(k, world, applied);
        if plant.step_while(&applied.inputs, || child::stop_requested().is_none()) {
            Ok(None)
        } else {
            Ok(child::stop_requested())
        }
    }

    /// After tick `k` is decided: fault reports, and every 64 ticks a look
    /// at the clock for the periodic reports.
    fn end_tick(&mut self, k: u64, world: &World, applied: &Applied) {
        self.faults.log.observe(world, &applied.status);
        self.faults.detections(k);
        if k.is_multiple_of(64) {
            self.events.pump();
            if self.last_status.elapsed() >= Duration::from_millis(100) {
                self.last_status = Instant::now();
                super::ports::drain_unheard(self.ports, &self.agents, &mut self.stats, k);
                self.send_status(k, world, applied);
            }
        }
    }

    /// The periodic status (`orchestrator status`) and, about once a
    /// second while there are any, the fault reports so far. Both are
    /// dropped when the orchestrator is not reading.
    fn send_status(&mut self, k: u64, world: &World, applied: &Applied) {
        let agents = self
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| AgentLive {
                agent: i,
                pid: a.pid,
                state: if a.restarting.is_some() {
                    "restarting".into()
                } else if a.dead {
                    "dead".into()
                } else if a.stalled {
                    "stalled".into()
                } else {
                    applied.status[i].as_str().into()
                },
                command_age_ticks: a.latest.map(|c| k.saturating_sub(c.tick)),
                missed: self.stats.missed_per_agent[i],
            })
            .collect();
        self.events.offer(&Event::Status(PlantStatus {
            tick: k,
            t: world.t,
            total: self.cfg.scenario.ticks(),
            agents,
            missed_ticks: self.stats.missed_ticks,
            rejected_commands: applied.rejected(),
        }));
        let log = &self.faults.log;
        if !log.is_empty() && self.last_faults.elapsed() >= FAULTS_EVERY {
            self.last_faults = Instant::now();
            let reports = (0..log.len()).filter_map(|i| log.report(i)).cloned();
            self.events.offer(&Event::Faults {
                tick: k,
                reports: reports.collect(),
            });
        }
    }
}

/// Returns (ticks done, stop cause, rejected commands).
pub(super) fn lockstep(
    rt: &mut Rt<'_>,
    plant: &mut Plant,
    recorder: &mut RecordSink,
) -> Result<(u64, Option<StopCause>, u64)> {
    let sc = &rt.cfg.scenario;
    let n = rt.agents.len();
    let total = sc.ticks();
    let timeout = Duration::from_millis(u64::from(sc.runtime.agent_timeout_ticks))
        .max(Duration::from_secs(1));
    let mut world = plant.world();
    let mut msg = WorldMsg::default();
    let mut applied = Applied::new(sc);
    let mut tracks: VecDeque<TickTrack> = VecDeque::with_capacity(2);
    for k in 0..total {
        if let Err(c) = rt.live.check() {
            return Ok((k, Some(c), applied.rejected()));
        }
        tracks.clear();
        if let Some(c) = rt.begin_tick(k, &mut tracks)? {
            return Ok((k, Some(c), applied.rejected()));
        }
        plant.world_into(&mut world);
        if rt.diverged(&world, &mut applied, plant, recorder)? {
            return Ok((k, None, applied.rejected()));
        }
        let t_pub = publish(rt.ports, &world, &mut msg)?;
        // Agents that wait past their polling (a stalled peer, set-up) sleep on it.
        rt.ports.ring();
        rt.after_publish();
        tracks.push_back(new_track(k, t_pub, &rt.agents));
        let mut backoff = Backoff::new(WaitPolicy::LOCKSTEP);
        // Processes are checked at most every 10 ms (from the publish on).
        let mut last_proc_check_ns = t_pub;
        // No agent can have answered a world just published: yield first
        // (the back-off's clock starts at the first empty poll).
        wait::yield_now();
        let mine = wait::current_cpu_tag();
        let mut spin = wait::SpinBudget::default();
        loop {
            drain_commands(rt.ports, &mut rt.agents, &mut tracks, &mut rt.stats, true)?;
            if tracks[0].remaining == 0 {
                break;
            }
            // Only agents on other cores still computing: spin, don't yield
            // (`wait::others_only`), within the tick's budget.
            let others = wait::others_only(
                mine,
                rt.agents
                    .iter()
                    .zip(&tracks[0].got)
                    .filter(|(a, got)| a.expected() && !**got)
                    .map(|(a, _)| a.cpu),
            );
            if others && spin.spin() {
                continue;
            }
            if let Err(c) = rt.live.check() {
                return Ok((k, Some(c), applied.rejected()));
            }
            if backoff.elapsed() > Duration::from_millis(10)
                && wait::monotonic_ns().saturating_sub(last_proc_check_ns) > 10_000_000
            {
                last_proc_check_ns = wait::monotonic_ns();
                rt.take_lost(k, &mut tracks);
                for i in 0..n {
                    if tracks[0].got[i] {
                        continue;
                    }
                    let pid = rt.agents[i].pid;
                    if !child::pid_alive(pid) {
                        rt.declare_dead(i, k, "process gone".into(), true, &mut tracks);
                    } else if backoff.elapsed() > timeout {
                        // Fenced: it must not come back with stale state.
                        let fenced = if rt.signal_agent(i, RemoteSignal::Kill, false) {
                            "killed (fenced)"
                        } else {
                            "given up on"
                        };
                        let reason = format!("no command for {} ms; {fenced}", timeout.as_millis());
                        rt.declare_dead(i, k, reason, true, &mut tracks);
                    }
                }
                continue;
            }
            backoff.idle_sleep();
        }
        if let Some(c) = rt.close_tick(k, &world, &mut applied, plant, recorder)? {
            return Ok((k + 1, Some(c), applied.rejected()));
        }
        progress(k + 1, total, rt.events);
    }
    Ok((total, None, applied.rejected()))
}

/// Returns (ticks done, stop cause, rejected commands).
pub(super) fn realtime(
    rt: &mut Rt<'_>,
    plant: &mut Plant,
    recorder: &mut RecordSink,
) -> Result<(u64, Option<StopCause>, u64)> {
    let sc = &rt.cfg.scenario;
    let n = rt.agents.len();
    let total = sc.ticks();
    let dt = Duration::from_secs_f64(sc.dt);
    let mut world = plant.world();
    let mut msg = WorldMsg::default();
    let mut applied = Applied::new(sc);
    let mut tracks: VecDeque<TickTrack> = VecDeque::with_capacity(4);
    let mut last_proc_check = vec![0u64; n];
    // Above the agents (`sched::above_agents`), the plant sleeps wherever
    // it would otherwise poll.
    let above = crate::sched::above_agents();
    // Tick k is published at start + k dt.
    let start = Instant::now() + Duration::from_millis(1);
    for k in 0..total {
        let deadline = start + dt.mul_f64(k as f64);
        if above {
            // Above the agents: a poll would hold the core they need.
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        } else {
            // Sleeps overshoot by ~40–110 µs on this VM class: poll the last 200 µs.
            wait::sleep_until(deadline, Duration::from_micros(200));
        }
        let late = Instant::now().saturating_duration_since(deadline);
        rt.stats.max_lateness = rt.stats.max_lateness.max(late);
        if late > dt {
            rt.stats.overruns += 1;
        }
        if let Err(c) = rt.live.check() {
            return Ok((k, Some(c), applied.rejected()));
        }
        rt.begin_tick(k, &mut tracks)?;
        plant.world_into(&mut world);
        if rt.diverged(&world, &mut applied, plant, recorder)? {
            return Ok((k, None, applied.rejected()));
        }
        let t_pub = publish(rt.ports, &world, &mut msg)?;
        rt.ports.ring();
        while tracks.len() >= 4 {
            tracks.pop_front();
        }
        tracks.push_back(new_track(k, t_pub, &rt.agents));

        // Collect until the next deadline: poll while commands of tick k are
        // outstanding (briefly yielding, then short naps), sleep otherwise.
        // A tick the plant itself published late (an overrun: on this VM
        // class a sleeping vCPU is sometimes woken milliseconds late) still
        // gives the agents half a tick to answer, so that the plant's own
        // lateness is counted as an overrun, not as missed agent deadlines;
        // the schedule stays absolute, the following ticks catch up: a late
        // tick goes on as soon as every command is in (waiting out half a
        // tick regardless recovered only dt/2 per tick, so a 100 ms stall
        // of the VM cost ~200 overrun ticks instead of ~100).
        let on_time = deadline + dt;
        let next = on_time.max(Instant::now() + dt / 2);
        let catching_up = next > on_time;
        let mut backoff = Backoff::new(if above {
            WaitPolicy {
                spin_for: Duration::ZERO,
                nap: Duration::from_micros(50),
            }
        } else {
            WaitPolicy {
                spin_for: Duration::from_micros(150),
                nap: Duration::from_micros(40),
            }
        });
        loop {
            drain_commands(rt.ports, &mut rt.agents, &mut tracks, &mut rt.stats, false)?;
            let now = Instant::now();
            if now + Duration::from_micros(30) >= next {
                break;
            }
            let outstanding = tracks.back().map(|t| t.remaining).unwrap_or(0);
            if outstanding == 0 && catching_up {
                break;
            }
            if outstanding == 0 {
                // Everything of tick k is in: sleep to just before the deadline.
                let until = next - Duration::from_micros(30);
                if above {
                    std::thread::sleep(until.saturating_duration_since(Instant::now()));
                } else {
                    wait::sleep_until(until, Duration::from_micros(60));
                }
                continue;
            }
            let left = next - now;
            if above && !catching_up {
                // Commands are needed at the deadline only (the round trip
                // ends at their send stamps): one look just before it.
                std::thread::sleep(left - Duration::from_micros(30));
                continue;
            }
            backoff.idle(|nap| std::thread::sleep(nap.min(left)));
        }
        drain_commands(rt.ports, &mut rt.agents, &mut tracks, &mut rt.stats, false)?;

        // Zero-order hold with the newest command; a live agent whose tick-k
        // command has not arrived missed its deadline. A silent agent is
        // flown by the failsafe; one whose process is gone is dead (checked
        // every 10 ticks while it is silent).
        let mut missed = false;
        for (i, checked) in last_proc_check.iter_mut().enumerate() {
            let a = &rt.agents[i];
            if !a.expected() {
                continue;
            }
            let fresh = a.latest.is_some_and(|c| c.tick == k);
            if fresh {
                continue;
            }
            rt.stats.missed_per_agent[i] += 1;
            missed = true;
            if k >= *checked + 10 {
                *checked = k;
                if !child::pid_alive(a.pid) {
                    rt.declare_dead(i, k, "process gone".into(), true, &mut tracks);
                }
            }
        }
        if missed {
            rt.stats.missed_ticks += 1;
        }
        if let Some(c) = rt.close_tick(k, &world, &mut applied, plant, recorder)? {
            return Ok((k + 1, Some(c), applied.rejected()));
        }
        progress(k + 1, total, rt.events);
    }
    Ok((total, None, applied.rejected()))
}
