//! The zero-copy messages exchanged over iceoryx2.
//!
//! Every type is `#[repr(C)]`, contains only fixed-size plain data (no
//! pointers, no heap) and carries an explicit `#[type_name]`, so a plant and
//! an agent built separately still agree on the service's type (iceoryx2
//! compares the name, size and alignment). All physical quantities are `f64`
//! copied bit for bit from the plant/controller: the multi-process run is
//! bit-identical to the in-process reference.
//!
//! Enumerations that travel in shared memory are `u32` codes with `TryFrom`
//! conversions (an out-of-range discriminant written by a buggy peer must not
//! be undefined behaviour in the reader).

use iceoryx2::prelude::ZeroCopySend;

pub use state::{MAX_FOLLOWERS, MAX_OBSTACLES};

/// Position and velocity of one follower, p_i and v_i of (3).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::BodyState.v1")]
pub struct BodyState {
    pub p: [f64; 3],
    pub v: [f64; 3],
}

/// One obstacle at time t: centre p_ob, its velocity and acceleration, and the
/// safety distance d_ob of (32).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::ObstacleMsg.v1")]
pub struct ObstacleMsg {
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub a: [f64; 3],
    pub radius: f64,
}

/// The world at tick k, published by the plant on `<run>/world` (without the
/// leader: the leader's state has its own service so that only followers with
/// a_i0 = 1 can see it).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("safeswarm::WorldMsg.v4")]
pub struct WorldMsg {
    pub tick: u64,
    /// t = k dt.
    pub t: f64,
    /// CLOCK_MONOTONIC (ns) when the plant published this sample
    /// (diagnostics: the agents measure their wake-up delay against it).
    pub published_ns: u64,
    /// Number of valid entries in `followers`.
    pub n_followers: u32,
    /// Number of valid entries in `obstacles`.
    pub n_obstacles: u32,
    /// Live link-fault messages the plant has sent on `<run>/faults` so far
    /// (each before this world): an agent reads that queue only when this
    /// changes, not with an empty receive every tick.
    pub faults_sent: u32,
    /// Peer announcements the plant has sent on `<run>/peers` so far (each
    /// before this world), read like `faults_sent`.
    pub peers_sent: u32,
    pub followers: [BodyState; MAX_FOLLOWERS],
    pub obstacles: [ObstacleMsg; MAX_OBSTACLES],
}

impl Default for WorldMsg {
    fn default() -> Self {
        Self {
            tick: 0,
            t: 0.0,
            published_ns: 0,
            n_followers: 0,
            n_obstacles: 0,
            faults_sent: 0,
            peers_sent: 0,
            followers: [BodyState::default(); MAX_FOLLOWERS],
            obstacles: [ObstacleMsg::default(); MAX_OBSTACLES],
        }
    }
}

impl WorldMsg {
    /// The valid followers (clamped to the capacity, so a corrupt count cannot panic).
    pub fn followers(&self) -> &[BodyState] {
        &self.followers[..(self.n_followers as usize).min(MAX_FOLLOWERS)]
    }
    /// The valid obstacles.
    pub fn obstacles(&self) -> &[ObstacleMsg] {
        &self.obstacles[..(self.n_obstacles as usize).min(MAX_OBSTACLES)]
    }
}

/// The virtual leader's state at tick k (p_0, v_0 and a_0), on `<run>/leader`.
/// Only followers with a leader edge (a_i0 = 1) subscribe.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::LeaderMsg.v1")]
pub struct LeaderMsg {
    pub tick: u64,
    pub t: f64,
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub a: [f64; 3],
}

/// An agent's reading of the leader queue (one sample per tick, in order):
/// at world k it takes the samples up to tick k and stops there; a newer
/// one (a late agent in realtime) is held back for its own tick. No empty
/// receive once tick k is in.
#[derive(Debug, Default)]
pub struct LeaderReader {
    early: Option<LeaderMsg>,
}

impl LeaderReader {
    /// Hand `take` every sample of tick ≤ `k`, oldest first; `next` is the
    /// subscriber's receive.
    pub fn read<E>(
        &mut self,
        k: u64,
        mut next: impl FnMut() -> Result<Option<LeaderMsg>, E>,
        mut take: impl FnMut(LeaderMsg),
    ) -> Result<(), E> {
        if let Some(l) = self.early.take_if(|l| l.tick <= k) {
            take(l);
        }
        if self.early.is_some() {
            return Ok(());
        }
        while let Some(l) = next()? {
            if l.tick > k {
                self.early = Some(l);
                break;
            }
            take(l);
            if l.tick == k {
                break;
            }
        }
        Ok(())
    }
}

/// Follower `agent`'s estimate (χ_i, ς_i) of the leader's position and
/// velocity after its observer update (16) at tick `tick`; on
/// `<run>/estimate/<agent>`, read by its graph neighbours at tick `tick + 1`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::EstimateMsg.v2")]
pub struct EstimateMsg {
    /// The tick the sender claims (a corrupt sender may lie: `out_of_order`).
    pub tick: u64,
    pub agent: u32,
    /// Transport framing, written by the agent runtime, not the controller:
    /// the low 32 bits of the world tick this estimate answers (see
    /// [`EstimateMsg::answers_before`]).
    pub world_tick: u32,
    pub chi: [f64; 3],
    pub zeta: [f64; 3],
    /// CLOCK_MONOTONIC (ns) when the sender published it (diagnostics: the
    /// receiver's link time).
    pub sent_ns: u64,
}

impl EstimateMsg {
    /// Set [`EstimateMsg::world_tick`] from a full tick.
    pub fn set_world_tick(&mut self, k: u64) {
        self.world_tick = k as u32;
    }

    /// Was this estimate sent while its sender processed a world older than
    /// `k`? A receiver at world k uses only those (the reference's one-tick
    /// delay), whatever tick the estimate claims, so an estimate that
    /// arrives early — a fast neighbour already done with world k — waits
    /// for the next tick. Exact for ticks less than 2^31 apart.
    pub fn answers_before(&self, k: u64) -> bool {
        ((k as u32).wrapping_sub(self.world_tick) as i32) > 0
    }

    /// Was this estimate sent while its sender processed world `k` or a
    /// newer one? A receiver at world k + 1 can stop reading a neighbour at
    /// such an estimate: one sender's estimates arrive in order, so none
    /// queued behind it answers before k + 1 (it takes in the newest usable
    /// one without a further, empty receive).
    pub fn sent_at_or_after(&self, k: u64) -> bool {
        !self.answers_before(k)
    }
}

/// Outcome of the agent's safety QP, as a shared-memory code.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpCode {
    Disabled = 0,
    Skipped = 1,
    Solved = 2,
    Relaxed = 3,
    Failed = 4,
    Projected = 5,
}

impl TryFrom<u32> for QpCode {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Ok(match v {
            0 => QpCode::Disabled,
            1 => QpCode::Skipped,
            2 => QpCode::Solved,
            3 => QpCode::Relaxed,
            4 => QpCode::Failed,
            5 => QpCode::Projected,
            other => return Err(other),
        })
    }
}

/// Follower `agent`'s command for tick `tick` with its diagnostics, on
/// `<run>/command/<agent>` (one service per agent, read by the plant).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::CommandMsg.v2")]
pub struct CommandMsg {
    pub tick: u64,
    pub agent: u32,
    /// [`QpCode`] as u32.
    pub qp_status: u32,
    /// Safe input u* of (43).
    pub u: [f64; 3],
    /// Nominal input u_n of (25).
    pub u_nominal: [f64; 3],
    /// Estimates after this tick's update (16).
    pub chi: [f64; 3],
    pub zeta: [f64; 3],
    /// Disturbance estimate Θ̂ of (10).
    pub theta_hat: [f64; 3],
    /// Wall time spent in the QP solver, µs.
    pub solve_us: f64,
    pub active_rows: u32,
    pub rows: u32,
    /// Bits of [`command_flags`].
    pub flags: u32,
    /// The CPU the agent computed this tick on, plus one (0: not known):
    /// lets the lockstep plant spin instead of yield while every agent still
    /// computing is on another core (`runtime::wait::others_only`).
    pub cpu: u32,
    /// Wall time of the whole controller step in the agent, ns.
    pub step_ns: u64,
    /// CLOCK_MONOTONIC when the step ended, just before the estimate and
    /// this command were sent (a realtime plant reads its commands only at
    /// the deadline: the round trip ends at this stamp).
    pub sent_ns: u64,
}

/// Bits of [`CommandMsg::flags`].
pub mod command_flags {
    /// At least one graph neighbour was silent this tick (its estimate
    /// missing or older than `runtime.neighbour_stale_ticks`):
    /// trajectory.csv status `stale`.
    pub const STALE: u32 = 1;
}

/// Codes of [`ControlMsg::kind`].
pub mod control {
    /// Stop: the run is over (or was stopped); agents exit cleanly.
    pub const STOP: u32 = 1;
}

/// Plant → agents lifecycle message, on `<run>/control`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::ControlMsg.v1")]
pub struct ControlMsg {
    /// One of [`control`]'s codes.
    pub kind: u32,
    pub _reserved: u32,
    /// Last tick the plant published.
    pub tick: u64,
}

/// Codes of [`LinkFaultMsg::kind`].
pub mod link_kind {
    pub const DELAY: u32 = 0;
    pub const DROP: u32 = 1;
    pub const PARTITION: u32 = 2;
}

/// A live link fault (`orchestrator delay|drop|partition RUN ...`), plant →
/// agents on `<run>/faults`: the receiver `to` applies it in its inbox
/// (`swarm::inbox::Inbox::add_fault`) to the estimates sent by `from` at
/// ticks in `[start_tick, end_tick)`. The plant publishes it before the
/// world of `start_tick`, so the fault acts from a tick boundary.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::LinkFaultMsg.v1")]
pub struct LinkFaultMsg {
    /// [`link_kind`] code.
    pub kind: u32,
    pub _reserved: u32,
    /// The directed link `from → to` (0-based followers).
    pub from: u32,
    pub to: u32,
    pub start_tick: u64,
    /// `u64::MAX`: to the end of the run.
    pub end_tick: u64,
    /// DELAY: extra ticks before an estimate becomes usable.
    pub delay_ticks: u64,
    /// DROP: loss probability and seed of the drop decision.
    pub probability: f64,
    pub seed: u64,
}

/// Plant → every agent on `<run>/peers`: follower `agent`'s estimate
/// publisher (the one its neighbours accept samples from). Sent for every
/// follower before world 0 and again whenever one joins after a restart.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("safeswarm::PeerMsg.v1")]
pub struct PeerMsg {
    pub agent: u32,
    pub _reserved: u32,
    /// [`crate::PortId::words`] of its estimate publisher.
    pub estimate: [u64; 2],
}

/// Codes of [`StatusMsg::kind`].
pub mod status {
    /// Every port of the agent exists and sees its peers; repeated until the
    /// agent receives world tick 0.
    pub const READY: u32 = 1;
}

/// Agent → plant readiness in the bench's Unix-socket transport
/// (`orchestrator bench`); the runtime learns readiness from the
/// orchestrator instead ([`crate::trust`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("safeswarm::StatusMsg.v1")]
pub struct StatusMsg {
    /// One of [`status`]'s codes.
    pub kind: u32,
    pub agent: u32,
    pub pid: u32,
    /// 1 if the agent subscribed to the leader service.
    pub leader: u32,
    /// Number of valid entries in `neighbours`.
    pub n_neighbours: u32,
    pub _reserved: u32,
    /// Followers whose estimate service this agent subscribed to.
    pub neighbours: [u32; MAX_FOLLOWERS],
}

impl Default for StatusMsg {
    fn default() -> Self {
        Self {
            kind: 0,
            agent: 0,
            pid: 0,
            leader: 0,
            n_neighbours: 0,
            _reserved: 0,
            neighbours: [0; MAX_FOLLOWERS],
        }
    }
}

impl StatusMsg {
    /// The valid neighbour entries.
    pub fn neighbours(&self) -> &[u32] {
        &self.neighbours[..(self.n_neighbours as usize).min(MAX_FOLLOWERS)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;

    #[test]
    fn type_names_are_explicit_and_distinct() {
        let names = unsafe {
            [
                <WorldMsg as ZeroCopySend>::type_name(),
                <LeaderMsg as ZeroCopySend>::type_name(),
                <EstimateMsg as ZeroCopySend>::type_name(),
                <CommandMsg as ZeroCopySend>::type_name(),
                <ControlMsg as ZeroCopySend>::type_name(),
                <LinkFaultMsg as ZeroCopySend>::type_name(),
                <StatusMsg as ZeroCopySend>::type_name(),
                <PeerMsg as ZeroCopySend>::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("safeswarm::"), "{n}");
        }
        let mut sorted = names.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), names.len());
    }

    #[test]
    fn estimate_framing_orders_world_ticks() {
        let mut e = EstimateMsg::default();
        e.set_world_tick(41);
        assert!(e.answers_before(42));
        assert!(!e.answers_before(41));
        assert!(!e.answers_before(40));
        // A receiver at world 42 stops at the estimate of world 41 (or later).
        assert!(e.sent_at_or_after(41) && e.sent_at_or_after(40));
        assert!(!e.sent_at_or_after(42));
        e.set_world_tick(u32::MAX as u64);
        assert!(e.answers_before(u32::MAX as u64 + 1), "wraps");
    }

    #[test]
    fn leader_reader_stops_at_the_tick_and_holds_a_newer_one() {
        let at = |tick| LeaderMsg {
            tick,
            ..Default::default()
        };
        let mut queue: std::collections::VecDeque<LeaderMsg> = [3, 4, 5, 7].map(at).into();
        let mut calls = 0;
        let mut r = LeaderReader::default();
        let mut got = Vec::new();
        let mut read = |r: &mut LeaderReader, k, got: &mut Vec<u64>, calls: &mut u32| {
            r.read::<()>(
                k,
                || {
                    *calls += 1;
                    Ok(queue.pop_front())
                },
                |l| got.push(l.tick),
            )
        };
        read(&mut r, 4, &mut got, &mut calls).unwrap();
        assert_eq!((got.as_slice(), calls), (&[3, 4][..], 2), "stops at tick 4");
        read(&mut r, 6, &mut got, &mut calls).unwrap();
        assert_eq!(got, [3, 4, 5], "7 is held back");
        read(&mut r, 6, &mut got, &mut calls).unwrap();
        assert_eq!((got.len(), calls), (3, 4), "held: no receive");
        read(&mut r, 7, &mut got, &mut calls).unwrap();
        assert_eq!(*got.last().unwrap(), 7);
    }

    #[test]
    fn counts_are_clamped() {
        let mut w = WorldMsg {
            n_followers: 1000,
            ..Default::default()
        };
        assert_eq!(w.followers().len(), MAX_FOLLOWERS);
        w.n_followers = 3;
        assert_eq!(w.followers().len(), 3);
        let s = StatusMsg {
            n_neighbours: 70,
            ..Default::default()
        };
        assert_eq!(s.neighbours().len(), MAX_FOLLOWERS);
    }

    #[test]
    fn qp_code_round_trip() {
        for c in [
            QpCode::Disabled,
            QpCode::Skipped,
            QpCode::Solved,
            QpCode::Relaxed,
            QpCode::Failed,
            QpCode::Projected,
        ] {
            assert_eq!(QpCode::try_from(c as u32), Ok(c));
        }
        assert_eq!(QpCode::try_from(17), Err(17));
    }
}
