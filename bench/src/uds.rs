//! The Unix-domain-socket baseline: the same processes, the same tick
//! protocol and the same bytes (the `#[repr(C)]` message structs sent as raw
//! bytes, one `SOCK_SEQPACKET` message each), over socket pairs created by
//! the orchestrator and inherited by the nodes: plant ↔ agent i (leader,
//! world and stop down, commands up) and one pair per ring edge (estimates
//! both ways). Waits are blocking (`recv`, `poll`), as a hand-rolled socket
//! runtime would do it.

use std::os::fd::{FromRawFd, OwnedFd};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use ipc_types::{
    control, status, CommandMsg, ControlMsg, EstimateMsg, LeaderMsg, StatusMsg, WorldMsg,
};
use runtime::wait;

use super::common::{AgentCore, Tracks, Watch};
use super::proto::{self, now_ns, BenchMode, NodeConfig, NodeReport};

/// A connected pair of `SOCK_SEQPACKET` sockets (close-on-exec; the spawner
/// clears the flag for the child that inherits one end).
pub fn socket_pair() -> Result<(OwnedFd, OwnedFd)> {
    let mut fds = [0i32; 2];
    // SAFETY: valid out-array of two ints.
    let r = unsafe {
        libc::socketpair(
            libc::AF_UNIX,
            libc::SOCK_SEQPACKET | libc::SOCK_CLOEXEC,
            0,
            fds.as_mut_ptr(),
        )
    };
    if r != 0 {
        return Err(std::io::Error::last_os_error()).context("socketpair(AF_UNIX, SOCK_SEQPACKET)");
    }
    // SAFETY: both fds were just created and are owned by nobody else.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

/// The bytes of a plain-old-data message (every message type here is
/// `#[repr(C)]` with no padding: integers and f64 only).
fn bytes<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: T is a padding-free POD message; reading its bytes is defined.
    unsafe { std::slice::from_raw_parts(v as *const T as *const u8, std::mem::size_of::<T>()) }
}

/// Send one message; a full socket buffer drops it (like iceoryx2's safe
/// overflow), a closed peer is an error.
fn send<T: Copy>(fd: i32, v: &T) -> Result<()> {
    let b = bytes(v);
    // SAFETY: valid buffer of b.len() bytes.
    let r = unsafe {
        libc::send(
            fd,
            b.as_ptr() as *const libc::c_void,
            b.len(),
            libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
        )
    };
    if r < 0 {
        let err = std::io::Error::last_os_error();
        if err.kind() == std::io::ErrorKind::WouldBlock {
            return Ok(());
        }
        return Err(err).context("send on a Unix socket");
    }
    Ok(())
}

/// Receive buffer: as large and as aligned as the largest message.
#[repr(C)]
struct Buf {
    world: WorldMsg,
}

enum Got {
    /// Message of this many bytes in the buffer.
    Msg(usize),
    /// Nothing (non-blocking / timeout).
    None,
    /// The peer closed its end.
    Closed,
}

fn recv(fd: i32, buf: &mut Buf, flags: i32) -> Result<Got> {
    // SAFETY: the buffer is size_of::<Buf>() writable bytes; every bit
    // pattern is a valid Buf (integers and f64).
    let r = unsafe {
        libc::recv(
            fd,
            buf as *mut Buf as *mut libc::c_void,
            std::mem::size_of::<Buf>(),
            flags,
        )
    };
    if r > 0 {
        return Ok(Got::Msg(r as usize));
    }
    if r == 0 {
        return Ok(Got::Closed);
    }
    let err = std::io::Error::last_os_error();
    match err.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted => Ok(Got::None),
        _ => Err(err).context("recv on a Unix socket"),
    }
}

/// The message at the start of the buffer, if it has exactly T's size.
fn read_as<T: Copy>(buf: &Buf, len: usize) -> Option<T> {
    (len == std::mem::size_of::<T>())
        // SAFETY: len bytes of a POD T are in the (suitably aligned) buffer.
        .then(|| unsafe { std::ptr::read(buf as *const Buf as *const T) })
}

fn set_recv_timeout(fd: i32, d: Duration) {
    let tv = libc::timeval {
        tv_sec: d.as_secs() as libc::time_t,
        tv_usec: d.subsec_micros() as libc::suseconds_t,
    };
    // SAFETY: valid option value.
    unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVTIMEO,
            &tv as *const libc::timeval as *const libc::c_void,
            std::mem::size_of::<libc::timeval>() as libc::socklen_t,
        );
    }
}

/// The plant process.
pub fn plant(cfg: &NodeConfig) -> Result<NodeReport> {
    let n = cfg.n as usize;
    let fds = cfg
        .uds
        .as_ref()
        .map(|u| u.agents.clone())
        .unwrap_or_default();
    if fds.len() != n {
        bail!("{} agent sockets for {n} agents", fds.len());
    }
    let realtime = cfg.mode == BenchMode::Realtime;
    let mut watch = Watch::new(cfg.orchestrator_pid, 0);
    let mut buf = Box::new(Buf {
        world: WorldMsg::default(),
    });

    // Every agent says it is ready.
    let setup = Instant::now();
    for (i, &fd) in fds.iter().enumerate() {
        set_recv_timeout(fd, Duration::from_millis(100));
        loop {
            match recv(fd, &mut buf, 0)? {
                Got::Msg(len) => {
                    if read_as::<StatusMsg>(&buf, len).is_some_and(|s| s.kind == status::READY) {
                        break;
                    }
                }
                Got::None => {}
                Got::Closed => bail!("agent {i} closed its socket before it was ready"),
            }
            watch.check()?;
            if setup.elapsed() > Duration::from_secs(30) {
                bail!("agent {i} not ready after 30 s");
            }
        }
    }

    let dt = cfg.dt_ns as f64 * 1e-9;
    let mut tracks = Tracks::new(n, cfg.warmup);
    let mut msg = WorldMsg::default();
    let mut pfds: Vec<libc::pollfd> = Vec::with_capacity(n);
    let period = Duration::from_nanos(cfg.dt_ns);
    let t0 = Instant::now();
    let start = Instant::now() + Duration::from_millis(1);
    for k in 0..cfg.ticks {
        let deadline = start + period * (k as u32);
        if realtime {
            tracks.start_realtime_tick(k, deadline, period);
        }
        proto::fill_world(&mut msg, k, n, dt);
        let l = proto::leader(k, dt);
        for (i, &fd) in fds.iter().enumerate() {
            if proto::has_leader_edge(i) {
                send(fd, &l)?;
            }
        }
        let t_pub = now_ns();
        for &fd in &fds {
            send(fd, &msg)?;
        }
        tracks.publish(k, t_pub);
        let next = deadline + period;
        let begun = Instant::now();
        loop {
            if tracks.outstanding(k) == 0 {
                if realtime {
                    // Sleep to the deadline, but keep reading late commands.
                    let now = Instant::now();
                    if now + Duration::from_micros(30) < next {
                        wait::sleep_until(
                            next - Duration::from_micros(30),
                            Duration::from_micros(60),
                        );
                    }
                    drain_all(&fds, &mut buf, &mut tracks, &mut msg, dt)?;
                }
                break;
            }
            let timeout = if realtime {
                let now = Instant::now();
                if now + Duration::from_micros(30) >= next {
                    break;
                }
                next - Duration::from_micros(30) - now
            } else {
                Duration::from_millis(100)
            };
            let ts = libc::timespec {
                tv_sec: timeout.as_secs() as libc::time_t,
                tv_nsec: timeout.subsec_nanos() as libc::c_long,
            };
            pfds.clear();
            for &fd in &fds {
                pfds.push(libc::pollfd {
                    fd,
                    events: libc::POLLIN,
                    revents: 0,
                });
            }
            // SAFETY: valid array of pollfd and timespec; no signal mask change.
            let r = unsafe {
                libc::ppoll(
                    pfds.as_mut_ptr(),
                    pfds.len() as libc::nfds_t,
                    &ts,
                    std::ptr::null(),
                )
            };
            if r < 0 {
                let err = std::io::Error::last_os_error();
                if err.kind() != std::io::ErrorKind::Interrupted {
                    return Err(err).context("poll");
                }
            }
            for p in pfds.iter().filter(|p| p.revents != 0) {
                drain(p.fd, &mut buf, &mut tracks, &mut msg, dt)?;
            }
            watch.check()?;
            if !realtime && begun.elapsed() > Duration::from_secs(5) {
                bail!("tick {k}: commands missing for 5 s");
            }
        }
        if realtime {
            tracks.deadline(k);
        }
    }
    let loop_s = t0.elapsed().as_secs_f64();
    let stop = ControlMsg {
        kind: control::STOP,
        _reserved: 0,
        tick: cfg.ticks,
    };
    for &fd in &fds {
        let _ = send(fd, &stop);
    }
    Ok(tracks.report(cfg.ticks, loop_s))
}

fn drain(fd: i32, buf: &mut Buf, tracks: &mut Tracks, msg: &mut WorldMsg, dt: f64) -> Result<()> {
    loop {
        match recv(fd, buf, libc::MSG_DONTWAIT)? {
            Got::Msg(len) => {
                if let Some(c) = read_as::<CommandMsg>(buf, len) {
                    tracks.command(&c, now_ns);
                    proto::apply_command(msg, &c, dt);
                }
            }
            Got::None => return Ok(()),
            Got::Closed => bail!("an agent closed its socket"),
        }
    }
}

fn drain_all(
    fds: &[i32],
    buf: &mut Buf,
    tracks: &mut Tracks,
    msg: &mut WorldMsg,
    dt: f64,
) -> Result<()> {
    for &fd in fds {
        drain(fd, buf, tracks, msg, dt)?;
    }
    Ok(())
}

/// An agent process.
pub fn agent(cfg: &NodeConfig, i: usize) -> Result<NodeReport> {
    let Some(u) = cfg.uds.as_ref() else {
        bail!("no sockets in the configuration");
    };
    let plant = u.plant;
    let edges: Vec<i32> = u.edges.iter().map(|&(_, fd)| fd).collect();
    let mut watch = Watch::new(cfg.orchestrator_pid, cfg.plant_pid);
    set_recv_timeout(plant, Duration::from_millis(100));
    let ready = StatusMsg {
        kind: status::READY,
        agent: i as u32,
        pid: std::process::id(),
        ..Default::default()
    };
    send(plant, &ready)?;
    let mut buf = Box::new(Buf {
        world: WorldMsg::default(),
    });
    let mut ebuf = Box::new(Buf {
        world: WorldMsg::default(),
    });
    let mut core = AgentCore::new(i, edges.len(), cfg.warmup);
    loop {
        // The next world (the leader, if linked, comes first on the same socket).
        loop {
            match recv(plant, &mut buf, 0)? {
                Got::Msg(len) if len == std::mem::size_of::<WorldMsg>() => break,
                Got::Msg(len) => {
                    if let Some(l) = read_as::<LeaderMsg>(&buf, len) {
                        core.leader(l);
                    } else if read_as::<ControlMsg>(&buf, len)
                        .is_some_and(|c| c.kind == control::STOP)
                    {
                        return Ok(core.report());
                    }
                }
                Got::None => watch.check()?,
                Got::Closed => bail!("the plant closed its socket"),
            }
        }
        for (slot, &fd) in edges.iter().enumerate() {
            while let Got::Msg(len) = recv(fd, &mut ebuf, libc::MSG_DONTWAIT)? {
                if let Some(e) = read_as::<EstimateMsg>(&ebuf, len) {
                    core.estimate(slot, e);
                }
            }
        }
        let (est, cmd) = core.step(&buf.world);
        for &fd in &edges {
            // A neighbour that already stopped (end of a realtime run) is not an error.
            let _ = send(fd, &est);
        }
        if let Err(e) = send(plant, &cmd) {
            // The plant closed its end: the run is over (a realtime plant
            // stops on its clock, not when this agent has answered; how
            // the plant itself ended is its own report's and exit's).
            if e.downcast_ref::<std::io::Error>().is_some_and(|io| {
                matches!(
                    io.kind(),
                    std::io::ErrorKind::BrokenPipe | std::io::ErrorKind::ConnectionReset
                )
            }) {
                return Ok(core.report());
            }
            return Err(e);
        }
        core.after_send();
    }
}
