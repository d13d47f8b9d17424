//! The iceoryx2 transports: the runtime's services (`ipc_types::services`,
//! same sizing and queue settings) and, for `iceoryx2`, the runtime's wait
//! strategy (`runtime::wait`: `sched_yield` polling for a bounded time,
//! then short naps); for `iceoryx2-event`, every wait blocks on an iceoryx2
//! listener (with a timeout: 0.10 can lose a wake-up) and every world and
//! command is followed by a `notify`.
//!
//! Not yet the runtime's own loops: these are a second, trimmed copy of the
//! protocol of `runtime::plant` and `runtime::agent` (no inbox, failsafe,
//! recorder or fault handling), so the bench measures the transport and the
//! wait strategy, not the runtime's whole tick. The plant publishes the
//! leader (read by agents 0 and 1 only) and the world, then collects one
//! command per agent; an agent takes in the leader and its ring neighbours'
//! estimates, computes, publishes its estimate, then its command.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use ipc_types::services::{self, PubSub};
use ipc_types::{
    control, status, CommandMsg, ControlMsg, LeaderMsg, ServiceNames, StatusMsg, WorldMsg,
    MAX_FOLLOWERS,
};
use runtime::wait::{self, Backoff, WaitPolicy};

use super::common::{AgentCore, Tracks, Watch};
use super::proto::{self, now_ns, BenchMode, NodeConfig, NodeReport, TimedEstimate, Transport};

type Sub<T> = Subscriber<ipc::Service, T, ()>;
type Pub<T> = Publisher<ipc::Service, T, ()>;

fn e(what: &str, err: impl Debug) -> anyhow::Error {
    anyhow!("iceoryx2 {what}: {err:?}")
}

/// How long any event wait blocks at most (lost wake-ups, liveness).
const EVENT_TIMEOUT: Duration = Duration::from_millis(2);

fn node(cfg: &NodeConfig, name: &str) -> Result<Node<ipc::Service>> {
    let iox = cfg.run.iox_config()?;
    NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|x| e("node name", x))?)
        .config(&iox)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|x| e("node", x))
}

fn service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|x| e(name, x))
}

/// `<run>/bench-estimate/<i>`: [`TimedEstimate`], sized like the runtime's
/// estimate services for `n` followers (a local copy of
/// `ipc_types::services`' private helper).
fn estimate_svc(
    node: &Node<ipc::Service>,
    run_id: &str,
    i: usize,
    n: usize,
) -> Result<PubSub<TimedEstimate>> {
    let name = format!("safeswarm/{run_id}/bench-estimate/{i}");
    let sn = service_name(&name)?;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r = node
            .service_builder(&sn)
            .publish_subscribe::<TimedEstimate>()
            .max_publishers(2)
            .max_subscribers(n + 8)
            .max_nodes(n + 16)
            .subscriber_max_buffer_size(8)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create();
        match r {
            Ok(f) => return Ok(f),
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(2)),
            Err(x) => return Err(e(&name, x)),
        }
    }
}

/// `<run>/bench-command-wake`: agents → plant (iceoryx2-event only).
fn command_wake_svc(node: &Node<ipc::Service>, run_id: &str) -> Result<services::Event> {
    let name = format!("safeswarm/{run_id}/bench-command-wake");
    let sn = service_name(&name)?;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r = node
            .service_builder(&sn)
            .event()
            .max_listeners(8)
            .max_notifiers(MAX_FOLLOWERS + 8)
            .max_nodes(MAX_FOLLOWERS + 16)
            .open_or_create();
        match r {
            Ok(f) => return Ok(f),
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(2)),
            Err(x) => return Err(e(&name, x)),
        }
    }
}

/// The newest world: read in place from the held sample (`iox_in_place`,
/// the default, as runtime::agent does), or copied out of shared memory.
struct WorldIn {
    copy: WorldMsg,
    sample: Option<Sample<ipc::Service, WorldMsg, ()>>,
    in_place: bool,
}

impl WorldIn {
    /// Take every pending world, keep the newest; true if there was one.
    /// `next` (lockstep, as runtime::agent): once that tick is in,
    /// nothing newer can be queued: stop without an empty receive.
    #[inline]
    fn poll(&mut self, sub: &Sub<WorldMsg>, next: Option<u64>) -> Result<bool> {
        let mut got = false;
        while let Some(s) = sub.receive().map_err(|x| e("world receive", x))? {
            let is_next = next == Some(s.tick);
            if self.in_place {
                // Replacing the held sample releases the older one.
                self.sample = Some(s);
            } else {
                self.copy = *s;
            }
            got = true;
            if is_next {
                break;
            }
        }
        Ok(got)
    }
    #[inline]
    fn get(&self) -> &WorldMsg {
        match &self.sample {
            Some(s) => s,
            None => &self.copy,
        }
    }
}

fn wait_event(l: &Listener<ipc::Service>, timeout: Duration) {
    let _ = l.timed_wait(|_| {}, timeout);
}

/// The plant process.
pub fn plant(cfg: &NodeConfig) -> Result<NodeReport> {
    let n = cfg.n as usize;
    let event = cfg.transport == Transport::Iceoryx2Event;
    let realtime = cfg.mode == BenchMode::Realtime;
    let node = node(cfg, ipc_types::PLANT_NODE)?;
    let names = ServiceNames::new(&cfg.run.run_id, n);
    let world_svc = services::world(&node, &names)?;
    let leader_svc = services::leader(&node, &names)?;
    let control_svc = services::control(&node, &names)?;
    let status_svc = services::status(&node, &names)?;
    let world = services::WorldPublisher::new(
        world_svc
            .publisher_builder()
            .create()
            .map_err(|x| e("world", x))?,
    );
    let leader: Pub<LeaderMsg> = leader_svc
        .publisher_builder()
        .create()
        .map_err(|x| e("leader", x))?;
    let control: Pub<ControlMsg> = control_svc
        .publisher_builder()
        .create()
        .map_err(|x| e("control", x))?;
    let status: Sub<StatusMsg> = status_svc
        .subscriber_builder()
        .create()
        .map_err(|x| e("status", x))?;
    let mut command_svcs = Vec::with_capacity(n);
    let mut commands: Vec<Sub<CommandMsg>> = Vec::with_capacity(n);
    for i in 0..n {
        let s = services::command(&node, &names, i)?;
        commands.push(
            s.subscriber_builder()
                .create()
                .map_err(|x| e("command", x))?,
        );
        command_svcs.push(s);
    }
    let wake_svc = services::wake(&node, &names)?;
    let wake: Option<Notifier<ipc::Service>> = if event || realtime {
        Some(
            wake_svc
                .notifier_builder()
                .create()
                .map_err(|x| e("wake", x))?,
        )
    } else {
        None
    };
    let cmd_wake: Option<Listener<ipc::Service>> = if event {
        let s = command_wake_svc(&node, &cfg.run.run_id)?;
        Some(
            s.listener_builder()
                .create()
                .map_err(|x| e("command wake", x))?,
        )
    } else {
        None
    };
    let mut watch = Watch::new(cfg.orchestrator_pid, 0);

    // ---- every agent connected (as runtime::plant) ------------------------
    let leader_subs = (0..n).filter(|&i| proto::has_leader_edge(i)).count();
    let mut ready = vec![false; n];
    let setup = Instant::now();
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    loop {
        while let Some(s) = status.receive().map_err(|x| e("status receive", x))? {
            if s.kind == status::READY && (s.agent as usize) < n {
                ready[s.agent as usize] = true;
            }
        }
        for c in &commands {
            let _ = c.has_samples();
        }
        let wired = world_svc.dynamic_config().number_of_subscribers() >= n
            && leader_svc.dynamic_config().number_of_subscribers() >= leader_subs
            && command_svcs
                .iter()
                .all(|s| s.dynamic_config().number_of_publishers() >= 1)
            && (!(event || realtime) || wake_svc.dynamic_config().number_of_listeners() >= n);
        if wired && ready.iter().all(|r| *r) {
            break;
        }
        watch.check()?;
        if setup.elapsed() > Duration::from_secs(30) {
            bail!("agents not connected after 30 s (ready: {ready:?})");
        }
        backoff.idle_sleep();
    }
    let _ = world.port().update_connections();
    let _ = leader.update_connections();
    let _ = control.update_connections();

    let dt = cfg.dt_ns as f64 * 1e-9;
    let mut tracks = Tracks::new(n, cfg.warmup);
    let mut msg = WorldMsg::default();
    // `waiting_for` (lockstep, as runtime::plant): an agent sends one
    // command per tick, so the plant stops reading an agent once its command
    // for that tick is in (no further, empty receive) and skips it on later
    // polls: a poll costs one receive per agent still computing.
    // The CPU each agent last computed on (`CommandMsg::cpu`), for the
    // lockstep wait (as runtime::plant).
    let mut cpus = vec![0u32; n];
    let drain = |tracks: &mut Tracks,
                 msg: &mut WorldMsg,
                 cpus: &mut [u32],
                 waiting_for: Option<u64>|
     -> Result<()> {
        for (i, sub) in commands.iter().enumerate() {
            if waiting_for.is_some_and(|k| tracks.answered(k, i)) {
                continue;
            }
            while let Some(s) = sub.receive().map_err(|x| e("command receive", x))? {
                let c: CommandMsg = *s;
                drop(s);
                if let Some(slot) = cpus.get_mut(c.agent as usize) {
                    *slot = c.cpu;
                }
                tracks.command(&c, now_ns);
                proto::apply_command(msg, &c, dt);
                if waiting_for.is_some_and(|k| tracks.answered(k, i)) {
                    break;
                }
            }
        }
        Ok(())
    };
    let t0 = Instant::now();
    let start = Instant::now() + Duration::from_millis(1);
    let period = Duration::from_nanos(cfg.dt_ns);
    for k in 0..cfg.ticks {
        let deadline = start + period * (k as u32);
        if realtime {
            tracks.start_realtime_tick(k, deadline, period);
        }
        proto::fill_world(&mut msg, k, n, dt);
        leader
            .send_copy(proto::leader(k, dt))
            .map_err(|x| e("leader send", x))?;
        // Loan (reclaiming what readers returned) as part of building the
        // message; the round trip starts at the send.
        world.prepare().map_err(|x| e("world loan", x))?;
        let t_pub = now_ns();
        world.send(&msg).map_err(|x| e("world send", x))?;
        tracks.publish(k, t_pub);
        if let Some(w) = &wake {
            let _ = w.notify();
        }
        if !realtime {
            // Lockstep: every command of tick k before tick k+1.
            let mut backoff = Backoff::new(WaitPolicy::LOCKSTEP);
            // No agent can have answered a world just published: yield first
            // (the back-off's clock starts at the first empty poll).
            wait::yield_now();
            let mine = wait::current_cpu_tag();
            let mut spin = wait::SpinBudget::default();
            loop {
                drain(&mut tracks, &mut msg, &mut cpus, Some(k))?;
                if tracks.outstanding(k) == 0 {
                    break;
                }
                // As runtime::plant: only agents on other cores still
                // computing: spin, don't yield, within the tick's budget.
                let others = wait::others_only(
                    mine,
                    (0..n).filter(|&i| !tracks.answered(k, i)).map(|i| cpus[i]),
                );
                if others && !event && spin.spin() {
                    continue;
                }
                match &cmd_wake {
                    Some(l) => {
                        watch.check()?;
                        wait_event(l, EVENT_TIMEOUT);
                    }
                    None => {
                        if backoff.polls() % 64 == 63 {
                            watch.check()?;
                        }
                        backoff.idle_sleep();
                    }
                }
                if backoff.elapsed() > Duration::from_secs(5) {
                    bail!("tick {k}: commands missing for 5 s");
                }
            }
        } else {
            // Realtime (as runtime::plant): collect until just before the next deadline.
            let next = deadline + period;
            let mut backoff = Backoff::new(WaitPolicy {
                spin_for: Duration::from_micros(150),
                nap: Duration::from_micros(40),
            });
            loop {
                drain(&mut tracks, &mut msg, &mut cpus, None)?;
                let now = Instant::now();
                if now + Duration::from_micros(30) >= next {
                    break;
                }
                if tracks.outstanding(k) == 0 {
                    wait::sleep_until(next - Duration::from_micros(30), Duration::from_micros(60));
                    continue;
                }
                let left = next - now;
                match &cmd_wake {
                    Some(l) => wait_event(l, left.min(EVENT_TIMEOUT)),
                    None => backoff.idle(|nap| std::thread::sleep(nap.min(left))),
                }
            }
            drain(&mut tracks, &mut msg, &mut cpus, None)?;
            tracks.deadline(k);
            watch.check()?;
        }
    }
    let loop_s = t0.elapsed().as_secs_f64();
    let _ = control.send_copy(ControlMsg {
        kind: control::STOP,
        _reserved: 0,
        tick: cfg.ticks,
    });
    if let Some(w) = &wake {
        let _ = w.notify();
    }
    Ok(tracks.report(cfg.ticks, loop_s))
}

/// An agent process.
pub fn agent(cfg: &NodeConfig, i: usize) -> Result<NodeReport> {
    let n = cfg.n as usize;
    let event = cfg.transport == Transport::Iceoryx2Event;
    let realtime = cfg.mode == BenchMode::Realtime;
    let node = node(cfg, &ipc_types::agent_node_name(i))?;
    let names = ServiceNames::new(&cfg.run.run_id, n);
    let world_svc = services::world(&node, &names)?;
    let world: Sub<WorldMsg> = world_svc
        .subscriber_builder()
        .create()
        .map_err(|x| e("world", x))?;
    let control_svc = services::control(&node, &names)?;
    let control: Sub<ControlMsg> = control_svc
        .subscriber_builder()
        .create()
        .map_err(|x| e("control", x))?;
    let leader = if proto::has_leader_edge(i) {
        let s = services::leader(&node, &names)?;
        let sub: Sub<LeaderMsg> = s
            .subscriber_builder()
            .create()
            .map_err(|x| e("leader", x))?;
        Some((s, sub))
    } else {
        None
    };
    let nbs = proto::neighbours(i, n);
    let mut nb_subs: Vec<(PubSub<TimedEstimate>, Sub<TimedEstimate>)> = Vec::new();
    for &j in &nbs {
        let s = estimate_svc(&node, &cfg.run.run_id, j, n)?;
        let sub = s
            .subscriber_builder()
            .create()
            .map_err(|x| e("estimate", x))?;
        nb_subs.push((s, sub));
    }
    let est_svc = estimate_svc(&node, &cfg.run.run_id, i, n)?;
    let estimate: Pub<TimedEstimate> = est_svc
        .publisher_builder()
        .create()
        .map_err(|x| e("estimate", x))?;
    let cmd_svc = services::command(&node, &names, i)?;
    let command: Pub<CommandMsg> = cmd_svc
        .publisher_builder()
        .create()
        .map_err(|x| e("command", x))?;
    let status_svc = services::status(&node, &names)?;
    let status_pub: Pub<StatusMsg> = status_svc
        .publisher_builder()
        .create()
        .map_err(|x| e("status", x))?;
    let wake: Option<Listener<ipc::Service>> = if event || realtime {
        let s = services::wake(&node, &names)?;
        Some(s.listener_builder().create().map_err(|x| e("wake", x))?)
    } else {
        None
    };
    let cmd_wake: Option<Notifier<ipc::Service>> = if event {
        let s = command_wake_svc(&node, &cfg.run.run_id)?;
        Some(
            s.notifier_builder()
                .create()
                .map_err(|x| e("command wake", x))?,
        )
    } else {
        None
    };
    let mut watch = Watch::new(cfg.orchestrator_pid, cfg.plant_pid);

    let mut w = WorldIn {
        copy: WorldMsg::default(),
        sample: None,
        in_place: cfg.iox_in_place,
    };
    let stop_received = || -> Result<bool> {
        let mut stop = false;
        while let Some(s) = control.receive().map_err(|x| e("control receive", x))? {
            stop |= s.kind == control::STOP;
        }
        Ok(stop)
    };

    // ---- connect, announce, wait for tick 0 (as runtime::agent) ------------
    let mut last_ready: Option<Instant> = None;
    let setup = Instant::now();
    let mut backoff = Backoff::new(WaitPolicy::SETUP);
    loop {
        if w.poll(&world, None)? {
            break;
        }
        if stop_received()? {
            return Ok(NodeReport::default());
        }
        watch.check()?;
        let connected = world_svc.dynamic_config().number_of_publishers() >= 1
            && leader
                .as_ref()
                .is_none_or(|(s, _)| s.dynamic_config().number_of_publishers() >= 1)
            && nb_subs
                .iter()
                .all(|(s, _)| s.dynamic_config().number_of_publishers() >= 1)
            && est_svc.dynamic_config().number_of_subscribers() >= nbs.len()
            && cmd_svc.dynamic_config().number_of_subscribers() >= 1
            && status_svc.dynamic_config().number_of_subscribers() >= 1;
        if connected && last_ready.is_none_or(|t| t.elapsed() > Duration::from_millis(20)) {
            let _ = estimate.update_connections();
            let _ = command.update_connections();
            let _ = status_pub.send_copy(StatusMsg {
                kind: status::READY,
                agent: i as u32,
                pid: std::process::id(),
                ..Default::default()
            });
            last_ready = Some(Instant::now());
        }
        if setup.elapsed() > Duration::from_secs(60) {
            bail!("no world tick 0 after 60 s");
        }
        backoff.idle_sleep();
    }

    let mut core = AgentCore::new(i, nbs.len(), cfg.warmup);
    let mut leader_reader = ipc_types::LeaderReader::default();
    let tick_len = Duration::from_nanos(cfg.dt_ns);
    let policy = if realtime {
        WaitPolicy::REALTIME_AGENT
    } else {
        WaitPolicy::LOCKSTEP
    };
    loop {
        // Realtime only: when this tick's world arrived (no clock read in lockstep).
        let started = realtime.then(Instant::now);
        // As runtime::agent: read the leader up to this tick (a newer
        // one waits for its own), each neighbour up to its estimate of the
        // previous world: no empty receives.
        let k = w.get().tick;
        if let Some((_, sub)) = &leader {
            leader_reader.read(
                k,
                || {
                    sub.receive()
                        .map(|s| s.map(|s| *s))
                        .map_err(|x| e("leader receive", x))
                },
                |l| core.leader(l),
            )?;
        }
        for (slot, (_, sub)) in nb_subs.iter().enumerate() {
            while let Some(s) = sub.receive().map_err(|x| e("estimate receive", x))? {
                let last = s.est.sent_at_or_after(k.saturating_sub(1));
                core.estimate(slot, *s);
                if last {
                    break;
                }
            }
        }
        let (est, cmd) = core.step(w.get());
        estimate.send_copy(est).map_err(|x| e("estimate send", x))?;
        command.send_copy(cmd).map_err(|x| e("command send", x))?;
        if let Some(nt) = &cmd_wake {
            let _ = nt.notify();
        }
        core.after_send();

        // Wait for the next world.
        if event {
            let l = wake.as_ref().ok_or_else(|| anyhow!("no wake listener"))?;
            loop {
                if w.poll(&world, None)? {
                    break;
                }
                if stop_received()? {
                    return Ok(core.report());
                }
                watch.check()?;
                wait_event(l, EVENT_TIMEOUT);
            }
            continue;
        }
        if realtime {
            // As runtime::agent: sleep until shortly before the next world is due.
            if let Some(started) = started {
                let due = started + tick_len;
                let now = Instant::now();
                let ahead = Duration::from_micros(100);
                if due > now + ahead {
                    std::thread::sleep(due - now - ahead);
                }
            }
        }
        let next = (!realtime).then_some(k + 1);
        let mut backoff = Backoff::new(policy);
        if next.is_some() {
            // As runtime::agent: world k+1 needs this command first:
            // yield before the first poll.
            wait::yield_now();
        }
        loop {
            if w.poll(&world, next)? {
                break;
            }
            if backoff.polls() % 16 == 15 {
                if stop_received()? {
                    return Ok(core.report());
                }
                watch.check()?;
            }
            match &wake {
                Some(l) => backoff.idle(|nap| wait_event(l, nap)),
                None => backoff.idle_sleep(),
            }
        }
    }
}
