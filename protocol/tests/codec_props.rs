//! Property tests of the codec: random messages round-trip and match postcard's bytes;
//! random bytes, truncations and bit flips never panic and never decode into an invalid value.

use proptest::prelude::*;
use teleop_protocol::auth::TAG_LEN;
use teleop_protocol::codec::{decode_header, MessageKind, MAX_JOINTS, MAX_NAME_LEN};
use teleop_protocol::*;

fn unit_quaternion() -> impl Strategy<Value = [f64; 4]> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
        .prop_filter("not near zero", |(w, x, y, z)| {
            w * w + x * x + y * y + z * z > 0.01
        })
        .prop_map(|(w, x, y, z)| {
            let n = (w * w + x * x + y * y + z * z).sqrt();
            [w / n, x / n, y / n, z / n]
        })
}

fn pose() -> impl Strategy<Value = Pose> {
    (prop::array::uniform3(-5.0f64..5.0), unit_quaternion()).prop_map(|(p, q)| Pose {
        position_m: p,
        orientation_wxyz: q,
    })
}

fn command() -> impl Strategy<Value = Command> {
    (
        any::<u64>(),
        any::<u64>(),
        prop_oneof![Just(ControlMode::TaskSpace), Just(ControlMode::JointSpace)],
        pose(),
        prop::array::uniform6(-6.0f64..6.0),
        any::<(bool, bool)>(),
        (any::<u32>(), any::<[u8; 16]>()),
        energy(),
        0.0f32..5000.0,
    )
        .prop_map(
            |(seq, sent_ns, mode, pose, q, (op, cl), (epoch, session), energy, k)| Command {
                session: SessionId(session),
                seq,
                sent_ns,
                mode,
                pose,
                omni_angles_rad: q,
                buttons: Buttons {
                    operator_present: op,
                    clutch: cl,
                },
                engage_epoch: epoch,
                energy,
                coupling_n_per_m: k,
            },
        )
}

fn energy() -> impl Strategy<Value = EnergyReport> {
    (0.0f32..1.0e3, 0.0f32..1.0e3, 0.0f32..1.0e3).prop_map(|(input_j, output_j, granted_j)| {
        EnergyReport {
            input_j,
            output_j,
            granted_j,
        }
    })
}

fn slave_mode() -> impl Strategy<Value = SlaveMode> {
    prop_oneof![
        Just(SlaveMode::Disabled),
        Just(SlaveMode::Holding),
        Just(SlaveMode::Engaged),
        Just(SlaveMode::Fault)
    ]
}

fn fault() -> impl Strategy<Value = FaultCode> {
    prop::sample::select(FaultCode::ALL.to_vec())
}

fn clearance() -> impl Strategy<Value = ClearanceReport> {
    (
        prop::sample::select(ClearanceCode::ALL.to_vec()),
        -1.0f64..20.0,
        -0.5f64..1.5,
        prop::array::uniform3(-2.0f64..2.0),
    )
        .prop_map(|(code, gap_m, closeness, away)| {
            ClearanceReport::new(code, gap_m, closeness, away)
        })
}

fn state() -> impl Strategy<Value = State> {
    (
        prop::array::uniform5(any::<u64>()),
        prop::array::uniform7(-6.0f32..6.0),
        prop::array::uniform7(-50.0f32..50.0),
        pose(),
        prop::array::uniform3(-1.0f32..1.0),
        0.0f32..2.0,
        slave_mode(),
        fault(),
        (prop::array::uniform4(any::<u32>()), any::<u64>(), energy()),
        clearance(),
    )
        .prop_map(
            |(t, q, qd, ee, err, track, mode, fault, (c, tag, energy), clearance)| State {
                session_tag: SessionTag(tag),
                seq: t[0],
                echo_seq: t[1],
                echo_sent_ns: t[2],
                slave_recv_ns: t[3],
                slave_sent_ns: t[4],
                q_rad: q,
                qd_rad_s: qd,
                ee_pose: ee,
                position_error_m: err,
                tracking_error_m: track,
                mode,
                fault,
                counters: CommandCounters {
                    stale: c[0],
                    reordered: c[1],
                    invalid: c[2],
                    foreign: c[3],
                    unauthenticated: c[0] ^ c[3],
                },
                energy,
                clearance,
            },
        )
}

fn name() -> impl Strategy<Value = String> {
    prop::collection::vec(any::<char>(), 0..12)
        .prop_map(|v| v.into_iter().collect::<String>())
        .prop_filter("fits", |s| s.len() <= MAX_NAME_LEN)
}

fn role() -> impl Strategy<Value = Role> {
    prop_oneof![Just(Role::Master), Just(Role::Slave)]
}

fn key() -> impl Strategy<Value = PublicKey> {
    prop_oneof![Just(PublicKey::NONE), any::<[u8; 32]>().prop_map(PublicKey)]
}

fn hello() -> impl Strategy<Value = Hello> {
    (role(), name(), name(), name(), name(), name(), key(), key()).prop_map(
        |(role, robot, arm, software_version, software_name, zid, e, i)| Hello {
            role,
            robot,
            arm,
            software_version,
            software_name,
            zid,
            ephemeral_key: e,
            identity_key: i,
        },
    )
}

fn welcome() -> impl Strategy<Value = Welcome> {
    let joint =
        (name(), -3.0f64..0.0, 0.0f64..3.0, 0.0f64..10.0).prop_map(|(n, lo, hi, v)| JointInfo {
            name: n,
            lower_rad: lo,
            upper_rad: hi,
            max_velocity_rad_s: v,
        });
    (
        role(),
        name(),
        name(),
        name(),
        prop::sample::select(vec![
            Verdict::Accepted,
            Verdict::VersionMismatch,
            Verdict::WrongRole,
            Verdict::WrongRobot,
            Verdict::WrongArm,
            Verdict::Malformed,
            Verdict::Busy,
            Verdict::Unauthorized,
        ]),
        prop::collection::vec(joint, 0..=MAX_JOINTS),
        (any::<[u8; 16]>(), any::<u64>(), name(), name()),
        (key(), key(), key()),
    )
        .prop_map(
            |(
                role,
                robot,
                arm,
                software_version,
                verdict,
                joints,
                (id, tag, hs, hz),
                (holder_key, ephemeral_key, identity_key),
            )| Welcome {
                role,
                robot,
                arm,
                software_version,
                verdict,
                joints,
                session: SessionId(id),
                session_tag: SessionTag(tag),
                holder_software: hs,
                holder_zid: hz,
                holder_key,
                ephemeral_key,
                identity_key,
            },
        )
}

/// Encodes with our codec and checks the body against postcard's own serde encoding.
fn check_round_trip<M>(msg: &M) -> Result<(), TestCaseError>
where
    M: WireMessage + serde::Serialize + PartialEq + core::fmt::Debug,
{
    let bytes = encode_to_vec(msg).unwrap();
    prop_assert!(bytes.len() <= M::MAX_ENCODED_LEN);
    let back = decode::<M>(&bytes).unwrap();
    prop_assert_eq!(&back, msg);
    // The same bytes as postcard's encoding of (version, kind, message), then the zero tag
    // of a sealed kind.
    let mut pbuf = vec![0u8; 4096];
    let expected = postcard::to_slice(&(PROTOCOL_VERSION, M::KIND as u32, msg), &mut pbuf).unwrap();
    let body = bytes.len() - if M::SEALED { TAG_LEN } else { 0 };
    prop_assert_eq!(&bytes[..body], &expected[..]);
    prop_assert!(bytes[body..].iter().all(|b| *b == 0));
    Ok(())
}

/// Decodes arbitrary bytes as `M`; a success must re-encode to exactly the same bytes (the
/// encoding is canonical, and everything decoded passes the encoder's checks).
fn check_bytes<M: WireMessage + PartialEq + core::fmt::Debug>(
    bytes: &[u8],
) -> Result<(), TestCaseError> {
    if let Ok((msg, tag)) = decode_with_tag::<M>(bytes) {
        // The tag is opaque to the codec: put the received one back.
        let mut again = encode_to_vec(&msg).unwrap();
        if M::SEALED {
            let at = again.len() - TAG_LEN;
            again[at..].copy_from_slice(&tag);
        }
        prop_assert_eq!(&again[..], bytes);
    }
    Ok(())
}

fn check_all(bytes: &[u8]) -> Result<(), TestCaseError> {
    let _ = decode_header(bytes);
    check_bytes::<Command>(bytes)?;
    check_bytes::<State>(bytes)?;
    check_bytes::<Hello>(bytes)?;
    check_bytes::<Welcome>(bytes)?;
    check_bytes::<Probe>(bytes)?;
    check_bytes::<ProbeReply>(bytes)?;
    check_bytes::<Release>(bytes)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn command_round_trips(c in command()) { check_round_trip(&c)?; }

    #[test]
    fn state_round_trips(s in state()) { check_round_trip(&s)?; }

    #[test]
    fn hello_round_trips(h in hello()) { check_round_trip(&h)?; }

    #[test]
    fn welcome_round_trips(w in welcome()) { check_round_trip(&w)?; }

    #[test]
    fn probes_round_trip(
        seq in any::<u64>(),
        t in prop::array::uniform4(any::<u64>()),
        id in any::<[u8; 16]>(),
    ) {
        let session = SessionId(id);
        check_round_trip(&Probe { session, seq, sent_ns: t[0] })?;
        check_round_trip(&ProbeReply {
            session_tag: SessionTag(t[3]),
            seq,
            echo_sent_ns: t[0],
            recv_ns: t[1],
            sent_ns: t[2],
        })?;
        check_round_trip(&Release { session })?;
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        check_all(&bytes)?;
    }

    #[test]
    fn random_bodies_behind_a_valid_header_never_panic(
        kind in 0u8..6,
        body in prop::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = vec![PROTOCOL_VERSION as u8, kind];
        bytes.extend_from_slice(&body);
        check_all(&bytes)?;
    }

    #[test]
    fn truncated_and_flipped_commands_never_panic(
        c in command(),
        cut in any::<prop::sample::Index>(),
        flip in any::<prop::sample::Index>(),
        bit in 0u8..8,
    ) {
        let bytes = encode_to_vec(&c).unwrap();
        let n = cut.index(bytes.len());
        prop_assert!(decode::<Command>(&bytes[..n]).is_err());
        let mut flipped = bytes.clone();
        flipped[flip.index(bytes.len())] ^= 1 << bit;
        check_all(&flipped)?;
    }

    #[test]
    fn truncated_and_flipped_states_never_panic(
        s in state(),
        cut in any::<prop::sample::Index>(),
        flip in any::<prop::sample::Index>(),
        bit in 0u8..8,
    ) {
        let bytes = encode_to_vec(&s).unwrap();
        let n = cut.index(bytes.len());
        prop_assert!(decode::<State>(&bytes[..n]).is_err());
        let mut flipped = bytes.clone();
        flipped[flip.index(bytes.len())] ^= 1 << bit;
        check_all(&flipped)?;
    }
}

#[test]
fn message_kinds_have_distinct_tags() {
    let tags = [
        Command::KIND,
        State::KIND,
        Hello::KIND,
        Welcome::KIND,
        Probe::KIND,
        ProbeReply::KIND,
        Release::KIND,
        SiblingState::KIND,
    ]
    .map(|k| k as u32);
    for (i, t) in tags.iter().enumerate() {
        assert_eq!(MessageKind::from_tag(*t).map(|k| k as u32), Some(*t));
        assert!(!tags[..i].contains(t));
    }
    assert_eq!(MessageKind::from_tag(8), None);
}
