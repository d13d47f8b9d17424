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
}

// SAFETY: each is `repr(C)` plain data (see `ipc_types::messages`).
unsafe impl Wire for WorldMsg {}
unsafe impl Wire for LeaderMsg {}
unsafe impl Wire for ControlMsg {}
unsafe impl Wire for LinkFaultMsg {}
unsafe impl Wire for EstimateMsg {}
unsafe impl Wire for CommandMsg {}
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
}
