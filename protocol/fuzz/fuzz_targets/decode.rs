//! Feeds arbitrary bytes to `decode` of every message type and checks properties, not just
//! "no panic": whatever decodes re-encodes to exactly the same bytes (the encoding is
//! canonical and the decoder accepts only what the encoder may produce; a sealed kind's tag
//! is opaque to the codec and put back), and a payload is never accepted as two different
//! message types. The authentication of protocol version 5 is fed the same bytes: a tag
//! check never panics and never accepts them, a decoded Hello's keys are judged without a
//! panic, and bytes handed to a handshake as its Welcome never yield session keys.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teleop_protocol::auth::{Identity, Initiator, Responder, TAG_LEN};
use teleop_protocol::codec::{decode_header, WireMessage};
use teleop_protocol::{
    decode, decode_with_tag, encode_to_vec, Command, DecodeError, Hello, MacKey, Probe, ProbeReply,
    PublicKey, Release, Role, State, Welcome, PROTOCOL_VERSION,
};

fn check<M: WireMessage + PartialEq + core::fmt::Debug>(bytes: &[u8]) -> bool {
    match decode_with_tag::<M>(bytes) {
        Ok((msg, tag)) => {
            let mut again = encode_to_vec(&msg).expect("a decoded message must encode");
            if M::SEALED {
                let at = again.len() - TAG_LEN;
                again[at..].copy_from_slice(&tag);
            }
            assert_eq!(again, bytes, "decode then encode changed the bytes");
            assert_eq!(decode::<M>(&again).unwrap(), msg);
            true
        }
        Err(DecodeError::VersionMismatch { ours, theirs }) => {
            assert_eq!(ours, PROTOCOL_VERSION);
            assert_ne!(theirs, PROTOCOL_VERSION);
            false
        }
        Err(_) => false,
    }
}

fn hello() -> Hello {
    Hello {
        role: Role::Master,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0".into(),
        software_name: "fuzz".into(),
        zid: "f".into(),
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    }
}

fuzz_target!(|bytes: &[u8]| {
    let header = decode_header(bytes);
    let accepted = [
        check::<Command>(bytes),
        check::<State>(bytes),
        check::<Hello>(bytes),
        check::<Welcome>(bytes),
        check::<Probe>(bytes),
        check::<ProbeReply>(bytes),
        check::<Release>(bytes),
    ];
    let n = accepted.iter().filter(|a| **a).count();
    assert!(n <= 1, "one payload decoded as {n} message types");
    if n == 1 {
        assert!(header.is_ok());
    }
    // No key accepts bytes it did not tag (a 2^-128 chance aside).
    assert!(!MacKey::from_bytes([0x5a; 32]).verify(bytes));
    if let Ok(h) = decode::<Hello>(bytes) {
        let robot = Identity::from_secret([7; 32]);
        let _ = Responder::with_ephemeral(Some(&robot), [9; 32]).check_hello(&h);
    }
    let init = Initiator::with_ephemeral(hello(), None, None, [3; 32]).unwrap();
    assert!(
        init.finish(bytes).is_err(),
        "made-up bytes gave session keys"
    );
});
