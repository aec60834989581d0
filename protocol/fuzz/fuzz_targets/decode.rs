//! Feeds arbitrary bytes to `decode` of every message type and checks properties, not just
//! "no panic": whatever decodes re-encodes to exactly the same bytes (the encoding is
//! canonical and the decoder accepts only what the encoder may produce), and a payload is
//! never accepted as two different message types.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teleop_protocol::codec::{decode_header, WireMessage};
use teleop_protocol::{
    decode, encode_to_vec, Command, DecodeError, Hello, Probe, ProbeReply, Release, State,
    Welcome, PROTOCOL_VERSION,
};

fn check<M: WireMessage + PartialEq + core::fmt::Debug>(bytes: &[u8]) -> bool {
    match decode::<M>(bytes) {
        Ok(msg) => {
            let again = encode_to_vec(&msg).expect("a decoded message must encode");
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
});
