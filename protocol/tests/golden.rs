//! Golden vectors: the committed bytes of one sample of every message type.
//!
//! `encode(sample)` must equal the committed bytes and `decode(bytes)` must equal the sample.
//! Changing the bytes of an existing protocol version fails this test; a new protocol version
//! adds new files and keeps the old ones decoding or rejected with the version error (see
//! `v1_vectors_are_rejected_by_name`: every `v1_*.hex` stays and is refused).
//!
//! The files are hex, 16 bytes a line. `TELEOP_BLESS=1 cargo test -p teleop-protocol --test
//! golden` writes missing files; it never overwrites an existing one.

use std::path::PathBuf;
use teleop_protocol::auth::{Identity, Initiator, Responder};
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

const SESSION: SessionId = SessionId([
    0x5e, 0x55, 0x10, 0x4e, 0x01, 0x23, 0x45, 0x67, 0x89, 0xab, 0xcd, 0xef, 0xfe, 0xdc, 0xba, 0x98,
]);
const TAG: SessionTag = SessionTag(0x7a6);

fn command() -> Command {
    Command {
        session: SESSION,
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
        energy: EnergyReport {
            input_j: 0.015625,
            output_j: 0.0078125,
            granted_j: 0.00390625,
        },
        coupling_n_per_m: 12.5,
    }
}

fn state() -> State {
    State {
        session_tag: TAG,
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
            foreign: 5,
            unauthenticated: 5,
        },
        energy: EnergyReport {
            input_j: 0.03125,
            output_j: 0.001953125,
            granted_j: 0.0009765625,
        },
        clearance: ClearanceReport {
            code: ClearanceCode::Slowed,
            gap_m: 0.0625,
            closeness: 0.75,
            away: [0.0, -0.6, 0.8],
        },
    }
}

fn hello() -> Hello {
    Hello {
        role: Role::Master,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "0.1.0".into(),
        software_name: "teleop-master".into(),
        zid: "a1b2c3".into(),
        // Filled in by the initiator from the secrets below.
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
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
        session: SESSION,
        session_tag: TAG,
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: PublicKey::NONE,
        // Filled in by the responder.
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    }
}

/// The four secrets of the golden handshake (X25519 scalars as given; X25519 clamps them).
const OPERATOR_SECRET: [u8; 32] = [0x11; 32];
const ROBOT_SECRET: [u8; 32] = [0x22; 32];
const MASTER_EPHEMERAL_SECRET: [u8; 32] = [0x33; 32];
const SLAVE_EPHEMERAL_SECRET: [u8; 32] = [0x44; 32];

/// The golden handshake: the Hello's and the accepted Welcome's payloads and both keys.
struct Golden {
    hello: Vec<u8>,
    welcome: Vec<u8>,
    keys: SessionKeys,
}

fn handshake() -> Golden {
    let operator = Identity::from_secret(OPERATOR_SECRET);
    let robot = Identity::from_secret(ROBOT_SECRET);
    let initiator = Initiator::with_ephemeral(
        hello(),
        Some(operator),
        Some(robot.public()),
        MASTER_EPHEMERAL_SECRET,
    )
    .unwrap();
    let responder = Responder::with_ephemeral(Some(&robot), SLAVE_EPHEMERAL_SECRET);
    let sent = decode::<Hello>(initiator.hello_bytes()).unwrap();
    let (welcome, slave_keys) = responder
        .accept(initiator.hello_bytes(), &sent, welcome())
        .unwrap();
    let (_, master_keys) = initiator.finish(&welcome).unwrap();
    assert_eq!(master_keys, slave_keys, "both ends agree");
    Golden {
        hello: initiator.hello_bytes().to_vec(),
        welcome,
        keys: master_keys,
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The keys and secrets of the golden handshake as `name = hex` lines.
fn handshake_text(g: &Golden) -> String {
    let public = |s: [u8; 32]| Identity::from_secret(s).public().0;
    let lines = [
        ("operator_secret", OPERATOR_SECRET),
        ("operator_public", public(OPERATOR_SECRET)),
        ("robot_secret", ROBOT_SECRET),
        ("robot_public", public(ROBOT_SECRET)),
        ("master_ephemeral_secret", MASTER_EPHEMERAL_SECRET),
        ("master_ephemeral_public", public(MASTER_EPHEMERAL_SECRET)),
        ("slave_ephemeral_secret", SLAVE_EPHEMERAL_SECRET),
        ("slave_ephemeral_public", public(SLAVE_EPHEMERAL_SECRET)),
        ("master_to_slave_key", *g.keys.master_to_slave.as_bytes()),
        ("slave_to_master_key", *g.keys.slave_to_master.as_bytes()),
    ];
    let mut out = String::from(
        "# The golden handshake of protocol version 6 (PROTOCOL.md section 6.2).\n\
         # v6_hello.hex and v6_welcome.hex are its two payloads; the sealed v6_*.hex\n\
         # vectors are tagged with the keys below (Command, Probe, Release: master_to_slave;\n\
         # State, ProbeReply, Welcome: slave_to_master).\n",
    );
    for (name, value) in lines {
        out.push_str(&format!("{name} = {}\n", hex(&value)));
    }
    out.push_str(&format!(
        "# The master's liveliness token for the Welcome's session is\n\
         # alive/master/<presence_name> (PROTOCOL.md section 6.4).\n\
         presence_name = {}\n",
        g.keys.presence_name(&SESSION)
    ));
    out
}

/// Checks (and with `TELEOP_BLESS`, writes) a file of exactly these bytes.
fn check_bytes(file: &str, bytes: &[u8]) {
    let path = vectors_dir().join(file);
    if !path.exists() && std::env::var_os("TELEOP_BLESS").is_some() {
        std::fs::write(&path, to_hex(bytes)).unwrap();
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("golden vector {} missing ({e})", path.display()));
    assert_eq!(
        to_hex(bytes),
        to_hex(&from_hex(&text)),
        "the bytes of {file}"
    );
}

/// A sealed message: the committed bytes are `sample` encoded and tagged with `key`, they
/// decode to `sample`, and the tag verifies.
fn check_sealed<M>(file: &str, sample: &M, key: &MacKey)
where
    M: WireMessage + PartialEq + core::fmt::Debug,
{
    let mut bytes = encode_to_vec(sample).unwrap();
    key.seal(&mut bytes);
    check_bytes(file, &bytes);
    assert_eq!(&decode::<M>(&bytes).unwrap(), sample, "decode of {file}");
    assert!(key.verify(&bytes), "the tag of {file}");
}

#[test]
fn v6_handshake() {
    let g = handshake();
    check_bytes("v6_hello.hex", &g.hello);
    check_bytes("v6_welcome.hex", &g.welcome);
    let path = vectors_dir().join("v6_handshake.txt");
    let text = handshake_text(&g);
    if !path.exists() && std::env::var_os("TELEOP_BLESS").is_some() {
        std::fs::write(&path, &text).unwrap();
    }
    assert_eq!(
        std::fs::read_to_string(&path).expect("v6_handshake.txt"),
        text,
        "the keys of the golden handshake"
    );
    // The slave's side, from the committed Hello alone, gives the committed Welcome.
    let robot = Identity::from_secret(ROBOT_SECRET);
    let sent = decode::<Hello>(&g.hello).unwrap();
    assert_eq!(
        sent.identity_key,
        Identity::from_secret(OPERATOR_SECRET).public()
    );
    let (again, _) = Responder::with_ephemeral(Some(&robot), SLAVE_EPHEMERAL_SECRET)
        .accept(&g.hello, &sent, welcome())
        .unwrap();
    assert_eq!(again, g.welcome);
}

#[test]
fn v6_command() {
    check_sealed(
        "v6_command.hex",
        &command(),
        &handshake().keys.master_to_slave,
    );
}

#[test]
fn v6_state() {
    check_sealed("v6_state.hex", &state(), &handshake().keys.slave_to_master);
}

#[test]
fn v6_welcome_busy() {
    // A refusal carries no keys of a session and a zero tag; it names the holder.
    let busy = Welcome {
        verdict: Verdict::Busy,
        session: SessionId::NONE,
        session_tag: SessionTag::NONE,
        holder_software: "teleop-master".into(),
        holder_zid: "a1b2c3".into(),
        holder_key: Identity::from_secret(OPERATOR_SECRET).public(),
        identity_key: Identity::from_secret(ROBOT_SECRET).public(),
        ..welcome()
    };
    let bytes = encode_to_vec(&busy).unwrap();
    check_bytes("v6_welcome_busy.hex", &bytes);
    assert_eq!(decode::<Welcome>(&bytes).unwrap(), busy);
}

#[test]
fn v6_probe() {
    check_sealed(
        "v6_probe.hex",
        &Probe {
            session: SESSION,
            seq: 7,
            sent_ns: 1_000_000,
        },
        &handshake().keys.master_to_slave,
    );
}

#[test]
fn v6_probe_reply() {
    check_sealed(
        "v6_probe_reply.hex",
        &ProbeReply {
            session_tag: TAG,
            seq: 7,
            echo_sent_ns: 1_000_000,
            recv_ns: 2_000_000,
            sent_ns: 2_000_500,
        },
        &handshake().keys.slave_to_master,
    );
}

#[test]
fn v6_release() {
    check_sealed(
        "v6_release.hex",
        &Release { session: SESSION },
        &handshake().keys.master_to_slave,
    );
}

#[test]
fn v6_tags_refuse_a_flipped_bit_and_the_other_direction() {
    let g = handshake();
    let mut bytes = encode_to_vec(&command()).unwrap();
    g.keys.master_to_slave.seal(&mut bytes);
    assert!(
        !g.keys.slave_to_master.verify(&bytes),
        "a key per direction"
    );
    let mut flipped = bytes.clone();
    flipped[20] ^= 0x01;
    assert!(!g.keys.master_to_slave.verify(&flipped));
}

#[test]
fn v6_command_bytes_by_hand() {
    // The first bytes spelled out, as PROTOCOL.md documents them.
    let bytes = encode_to_vec(&command()).unwrap();
    let body = bytes.len() - 16;
    assert_eq!(bytes[0], 0x06, "version 6");
    assert_eq!(bytes[1], 0x00, "kind Command");
    assert_eq!(&bytes[2..18], &SESSION.0, "session, 16 bytes as is");
    assert_eq!(&bytes[18..20], &[0xe8, 0x07], "seq 1000 as LEB128");
    assert_eq!(
        &bytes[20..24],
        &[0x95, 0x9a, 0xef, 0x3a],
        "sent_ns 123456789"
    );
    assert_eq!(bytes[24], 0x00, "mode TaskSpace");
    assert_eq!(&bytes[25..33], &0.6f64.to_le_bytes(), "position_m[0]");
    assert_eq!(
        &bytes[body - 16..body - 12],
        &0.015625f32.to_le_bytes(),
        "energy.input_j"
    );
    assert_eq!(
        &bytes[body - 8..body - 4],
        &0.00390625f32.to_le_bytes(),
        "energy.granted_j"
    );
    assert_eq!(
        &bytes[body - 4..body],
        &12.5f32.to_le_bytes(),
        "coupling_n_per_m, the last field"
    );
    assert_eq!(&bytes[body..], &[0; 16], "the tag, zero until sealed");
    assert_eq!(bytes.len(), 2 + 16 + 2 + 4 + 1 + 56 + 48 + 2 + 1 + 16 + 16);
}

/// Every message of the older versions, as committed: this peer refuses each by name,
/// whatever the kind, before reading the body.
#[test]
fn v1_vectors_are_rejected_by_name() {
    older_vectors_are_rejected_by_name(
        1,
        &[
            "v1_command.hex",
            "v1_state.hex",
            "v1_hello.hex",
            "v1_welcome.hex",
            "v1_probe.hex",
            "v1_probe_reply.hex",
        ],
    );
}

#[test]
fn v2_vectors_are_rejected_by_name() {
    older_vectors_are_rejected_by_name(
        2,
        &[
            "v2_command.hex",
            "v2_state.hex",
            "v2_hello.hex",
            "v2_welcome.hex",
            "v2_welcome_busy.hex",
            "v2_probe.hex",
            "v2_probe_reply.hex",
            "v2_release.hex",
        ],
    );
}

#[test]
fn v3_vectors_are_rejected_by_name() {
    older_vectors_are_rejected_by_name(
        3,
        &[
            "v3_command.hex",
            "v3_state.hex",
            "v3_hello.hex",
            "v3_welcome.hex",
            "v3_welcome_busy.hex",
            "v3_probe.hex",
            "v3_probe_reply.hex",
            "v3_release.hex",
        ],
    );
}

#[test]
fn v4_vectors_are_rejected_by_name() {
    older_vectors_are_rejected_by_name(
        4,
        &[
            "v4_command.hex",
            "v4_state.hex",
            "v4_hello.hex",
            "v4_welcome.hex",
            "v4_welcome_busy.hex",
            "v4_probe.hex",
            "v4_probe_reply.hex",
            "v4_release.hex",
        ],
    );
}

#[test]
fn v5_vectors_are_rejected_by_name() {
    older_vectors_are_rejected_by_name(
        5,
        &[
            "v5_command.hex",
            "v5_state.hex",
            "v5_hello.hex",
            "v5_welcome.hex",
            "v5_welcome_busy.hex",
            "v5_probe.hex",
            "v5_probe_reply.hex",
            "v5_release.hex",
        ],
    );
}

fn older_vectors_are_rejected_by_name(version: u16, files: &[&str]) {
    for file in files {
        let bytes = from_hex(&std::fs::read_to_string(vectors_dir().join(file)).unwrap());
        let expected = Err(DecodeError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: version,
        });
        assert_eq!(decode::<Command>(&bytes).map(|_| ()), expected, "{file}");
        assert_eq!(decode::<State>(&bytes).map(|_| ()), expected, "{file}");
        assert_eq!(decode::<Hello>(&bytes).map(|_| ()), expected, "{file}");
        assert_eq!(decode::<Welcome>(&bytes).map(|_| ()), expected, "{file}");
        assert_eq!(decode::<Probe>(&bytes).map(|_| ()), expected, "{file}");
        assert_eq!(decode::<Release>(&bytes).map(|_| ()), expected, "{file}");
    }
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
