//! The recorded channels' schemas and messages, byte for byte, against the golden file
//! `tests/golden/schemas.json`.
//!
//! Why: the Foxglove viewer and the LeRobot exporter read recordings by these schemas and
//! field names, and the structs that declare them are shared by writers and readers; a change
//! to how they are declared (a macro, a generic reader form) must leave what a recording
//! holds as it was. Each entry is a schema's name, the schema exactly as the writer stores it
//! (`serde_json::to_vec` of the value) and one message exactly as the writer serialises it.
//! A deliberate change of a schema or message regenerates the file:
//! `TELEOP_UPDATE_GOLDEN=1 cargo test -p teleop-record --test schemas`, and the diff shows
//! what changed.

use serde_json::Value;
use teleop_protocol::{Command, ControlMode, EnergyReport, Pose, SlaveMode, State};
use teleop_record::messages::{
    CommandRecord, DeviceRecord, EngagementName, EngagementRecord, ForceRecord, LinkRecord,
    SlaveStatsRecord, SlaveTickRecord, StateRecord, StateRecordOwned,
};
use teleop_record::schema::Recordable;

const GOLDEN: &str = "tests/golden/schemas.json";

/// One channel's schema name, schema bytes and example message bytes, as the writer makes them.
fn entry<T: Recordable>(value: T) -> Value {
    let schema = String::from_utf8(serde_json::to_vec(&T::json_schema()).unwrap()).unwrap();
    let message = String::from_utf8(serde_json::to_vec(&value).unwrap()).unwrap();
    serde_json::json!({ "name": T::SCHEMA_NAME, "schema": schema, "message": message })
}

fn command() -> Command {
    Command {
        seq: 42,
        sent_ns: 1_234_567_890,
        mode: ControlMode::TaskSpace,
        pose: Pose {
            position_m: [0.6, 0.2, 0.1],
            orientation_wxyz: [0.5, 0.5, -0.5, 0.5],
        },
        omni_angles_rad: [0.1, -0.2, 0.3, -0.4, 0.5, -0.6],
        engage_epoch: 3,
        energy: EnergyReport {
            input_j: 0.5,
            output_j: 0.25,
            granted_j: 0.125,
        },
        coupling_n_per_m: 120.0,
        ..Command::default()
    }
}

fn state() -> State {
    State {
        seq: 7,
        echo_seq: 42,
        echo_sent_ns: 1_234_567_890,
        slave_recv_ns: 55_000_000,
        slave_sent_ns: 55_500_000,
        q_rad: [0.1, -0.5, 0.2, 1.0, -0.3, 0.7, 0.05],
        qd_rad_s: [0.01, 0.0, -0.02, 0.0, 0.03, 0.0, -0.04],
        ee_pose: Pose {
            position_m: [0.61, 0.19, 0.11],
            orientation_wxyz: [0.5, 0.5, -0.5, 0.5],
        },
        position_error_m: [0.001, -0.002, 0.0005],
        tracking_error_m: 0.0023,
        mode: SlaveMode::Engaged,
        energy: EnergyReport {
            input_j: 0.125,
            output_j: 2.0,
            granted_j: 0.75,
        },
        ..State::default()
    }
}

fn entries() -> Value {
    let mut c = command();
    c.buttons.operator_present = true;
    Value::Array(vec![
        entry(CommandRecord::from(&c)),
        entry(StateRecord::from(&state())),
        entry(ForceRecord {
            force_n: [0.5, -0.25, 1.0],
            norm_n: 1.146,
            gain: 0.8,
            damping_n_s_per_m: 2.0,
            rtt_s: 0.012,
            state_age_s: -1.0,
            observed_energy_j: 0.01,
            injected_damping_n_s_per_m: 0.5,
            passivity_active: true,
        }),
        entry(DeviceRecord {
            joints_rad: [0.1, 0.2, 0.3],
            gimbal_rad: [-0.1, -0.2, -0.3],
            button1: true,
            button2: false,
            calibrated: true,
        }),
        entry(EngagementRecord {
            engagement: EngagementName::Clutched,
            engage_epoch: 2,
            peer_ready: true,
        }),
        entry(LinkRecord {
            ready: true,
            handshakes: 1,
            commands_sent: 2,
            states_received: 3,
            states_lost: 4,
            states_reordered: 5,
            rtt_p50_ms: 0.3,
            rtt_p99_ms: 1.0,
            network_rtt_p50_ms: 0.2,
            network_rtt_p99_ms: 0.9,
        }),
        entry(SlaveTickRecord {
            period_ns: 2_000_000,
            new_command: true,
            echo_seq: 4,
            has_target: true,
            target_rad: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7],
        }),
        entry(SlaveStatsRecord {
            ticks: 1,
            period_p50_us: 2000.0,
            period_p99_us: 2100.0,
            period_max_us: 2500.0,
            commands_accepted: 1,
            commands_filtered: 6,
            decode_errors: 7,
            master_alive: true,
        }),
    ])
}

#[test]
fn every_schema_and_message_is_as_the_golden_file_has_it() {
    let now = serde_json::to_string_pretty(&entries()).unwrap() + "\n";
    if std::env::var_os("TELEOP_UPDATE_GOLDEN").is_some() {
        std::fs::create_dir_all("tests/golden").unwrap();
        std::fs::write(GOLDEN, &now).unwrap();
        return;
    }
    let golden = std::fs::read_to_string(GOLDEN).unwrap();
    let (now_v, golden_v): (Vec<Value>, Vec<Value>) = (
        serde_json::from_str(&now).unwrap(),
        serde_json::from_str(&golden).unwrap(),
    );
    assert_eq!(now_v.len(), golden_v.len(), "the channels recorded");
    for (n, g) in now_v.iter().zip(&golden_v) {
        assert_eq!(n["name"], g["name"]);
        assert_eq!(n["schema"], g["schema"], "{}: schema bytes", g["name"]);
        assert_eq!(n["message"], g["message"], "{}: message bytes", g["name"]);
    }
}

/// A state reads back in its owned form with every field it was written with, and a state
/// of an older recording (no send and receive times, joints, orientation or energy) reads
/// with the defaults.
#[test]
fn a_state_reads_back_whole_and_an_older_one_with_its_defaults() {
    let written = StateRecord::from(&state());
    let json = serde_json::to_value(written).unwrap();
    let back: StateRecordOwned = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(back.seq, written.seq);
    assert_eq!(back.echo_seq, written.echo_seq);
    assert_eq!(back.echo_sent_ns, written.echo_sent_ns);
    assert_eq!(back.slave_recv_ns, written.slave_recv_ns);
    assert_eq!(back.slave_sent_ns, written.slave_sent_ns);
    assert_eq!(back.q_rad, written.q_rad);
    assert_eq!(back.ee_position_m, written.ee_position_m);
    assert_eq!(back.ee_orientation_wxyz, written.ee_orientation_wxyz);
    assert_eq!(back.position_error_m, written.position_error_m);
    assert_eq!(back.tracking_error_m, written.tracking_error_m);
    assert_eq!(back.mode, "engaged");
    assert_eq!(back.energy_input_j, written.energy_input_j);
    assert_eq!(back.energy_output_j, written.energy_output_j);
    assert_eq!(back.energy_granted_j, written.energy_granted_j);
    assert_eq!(back.target_m(), written.target_m());

    let mut old = json;
    let o = old.as_object_mut().unwrap();
    for k in [
        "slave_recv_ns",
        "slave_sent_ns",
        "q_rad",
        "qd_rad_s",
        "ee_orientation_wxyz",
        "energy_input_j",
        "energy_output_j",
        "energy_granted_j",
    ] {
        o.remove(k);
    }
    let back: StateRecordOwned = serde_json::from_value(old).unwrap();
    assert_eq!((back.slave_recv_ns, back.slave_sent_ns), (0, 0));
    assert_eq!(back.q_rad, [0.0; 7]);
    assert_eq!(back.ee_orientation_wxyz, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(
        (
            back.energy_input_j,
            back.energy_output_j,
            back.energy_granted_j
        ),
        (0.0, 0.0, 0.0)
    );
}
