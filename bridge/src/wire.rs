//! The iceoryx2 messages as Zenoh payloads: their bytes as they are in
//! shared memory. Both ends run the same build (the join refuses another
//! version), so the layout is the same; a payload of another length is
//! refused.

use ipc_types::{CommandMsg, ControlMsg, EstimateMsg, LeaderMsg, LinkFaultMsg, PeerMsg, WorldMsg};

/// A `repr(C)` message of plain data (integers and f64, for which every
/// bit pattern is a valid value).
///
/// # Safety
/// Implement only for `repr(C)` types made of integers, floats and arrays
/// of them.
pub(crate) unsafe trait Wire: Copy + Default + std::fmt::Debug + 'static {
    /// The message's bytes.
    fn bytes(&self) -> &[u8] {
        // SAFETY: plain data of `size_of::<Self>()` bytes (trait contract).
        unsafe { std::slice::from_raw_parts((self as *const Self).cast::<u8>(), size_of::<Self>()) }
    }

    /// The message of `bytes`, if they have the message's length.
    fn from_bytes(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != size_of::<Self>() {
            return None;
        }
        let mut m = Self::default();
        // SAFETY: every bit pattern is a valid `Self` (trait contract); the
        // lengths are equal and the regions do not overlap.
        unsafe {
            std::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                (&mut m as *mut Self).cast::<u8>(),
                bytes.len(),
            );
        }
        Some(m)
    }

    /// The sender's send stamp (its host's CLOCK_MONOTONIC, ns) that
    /// receivers compare with their own clock, if the message has one.
    /// On Zenoh it is the message's age when its host's bridge put it
    /// ([`Wire::to_age`]); the receiving bridge makes it a stamp of its
    /// own clock again ([`Wire::restamp_from_age`]).
    fn stamp(&mut self) -> Option<&mut u64> {
        None
    }

    /// Going out at `now_ns`: the stamp becomes the age.
    fn to_age(&mut self, now_ns: u64) {
        if let Some(s) = self.stamp() {
            *s = now_ns.saturating_sub(*s);
        }
    }

    /// Arrived at `at_ns` after `flight_ns` in flight: the age becomes a
    /// stamp of this host's clock, as if sent here that long ago.
    fn restamp_from_age(&mut self, at_ns: u64, flight_ns: u64) {
        if let Some(s) = self.stamp() {
            *s = at_ns.saturating_sub(*s).saturating_sub(flight_ns);
        }
    }
}

// SAFETY: each is `repr(C)` plain data (see `ipc_types::messages`).
unsafe impl Wire for WorldMsg {
    fn stamp(&mut self) -> Option<&mut u64> {
        Some(&mut self.published_ns)
    }
}
unsafe impl Wire for LeaderMsg {}
unsafe impl Wire for ControlMsg {}
unsafe impl Wire for LinkFaultMsg {}
unsafe impl Wire for EstimateMsg {
    fn stamp(&mut self) -> Option<&mut u64> {
        Some(&mut self.sent_ns)
    }
}
unsafe impl Wire for CommandMsg {
    fn stamp(&mut self) -> Option<&mut u64> {
        Some(&mut self.sent_ns)
    }
}
unsafe impl Wire for PeerMsg {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_survives_its_bytes_and_a_short_payload_is_refused() {
        let c = CommandMsg {
            tick: 42,
            agent: 3,
            ..Default::default()
        };
        let back = CommandMsg::from_bytes(c.bytes()).expect("same length");
        assert_eq!(back, c);
        assert!(CommandMsg::from_bytes(&c.bytes()[1..]).is_none());
        let mut w = WorldMsg {
            tick: 7,
            n_followers: 2,
            ..Default::default()
        };
        w.followers[1].p = [1.5, -2.0, 3.25];
        assert_eq!(WorldMsg::from_bytes(w.bytes()), Some(w));
    }

    #[test]
    fn a_stamp_crosses_as_its_age_and_lands_as_a_stamp_of_the_receiver() {
        // Sent at 1_000 on its host, put by the bridge at 1_300 (age 300),
        // delivered on another host at 50_000 after 200 in flight.
        let mut e = EstimateMsg {
            sent_ns: 1_000,
            ..Default::default()
        };
        e.to_age(1_300);
        assert_eq!(e.sent_ns, 300);
        e.restamp_from_age(50_000, 200);
        // A receiver reading it at 50_100 sees 600: 300 + 200 + 100.
        assert_eq!(50_100 - e.sent_ns, 600);
        // A world and a command cross the same way; a leader has no stamp.
        let mut w = WorldMsg {
            published_ns: 1_000,
            ..Default::default()
        };
        w.to_age(1_050);
        w.restamp_from_age(9_000, 100);
        assert_eq!(w.published_ns, 8_850);
        let mut c = CommandMsg {
            sent_ns: 7,
            ..Default::default()
        };
        c.to_age(100);
        assert_eq!(c.sent_ns, 93);
        let mut l = LeaderMsg {
            tick: 3,
            ..Default::default()
        };
        let before = l;
        l.to_age(100);
        assert_eq!(l, before);
    }
}
