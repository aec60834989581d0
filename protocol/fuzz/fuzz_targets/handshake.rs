//! The key agreement and the tags (protocol version 5) with keys and alterations chosen by
//! the fuzzer, checking properties, not just "no panic":
//!
//! - a genuine handshake always finishes, with or without each identity, and both ends hold
//!   the same two keys, one per direction and not equal;
//! - a Welcome with any byte altered, or handed to another Hello's handshake, or checked
//!   against another pinned robot key, never yields session keys;
//! - bytes sealed with one direction's key verify under that key and no other, and never
//!   once a byte is altered or the payload shortened; a sealed Command decodes with the tag
//!   that verifies.
//!
//! Input: four 32-byte secrets (master ephemeral, slave ephemeral, robot identity, operator
//! identity), a flags byte (bit 0 the robot has an identity, bit 1 the operator has one,
//! bit 2 the master pins the robot key), then the alterations and a message's bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teleop_protocol::auth::{Identity, Initiator, Responder, KEY_LEN, TAG_LEN};
use teleop_protocol::{
    decode, decode_with_tag, encode_to_vec, Buttons, Command, Hello, PublicKey, Role, SessionId,
    SessionTag, Verdict, Welcome,
};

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

fn welcome() -> Welcome {
    Welcome {
        role: Role::Slave,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0".into(),
        verdict: Verdict::Accepted,
        joints: vec![],
        session: SessionId([3; 16]),
        session_tag: SessionTag(9),
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: PublicKey::NONE,
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    }
}

/// A position in `0..len` and a non-zero XOR mask from the next three input bytes.
fn alteration(bytes: &[u8], len: usize) -> (usize, u8) {
    let at = usize::from(bytes[0]) | usize::from(bytes[1]) << 8;
    (at % len, bytes[2].max(1))
}

fuzz_target!(|bytes: &[u8]| {
    const SECRETS: usize = 4 * KEY_LEN;
    if bytes.len() < SECRETS + 1 + 6 {
        return;
    }
    let secret = |i: usize| -> [u8; KEY_LEN] {
        bytes[i * KEY_LEN..(i + 1) * KEY_LEN]
            .try_into()
            .expect("32 bytes")
    };
    let flags = bytes[SECRETS];
    let (welcome_change, rest) = bytes[SECRETS + 1..].split_at(3);
    let (message_change, message) = rest.split_at(3);
    let robot = Identity::from_secret(secret(2));
    let operator = Identity::from_secret(secret(3));
    let with_robot = flags & 1 != 0;
    let with_operator = flags & 2 != 0;
    let pin = (flags & 4 != 0).then(|| {
        if with_robot {
            robot.public()
        } else {
            // A pin where the slave has no identity: refused below.
            operator.public()
        }
    });

    let init = Initiator::with_ephemeral(
        hello(),
        with_operator.then(|| operator.clone()),
        pin,
        secret(0),
    )
    .expect("the Hello encodes");
    let sent: Hello = decode(init.hello_bytes()).expect("the Hello as sent decodes");
    let responder = Responder::with_ephemeral(with_robot.then_some(&robot), secret(1));
    // X25519 secrets are clamped: every public key made from one has full order.
    responder
        .check_hello(&sent)
        .expect("a genuine Hello's keys");
    let (welcome_bytes, slave_keys) = responder
        .accept(init.hello_bytes(), &sent, welcome())
        .expect("a genuine Hello is answered");
    let finished = init.finish(&welcome_bytes);
    if pin.is_some() && !with_robot {
        assert!(
            finished.is_err(),
            "a pinned key accepted a Welcome without it"
        );
        return;
    }
    let (_, master_keys) = finished.expect("a genuine Welcome finishes the handshake");
    assert_eq!(
        master_keys, slave_keys,
        "the two ends derived different keys"
    );
    assert_ne!(
        master_keys.master_to_slave, master_keys.slave_to_master,
        "one key for both directions"
    );
    // Both ends name the holder's liveliness token alike, as one key segment.
    let session = SessionId(*b"fuzzed session!!");
    let name = master_keys.presence_name(&session);
    assert_eq!(name, slave_keys.presence_name(&session));
    assert!(name.len() == 32 && name.bytes().all(|b| b.is_ascii_hexdigit()));

    // The Welcome altered anywhere: refused (the tag covers every byte, the tag itself too).
    let (at, mask) = alteration(welcome_change, welcome_bytes.len());
    let mut altered = welcome_bytes.clone();
    altered[at] ^= mask;
    assert!(
        init.finish(&altered).is_err(),
        "a Welcome altered at byte {at} gave session keys"
    );
    // Shortened: refused.
    let cut = usize::from(welcome_change[0]) % welcome_bytes.len();
    assert!(init.finish(&welcome_bytes[..cut]).is_err());
    // Another Hello's handshake (another ephemeral secret: byte 1 is outside X25519's
    // clamping, so the scalar differs) cannot finish with this Welcome.
    let mut other_secret = secret(0);
    other_secret[1] ^= 1;
    let other = Initiator::with_ephemeral(
        hello(),
        with_operator.then(|| operator.clone()),
        pin,
        other_secret,
    )
    .unwrap();
    assert!(
        other.finish(&welcome_bytes).is_err(),
        "a Welcome finished another Hello's handshake"
    );
    // Another pinned key (the operator's, when the fuzzer made it differ): refused.
    if with_robot && operator.public() != robot.public() {
        let wrong = Initiator::with_ephemeral(
            hello(),
            with_operator.then(|| operator.clone()),
            Some(operator.public()),
            secret(0),
        )
        .unwrap();
        assert!(wrong.finish(&welcome_bytes).is_err());
    }

    // Tags: the message's bytes sealed master → slave.
    let mut sealed = message.to_vec();
    sealed.extend_from_slice(&[0; TAG_LEN]);
    master_keys.master_to_slave.seal(&mut sealed);
    assert!(slave_keys.master_to_slave.verify(&sealed));
    assert!(
        !slave_keys.slave_to_master.verify(&sealed),
        "a tag verified under the other direction's key"
    );
    let (at, mask) = alteration(message_change, sealed.len());
    let mut altered = sealed.clone();
    altered[at] ^= mask;
    assert!(
        !slave_keys.master_to_slave.verify(&altered),
        "a payload altered at byte {at} verified"
    );
    let cut = usize::from(message_change[0]) % sealed.len();
    assert!(!slave_keys.master_to_slave.verify(&sealed[..cut]));

    // A real Command, its sequence number from the input, sealed as the master sends it.
    let seq = message
        .iter()
        .take(8)
        .fold(0u64, |s, b| s << 8 | u64::from(*b));
    let mut command = encode_to_vec(&Command {
        seq,
        sent_ns: seq,
        buttons: Buttons {
            operator_present: flags & 8 != 0,
            clutch: flags & 16 != 0,
        },
        ..Command::default()
    })
    .expect("a default command encodes");
    master_keys.master_to_slave.seal(&mut command);
    let (decoded, tag) = decode_with_tag::<Command>(&command).expect("a sealed command decodes");
    assert_eq!(decoded.seq, seq);
    assert_eq!(tag[..], command[command.len() - TAG_LEN..]);
    assert!(slave_keys.master_to_slave.verify(&command));
    let (at, mask) = alteration(message_change, command.len());
    command[at] ^= mask;
    assert!(!slave_keys.master_to_slave.verify(&command));
});
