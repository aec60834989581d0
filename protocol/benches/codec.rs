//! Encode and decode of the control messages (target: ≤ 200 ns each), with postcard's own
//! serde path as the baseline arm.
use core::f64::consts::FRAC_1_SQRT_2;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use teleop_protocol::{
    decode, encode, Buttons, Command, CommandCounters, ControlMode, EnergyReport, FaultCode, Pose,
    SessionId, SessionTag, SlaveMode, State, WireMessage,
};

fn command() -> Command {
    Command {
        session: SessionId([0xa5; 16]),
        seq: 1_234_567,
        sent_ns: 98_765_432_100,
        mode: ControlMode::TaskSpace,
        pose: Pose {
            position_m: [0.61, 0.23, 0.12],
            orientation_wxyz: [FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2, 0.0],
        },
        omni_angles_rad: [0.1, 0.5, -0.3, 0.2, -0.1, 0.05],
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 4,
        energy: EnergyReport {
            input_j: 0.0123,
            output_j: 0.0045,
            granted_j: 0.0,
        },
        coupling_n_per_m: 12.5,
    }
}

fn state() -> State {
    State {
        session_tag: SessionTag(0x1234_5678_9abc),
        seq: 1_234_000,
        echo_seq: 1_234_567,
        echo_sent_ns: 98_765_432_100,
        slave_recv_ns: 55_000_000_000,
        slave_sent_ns: 55_000_100_000,
        q_rad: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0],
        qd_rad_s: [0.01, -0.02, 0.0, 0.03, 0.0, 0.1, 0.0],
        ee_pose: Pose {
            position_m: [0.6, 0.25, 0.1],
            orientation_wxyz: [0.0, 1.0, 0.0, 0.0],
        },
        position_error_m: [0.001, -0.002, 0.0005],
        tracking_error_m: 0.002_29,
        mode: SlaveMode::Engaged,
        fault: FaultCode::None,
        counters: CommandCounters {
            stale: 3,
            reordered: 1,
            invalid: 0,
            foreign: 0,
        },
        energy: EnergyReport {
            input_j: 0.0067,
            output_j: 0.0012,
            granted_j: 0.0,
        },
    }
}

fn bench_message<M: WireMessage + serde::Serialize + serde::de::DeserializeOwned>(
    c: &mut Criterion,
    name: &str,
    msg: M,
) {
    let mut buf = [0u8; 256];
    let bytes = encode(&msg, &mut buf).unwrap().to_vec();
    c.bench_function(&format!("encode {name}"), |b| {
        b.iter(|| encode(black_box(&msg), &mut buf).unwrap().len())
    });
    c.bench_function(&format!("decode {name}"), |b| {
        b.iter(|| decode::<M>(black_box(&bytes)).unwrap())
    });
    // Baseline: postcard's serde path on the same struct (no header, no checks).
    let mut pbuf = [0u8; 256];
    let pbytes = postcard::to_slice(&msg, &mut pbuf).unwrap().to_vec();
    c.bench_function(&format!("postcard baseline encode {name}"), |b| {
        b.iter(|| {
            postcard::to_slice(black_box(&msg), &mut pbuf)
                .unwrap()
                .len()
        })
    });
    c.bench_function(&format!("postcard baseline decode {name}"), |b| {
        b.iter(|| postcard::from_bytes::<M>(black_box(&pbytes)).unwrap())
    });
}

fn codec(c: &mut Criterion) {
    bench_message(c, "Command", command());
    bench_message(c, "State", state());
}

criterion_group!(benches, codec);
criterion_main!(benches);
