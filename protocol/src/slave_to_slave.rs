//! The message one slave tells the other slave of the same robot: its arm's state, for the
//! guard that keeps the two arms apart.
//!
//! Why not the `State` the masters read: a `State` is tagged with the key of its arm's
//! session, which the other slave does not hold, so it could only be read unchecked, and a
//! forged one saying "the other arm is far away" would let the guard move this arm into it.
//! A [`SiblingState`] is tagged with the robot's sibling key
//! ([`crate::auth::Identity::sibling_key`]), which only the robot's slaves can derive. And
//! it carries a wall-clock stamp, so the receiver knows its true age however it got there: a
//! recorded state replayed later is as old as it is, and the guard already treats an older
//! sibling state as the arm having moved since (at most its speed times the age), or as
//! stale beyond the configured bound.

use crate::codec::{DecodeError, EncodeError, MessageKind, Reader, WireMessage, Writer};
use crate::slave_to_master::State;

/// An arm's state for its sibling slave, on `teleop/v6/<robot>/<arm>/sibling`.
///
/// Wire body: `sent_unix_ns` varint, then the `State`'s body (its fields in their order,
/// without a second header or tag); the payload ends with the tag, made with the robot's
/// sibling key (a zero tag when the robot has no identity key).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SiblingState {
    /// When it was sent, ns since the Unix epoch on the sender's wall clock
    /// ([`crate::time::unix_ns`]).
    pub sent_unix_ns: u64,
    /// The arm's state, as its slave built it.
    pub state: State,
}

impl WireMessage for SiblingState {
    const KIND: MessageKind = MessageKind::SiblingState;
    /// A `State` (header and tag included) and the stamp's varint.
    const MAX_ENCODED_LEN: usize = State::MAX_ENCODED_LEN + 10;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        w.varint("SiblingState.sent_unix_ns", self.sent_unix_ns)?;
        self.state.encode_body(w)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let sent_unix_ns = r.varint("SiblingState.sent_unix_ns")?;
        let state = State::decode_body(r)?;
        Ok(SiblingState {
            sent_unix_ns,
            state,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::Identity;
    use crate::codec::{decode, encode};

    fn sibling_state() -> SiblingState {
        let state = State {
            seq: 7,
            q_rad: [0.1, -0.2, 0.3, 0.4, -0.5, 0.6, 0.7],
            ..State::default()
        };
        SiblingState {
            sent_unix_ns: 1_798_000_000_123_456_789,
            state,
        }
    }

    #[test]
    fn round_trips_and_fits_its_bound() {
        let msg = sibling_state();
        let mut buf = [0u8; SiblingState::MAX_ENCODED_LEN];
        let len = encode(&msg, &mut buf).unwrap().len();
        assert!(len <= SiblingState::MAX_ENCODED_LEN);
        let back = decode::<SiblingState>(&buf[..len]).unwrap();
        assert_eq!(back, msg);
        // A State's payload is not a SiblingState (the kind is checked first).
        let mut state_buf = [0u8; State::MAX_ENCODED_LEN];
        let n = encode(&msg.state, &mut state_buf).unwrap().len();
        assert!(decode::<SiblingState>(&state_buf[..n]).is_err());
    }

    #[test]
    fn only_the_robots_identity_gives_the_key_and_each_robot_has_its_own() {
        let robot = Identity::from_secret([3; 32]);
        let msg = sibling_state();
        let mut buf = [0u8; SiblingState::MAX_ENCODED_LEN];
        let len = encode(&msg, &mut buf).unwrap().len();
        let payload = &mut buf[..len];
        robot.sibling_key("baxter").seal(payload);
        assert!(robot.sibling_key("baxter").verify(payload));
        assert!(
            !robot.sibling_key("baxter2").verify(payload),
            "another robot's key"
        );
        assert!(
            !Identity::from_secret([4; 32])
                .sibling_key("baxter")
                .verify(payload),
            "another identity's key"
        );
        payload[3] ^= 1;
        assert!(
            !robot.sibling_key("baxter").verify(payload),
            "altered bytes"
        );
    }
}
