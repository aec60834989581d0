//! Unit tests of every error path of the codec.

use super::*;
use crate::auth::TAG_LEN;
use crate::common::*;
use crate::{Command, Hello, Probe, ProbeReply, Release, State, Welcome};

fn command() -> Command {
    Command {
        session: SessionId([9; 16]),
        seq: 42,
        sent_ns: 1_000_000,
        mode: ControlMode::TaskSpace,
        pose: Pose {
            position_m: [0.6, 0.2, 0.1],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        },
        omni_angles_rad: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 3,
        energy: crate::EnergyReport {
            input_j: 0.5,
            output_j: 0.25,
            granted_j: 0.0,
        },
        coupling_n_per_m: 20.0,
    }
}

fn state() -> State {
    State {
        session_tag: SessionTag(11),
        seq: 7,
        echo_seq: 42,
        echo_sent_ns: 1_000_000,
        slave_recv_ns: 5_000,
        slave_sent_ns: 6_000,
        q_rad: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0],
        qd_rad_s: [0.0; 7],
        ee_pose: Pose::IDENTITY,
        position_error_m: [0.001, 0.0, -0.002],
        tracking_error_m: 0.002_236,
        mode: SlaveMode::Engaged,
        fault: FaultCode::None,
        counters: CommandCounters {
            stale: 1,
            reordered: 2,
            invalid: 3,
            foreign: 4,
            unauthenticated: 4,
        },
        energy: crate::EnergyReport {
            input_j: 0.125,
            output_j: 0.0625,
            granted_j: 0.0,
        },
        clearance: crate::ClearanceReport {
            code: crate::ClearanceCode::Slowed,
            gap_m: 0.075,
            closeness: 0.5,
            away: [0.0, 0.6, 0.8],
        },
    }
}

fn enc<M: WireMessage>(m: &M) -> Vec<u8> {
    encode_to_vec(m).unwrap()
}

/// Offset of the body: this build's header is 2 bytes.
const BODY: usize = 2;
/// Where a command's fields after its 16-byte session start.
const CMD: usize = BODY + 16;

#[test]
fn header_is_version_then_kind() {
    let bytes = enc(&command());
    assert_eq!(
        &bytes[..2],
        &[PROTOCOL_VERSION as u8, MessageKind::Command as u8]
    );
    assert_eq!(
        decode_header(&bytes).unwrap(),
        Header {
            version: PROTOCOL_VERSION,
            kind_tag: 0
        }
    );
}

#[test]
fn empty_input_is_truncated_version() {
    assert_eq!(
        decode::<Command>(&[]),
        Err(DecodeError::Truncated {
            field: "header.version"
        })
    );
}

#[test]
fn other_version_is_rejected_before_the_body() {
    // Version 7 followed by garbage: the body is never read.
    let err = decode::<Command>(&[7, 0xff, 0xff]).unwrap_err();
    assert_eq!(
        err,
        DecodeError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: 7
        }
    );
    let text = err.to_string();
    assert!(
        text.contains("ours is 6") && text.contains("peer's is 7"),
        "{text}"
    );
    // A multi-byte version varint (300 = 0xac 0x02).
    assert_eq!(
        decode::<State>(&[0xac, 0x02]),
        Err(DecodeError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: 300
        })
    );
    // A version beyond u16 is an invalid header.
    assert!(matches!(
        decode::<State>(&[0x80, 0x80, 0x04]),
        Err(DecodeError::Invalid(ValueError::IntegerTooLarge {
            field: "header.version",
            ..
        }))
    ));
}

#[test]
fn wrong_message_kind_is_named() {
    let bytes = enc(&command());
    assert_eq!(
        decode::<State>(&bytes),
        Err(DecodeError::WrongMessage {
            expected: MessageKind::State,
            found: 0
        })
    );
    assert_eq!(
        decode::<Command>(&[PROTOCOL_VERSION as u8, 77]),
        Err(DecodeError::WrongMessage {
            expected: MessageKind::Command,
            found: 77
        })
    );
}

#[test]
fn trailing_bytes_are_rejected() {
    let mut bytes = enc(&command());
    bytes.extend_from_slice(&[0, 0]);
    assert_eq!(
        decode::<Command>(&bytes),
        Err(DecodeError::TrailingBytes {
            kind: MessageKind::Command,
            count: 2
        })
    );
}

#[test]
fn every_truncation_is_an_error_naming_a_field() {
    fn check<M: WireMessage + core::fmt::Debug>(bytes: &[u8]) {
        for n in 0..bytes.len() {
            match decode::<M>(&bytes[..n]) {
                Err(DecodeError::Truncated { field }) => assert!(!field.is_empty()),
                other => panic!("prefix of {n} bytes gave {other:?}"),
            }
        }
        decode::<M>(bytes).unwrap();
    }
    check::<Command>(&enc(&command()));
    check::<State>(&enc(&state()));
    check::<Probe>(&enc(&Probe {
        session: SessionId([1; 16]),
        seq: 300,
        sent_ns: 1 << 40,
    }));
    check::<Release>(&enc(&Release {
        session: SessionId([1; 16]),
    }));
    check::<ProbeReply>(&enc(&ProbeReply {
        session_tag: SessionTag(300),
        seq: 1,
        echo_sent_ns: 2,
        recv_ns: 3,
        sent_ns: 4,
    }));
    check::<Hello>(&enc(&hello()));
    check::<Welcome>(&enc(&welcome()));
}

#[test]
fn truncation_names_the_field() {
    let bytes = enc(&command());
    // session (16 bytes), seq=42 (1 byte), sent_ns=1e6 (3 bytes), mode (1 byte): the pose
    // starts at CMD + 5.
    assert_eq!(
        decode::<Command>(&bytes[..CMD + 5 + 3]),
        Err(DecodeError::Truncated {
            field: "Command.pose.position_m"
        })
    );
}

#[test]
fn unknown_enum_tags_are_named() {
    let mut bytes = enc(&command());
    // Command.mode is after seq (1 byte) and sent_ns (3 bytes).
    bytes[CMD + 4] = 2;
    assert_eq!(
        decode::<Command>(&bytes),
        Err(DecodeError::UnknownTag {
            field: "Command.mode",
            tag: 2
        })
    );

    let bytes = enc(&state());
    let n = bytes.len();
    // The tail is mode, fault, five one-byte counters, the energy (3 × f32), the clearance
    // (a one-byte code and 5 × f32), then the tag.
    let n = n - TAG_LEN - 12 - 21;
    let mut b = bytes.clone();
    b[n - 7] = 4;
    assert_eq!(
        decode::<State>(&b),
        Err(DecodeError::UnknownTag {
            field: "State.mode",
            tag: 4
        })
    );
    let mut b = bytes.clone();
    b[n - 6] = 10;
    assert_eq!(
        decode::<State>(&b),
        Err(DecodeError::UnknownTag {
            field: "State.fault",
            tag: 10
        })
    );

    let mut b = enc(&hello());
    b[BODY] = 2;
    assert_eq!(
        decode::<Hello>(&b),
        Err(DecodeError::UnknownTag {
            field: "Hello.role",
            tag: 2
        })
    );
    let mut b = enc(&welcome());
    b[BODY] = 9;
    assert_eq!(
        decode::<Welcome>(&b),
        Err(DecodeError::UnknownTag {
            field: "Welcome.role",
            tag: 9
        })
    );
}

#[test]
fn bad_bool_is_named() {
    let mut bytes = enc(&command());
    let n = bytes.len();
    // The tail is operator_present, clutch, engage_epoch (1 byte), then energy and coupling
    // (4 × f32).
    bytes[n - TAG_LEN - 16 - 3] = 2;
    assert_eq!(
        decode::<Command>(&bytes),
        Err(DecodeError::BadBool {
            field: "Command.buttons.operator_present",
            byte: 2
        })
    );
}

#[test]
fn non_canonical_and_overlong_varints_are_rejected() {
    // seq = 0 written as two bytes 0x80 0x00.
    let mut bytes = enc(&Probe {
        seq: 0,
        sent_ns: 5,
        ..Probe::default()
    });
    bytes.splice(BODY + 16..BODY + 17, [0x80, 0x00]);
    assert_eq!(
        decode::<Probe>(&bytes),
        Err(DecodeError::BadVarint { field: "Probe.seq" })
    );
    // Eleven continuation bytes.
    let mut bytes = vec![PROTOCOL_VERSION as u8, MessageKind::Probe as u8];
    bytes.extend_from_slice(&[0; 16]);
    bytes.extend_from_slice(&[0xff; 10]);
    bytes.push(0x01);
    assert_eq!(
        decode::<Probe>(&bytes),
        Err(DecodeError::BadVarint { field: "Probe.seq" })
    );
    // The 10th byte may only carry the top bit of a u64.
    let mut bytes = vec![PROTOCOL_VERSION as u8, MessageKind::Probe as u8];
    bytes.extend_from_slice(&[0; 16]);
    bytes.extend_from_slice(&[0xff; 9]);
    bytes.push(0x02);
    assert_eq!(
        decode::<Probe>(&bytes),
        Err(DecodeError::BadVarint { field: "Probe.seq" })
    );
    // u64::MAX itself round-trips.
    let p = Probe {
        session: SessionId([0xff; 16]),
        seq: u64::MAX,
        sent_ns: u64::MAX,
    };
    assert_eq!(decode::<Probe>(&enc(&p)).unwrap(), p);
}

#[test]
fn integers_too_large_for_their_field_are_named() {
    // engage_epoch is a u32: write 2^32 in its place.
    let mut bytes = enc(&command());
    let tail = bytes.split_off(bytes.len() - TAG_LEN - 16);
    bytes.pop();
    bytes.extend_from_slice(&[0x80, 0x80, 0x80, 0x80, 0x10]);
    bytes.extend_from_slice(&tail);
    assert_eq!(
        decode::<Command>(&bytes),
        Err(DecodeError::Invalid(ValueError::IntegerTooLarge {
            field: "Command.engage_epoch",
            value: 1 << 32,
            max: u64::from(u32::MAX)
        }))
    );
}

#[test]
fn non_finite_floats_are_rejected_both_ways() {
    let mut c = command();
    c.omni_angles_rad[4] = f64::NAN;
    let err = encode_to_vec(&c).unwrap_err();
    assert_eq!(
        err,
        EncodeError::Invalid(ValueError::NonFinite {
            field: "Command.omni_angles_rad",
            index: Some(4)
        })
    );
    assert!(err.to_string().contains("Command.omni_angles_rad[4]"));

    // Put +inf into position_m[1] of valid bytes.
    let mut bytes = enc(&command());
    let at = CMD + 5 + 8;
    bytes[at..at + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
    assert_eq!(
        decode::<Command>(&bytes),
        Err(DecodeError::Invalid(ValueError::NonFinite {
            field: "Command.pose.position_m",
            index: Some(1)
        }))
    );

    let mut s = state();
    s.qd_rad_s[6] = f32::NEG_INFINITY;
    assert_eq!(
        encode_to_vec(&s).unwrap_err(),
        EncodeError::Invalid(ValueError::NonFinite {
            field: "State.qd_rad_s",
            index: Some(6)
        })
    );
    let mut s = state();
    s.tracking_error_m = f32::NAN;
    assert!(matches!(
        encode_to_vec(&s),
        Err(EncodeError::Invalid(ValueError::NonFinite {
            field: "State.tracking_error_m",
            index: None
        }))
    ));
}

#[test]
fn out_of_range_values_are_rejected_both_ways() {
    let mut c = command();
    c.pose.orientation_wxyz = [0.5, 0.0, 0.0, 0.0];
    assert!(matches!(
        encode_to_vec(&c),
        Err(EncodeError::Invalid(ValueError::OutOfRange {
            field: "Command.pose.orientation_wxyz",
            index: None,
            ..
        }))
    ));
    let mut c = command();
    c.pose.position_m[2] = 1e3;
    assert!(matches!(
        encode_to_vec(&c),
        Err(EncodeError::Invalid(ValueError::OutOfRange {
            field: "Command.pose.position_m",
            index: Some(2),
            ..
        }))
    ));
    // A non-unit quaternion in otherwise valid bytes.
    let mut bytes = enc(&command());
    let at = CMD + 5 + 24;
    bytes[at..at + 8].copy_from_slice(&2.0f64.to_le_bytes());
    let err = decode::<Command>(&bytes).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::Invalid(ValueError::OutOfRange {
                field: "Command.pose.orientation_wxyz",
                ..
            })
        ),
        "{err:?}"
    );
    let mut s = state();
    s.q_rad[0] = 20.0;
    assert!(matches!(
        encode_to_vec(&s),
        Err(EncodeError::Invalid(ValueError::OutOfRange {
            field: "State.q_rad",
            index: Some(0),
            ..
        }))
    ));
    let mut s = state();
    s.tracking_error_m = -1.0;
    assert!(matches!(
        encode_to_vec(&s),
        Err(EncodeError::Invalid(ValueError::OutOfRange {
            field: "State.tracking_error_m",
            ..
        }))
    ));
    let mut w = welcome();
    w.joints[1].upper_rad = w.joints[1].lower_rad - 0.1;
    assert!(matches!(
        encode_to_vec(&w),
        Err(EncodeError::Invalid(ValueError::OutOfRange {
            field: "Welcome.joints.upper_rad",
            index: Some(1),
            ..
        }))
    ));
}

fn hello() -> Hello {
    Hello {
        role: Role::Master,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0.1.0".into(),
        software_name: "teleop-master".into(),
        zid: "a1b2".into(),
        ephemeral_key: crate::PublicKey([0x11; 32]),
        identity_key: crate::PublicKey::NONE,
    }
}

fn welcome() -> Welcome {
    Welcome {
        role: Role::Slave,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0.1.0".into(),
        verdict: Verdict::Accepted,
        joints: vec![
            JointInfo {
                name: "left_s0".into(),
                lower_rad: -1.70168,
                upper_rad: 1.70168,
                max_velocity_rad_s: 1.5,
            },
            JointInfo {
                name: "left_s1".into(),
                lower_rad: -2.147,
                upper_rad: 1.047,
                max_velocity_rad_s: 1.5,
            },
        ],
        session: SessionId([3; 16]),
        session_tag: SessionTag(77),
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: crate::PublicKey::NONE,
        ephemeral_key: crate::PublicKey([0x22; 32]),
        identity_key: crate::PublicKey([0x33; 32]),
    }
}

#[test]
fn strings_and_lists_have_limits_and_must_be_utf8() {
    let mut h = hello();
    h.robot = "r".repeat(MAX_NAME_LEN + 1);
    assert_eq!(
        encode_to_vec(&h).unwrap_err(),
        EncodeError::Invalid(ValueError::TooLong {
            field: "Hello.robot",
            len: (MAX_NAME_LEN + 1) as u64,
            max: MAX_NAME_LEN
        })
    );
    let mut w = welcome();
    w.joints = vec![w.joints[0].clone(); MAX_JOINTS + 1];
    assert!(matches!(
        encode_to_vec(&w),
        Err(EncodeError::Invalid(ValueError::TooLong {
            field: "Welcome.joints",
            ..
        }))
    ));
    // A huge length prefix is rejected before anything is allocated.
    let bytes = [
        PROTOCOL_VERSION as u8,
        MessageKind::Hello as u8,
        0,
        0xff,
        0xff,
        0xff,
        0xff,
        0x0f,
    ];
    assert!(matches!(
        decode::<Hello>(&bytes),
        Err(DecodeError::Invalid(ValueError::TooLong {
            field: "Hello.robot",
            ..
        }))
    ));
    // Invalid UTF-8 in `robot`.
    let mut b = enc(&hello());
    b[BODY + 2] = 0xff;
    assert_eq!(
        decode::<Hello>(&b),
        Err(DecodeError::BadUtf8 {
            field: "Hello.robot"
        })
    );
}

#[test]
fn small_buffers_are_an_error_not_a_panic() {
    let c = command();
    let full = enc(&c);
    for n in 0..full.len() {
        let mut buf = vec![0u8; n];
        assert!(matches!(
            encode(&c, &mut buf),
            Err(EncodeError::BufferTooSmall { capacity, .. }) if capacity == n
        ));
    }
    let mut buf = vec![0u8; full.len()];
    assert_eq!(encode(&c, &mut buf).unwrap(), &full[..]);
}

// The buffer bounds themselves (with the longest header a version may have, and the tag)
// fit the publisher's 320-byte stack buffer (checked at compile time): one small datagram
// each, whatever the values.
const _: () = assert!(Command::MAX_ENCODED_LEN <= 320 && State::MAX_ENCODED_LEN <= 320);

#[test]
fn worst_case_sizes_fit_the_budget() {
    let mut c = command();
    c.seq = u64::MAX;
    c.sent_ns = u64::MAX;
    c.engage_epoch = u32::MAX;
    let n = enc(&c).len();
    assert!(n <= 182, "Command worst case {n} bytes");
    assert!(n <= Command::MAX_ENCODED_LEN);
    let mut s = state();
    s.seq = u64::MAX;
    s.echo_seq = u64::MAX;
    s.echo_sent_ns = u64::MAX;
    s.slave_recv_ns = u64::MAX;
    s.slave_sent_ns = u64::MAX;
    s.fault = FaultCode::Internal;
    s.counters = CommandCounters {
        stale: u32::MAX,
        reordered: u32::MAX,
        invalid: u32::MAX,
        foreign: u32::MAX,
        unauthenticated: u32::MAX,
    };
    s.session_tag = SessionTag(u64::MAX);
    let n = enc(&s).len();
    assert!(n <= 266, "State worst case {n} bytes");
    assert!(n <= State::MAX_ENCODED_LEN);
    let mut w = welcome();
    w.robot = "r".repeat(MAX_NAME_LEN);
    w.arm = "a".repeat(MAX_NAME_LEN);
    w.software_version = "v".repeat(MAX_NAME_LEN);
    w.joints = vec![
        JointInfo {
            name: "j".repeat(MAX_NAME_LEN),
            ..w.joints[0].clone()
        };
        MAX_JOINTS
    ];
    assert!(enc(&w).len() <= Welcome::MAX_ENCODED_LEN);
}

#[test]
fn round_trips_of_fixed_samples() {
    assert_eq!(decode::<Command>(&enc(&command())).unwrap(), command());
    assert_eq!(decode::<State>(&enc(&state())).unwrap(), state());
    assert_eq!(decode::<Hello>(&enc(&hello())).unwrap(), hello());
    assert_eq!(decode::<Welcome>(&enc(&welcome())).unwrap(), welcome());
}

#[test]
fn every_fault_code_sits_at_its_wire_tag() {
    for (i, c) in FaultCode::ALL.into_iter().enumerate() {
        assert_eq!(c as usize, i, "{c:?}");
    }
}

#[test]
fn energy_sums_must_be_finite_and_non_negative_on_both_sides() {
    let mut c = command();
    c.energy.input_j = -1e-3;
    assert!(matches!(
        encode_to_vec(&c),
        Err(EncodeError::Invalid(ValueError::OutOfRange {
            field: "Command.energy.input_j",
            ..
        }))
    ));
    c.energy.input_j = f32::NAN;
    assert!(matches!(
        encode_to_vec(&c),
        Err(EncodeError::Invalid(ValueError::NonFinite {
            field: "Command.energy.input_j",
            ..
        }))
    ));
    let mut c = command();
    c.coupling_n_per_m = -1.0;
    assert!(encode_to_vec(&c).is_err());
    // A peer that writes a negative output anyway is refused by name on decode.
    let mut s = state();
    let mut bytes = enc(&s);
    let at = bytes.len() - TAG_LEN - 21 - 8;
    bytes[at..at + 4].copy_from_slice(&(-0.5f32).to_le_bytes());
    assert!(matches!(
        decode::<State>(&bytes),
        Err(DecodeError::Invalid(ValueError::OutOfRange {
            field: "State.energy.output_j",
            ..
        }))
    ));
    // And a negative grant, the last energy field (the clearance follows it).
    let mut bytes = enc(&s);
    let at = bytes.len() - TAG_LEN - 21 - 4;
    bytes[at..at + 4].copy_from_slice(&(-0.5f32).to_le_bytes());
    assert!(matches!(
        decode::<State>(&bytes),
        Err(DecodeError::Invalid(ValueError::OutOfRange {
            field: "State.energy.granted_j",
            ..
        }))
    ));
    s.energy.output_j = 1.0e7;
    assert!(encode_to_vec(&s).is_err(), "above MAX_ENERGY_J");
    let mut c = command();
    c.energy.granted_j = f32::INFINITY;
    assert!(matches!(
        encode_to_vec(&c),
        Err(EncodeError::Invalid(ValueError::NonFinite {
            field: "Command.energy.granted_j",
            ..
        }))
    ));
}

#[test]
fn a_clearance_report_out_of_range_is_refused_by_name() {
    let s = state();
    // The clearance is the last field before the tag: code, gap_m, closeness, away.
    let bytes = enc(&s);
    let at = bytes.len() - TAG_LEN - 21;
    let mut b = bytes.clone();
    b[at] = 6;
    assert_eq!(
        decode::<State>(&b),
        Err(DecodeError::UnknownTag {
            field: "State.clearance.code",
            tag: 6
        })
    );
    let mut b = bytes.clone();
    b[at + 5..at + 9].copy_from_slice(&1.5f32.to_le_bytes());
    assert!(matches!(
        decode::<State>(&b),
        Err(DecodeError::Invalid(ValueError::OutOfRange {
            field: "State.clearance.closeness",
            ..
        }))
    ));
    let mut b = bytes;
    b[at + 1..at + 5].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(matches!(
        decode::<State>(&b),
        Err(DecodeError::Invalid(ValueError::NonFinite {
            field: "State.clearance.gap_m",
            ..
        }))
    ));
}
