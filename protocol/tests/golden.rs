//! Golden vectors: the committed bytes of one sample of every message type.
//!
//! `encode(sample)` must equal the committed bytes and `decode(bytes)` must equal the sample.
//! Changing the bytes of an existing protocol version fails this test; a new protocol version
//! adds new files and keeps the old ones decoding or rejected with the version error (see
//! `old_versions_are_rejected_by_name`).
//!
//! The files are hex, 16 bytes a line. `TELEOP_BLESS=1 cargo test -p teleop-protocol --test
//! golden` writes missing files; it never overwrites an existing one.

use std::path::PathBuf;
use teleop_protocol::*;

fn vectors_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/vectors")
}

fn to_hex(bytes: &[u8]) -> String {
    let mut out = String::new();
    for line in bytes.chunks(16) {
        let words: Vec<String> = line.iter().map(|b| format!("{b:02x}")).collect();
        out.push_str(&words.join(" "));
        out.push('\n');
    }
    out
}

fn from_hex(text: &str) -> Vec<u8> {
    text.split_whitespace()
        .map(|w| u8::from_str_radix(w, 16).unwrap_or_else(|_| panic!("bad hex byte {w:?}")))
        .collect()
}

fn check<M>(file: &str, sample: &M)
where
    M: WireMessage + PartialEq + core::fmt::Debug,
{
    let path = vectors_dir().join(file);
    let encoded = encode_to_vec(sample).unwrap();
    if !path.exists() && std::env::var_os("TELEOP_BLESS").is_some() {
        std::fs::write(&path, to_hex(&encoded)).unwrap();
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "golden vector {} missing ({e}); run with TELEOP_BLESS=1 once",
            path.display()
        )
    });
    let golden = from_hex(&text);
    assert_eq!(
        to_hex(&encoded),
        to_hex(&golden),
        "encode changed the bytes of {file}"
    );
    assert_eq!(&decode::<M>(&golden).unwrap(), sample, "decode of {file}");
}

fn command() -> Command {
    Command {
        seq: 1_000,
        sent_ns: 123_456_789,
        mode: ControlMode::TaskSpace,
        pose: Pose {
            position_m: [0.6, 0.25, 0.1],
            orientation_wxyz: [0.5, 0.5, -0.5, 0.5],
        },
        omni_angles_rad: [0.0, 0.5, -0.25, 0.125, 1.0, -1.5],
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 2,
    }
}

fn state() -> State {
    State {
        seq: 900,
        echo_seq: 1_000,
        echo_sent_ns: 123_456_789,
        slave_recv_ns: 5_000_000_000,
        slave_sent_ns: 5_000_250_000,
        q_rad: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0],
        qd_rad_s: [0.0, 0.125, 0.0, -0.125, 0.0, 0.0, 0.5],
        ee_pose: Pose {
            position_m: [0.75, 0.5, 0.25],
            orientation_wxyz: [0.0, 1.0, 0.0, 0.0],
        },
        position_error_m: [0.001, -0.002, 0.0],
        tracking_error_m: 0.002_236_068,
        mode: SlaveMode::Engaged,
        fault: FaultCode::None,
        counters: CommandCounters {
            stale: 3,
            reordered: 1,
            invalid: 200,
        },
    }
}

fn hello() -> Hello {
    Hello {
        role: Role::Master,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0.1.0".into(),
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
                name: "left_w2".into(),
                lower_rad: -3.059,
                upper_rad: 3.059,
                max_velocity_rad_s: 4.0,
            },
        ],
    }
}

#[test]
fn v1_command() {
    check("v1_command.hex", &command());
}

#[test]
fn v1_state() {
    check("v1_state.hex", &state());
}

#[test]
fn v1_hello() {
    check("v1_hello.hex", &hello());
}

#[test]
fn v1_welcome() {
    check("v1_welcome.hex", &welcome());
}

#[test]
fn v1_probe() {
    check(
        "v1_probe.hex",
        &Probe {
            seq: 7,
            sent_ns: 1_000_000,
        },
    );
}

#[test]
fn v1_probe_reply() {
    check(
        "v1_probe_reply.hex",
        &ProbeReply {
            seq: 7,
            echo_sent_ns: 1_000_000,
            recv_ns: 2_000_000,
            sent_ns: 2_000_500,
        },
    );
}

#[test]
fn v1_command_bytes_by_hand() {
    // The first bytes spelled out, as PROTOCOL.md documents them.
    let bytes = encode_to_vec(&command()).unwrap();
    assert_eq!(bytes[0], 0x01, "version 1");
    assert_eq!(bytes[1], 0x00, "kind Command");
    assert_eq!(&bytes[2..4], &[0xe8, 0x07], "seq 1000 as LEB128");
    assert_eq!(&bytes[4..8], &[0x95, 0x9a, 0xef, 0x3a], "sent_ns 123456789");
    assert_eq!(bytes[8], 0x00, "mode TaskSpace");
    assert_eq!(&bytes[9..17], &0.6f64.to_le_bytes(), "position_m[0]");
    assert_eq!(bytes.len(), 2 + 2 + 4 + 1 + 56 + 48 + 2 + 1);
}

#[test]
fn old_versions_are_rejected_by_name() {
    // Version 0 never existed on the wire; a payload claiming it must be refused by name.
    let mut bytes = encode_to_vec(&command()).unwrap();
    bytes[0] = 0;
    assert_eq!(
        decode::<Command>(&bytes),
        Err(DecodeError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: 0
        })
    );
}
