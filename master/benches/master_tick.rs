//! Master tick compute time (target ≤ 5 µs): the pure controller step while engaged with a
//! fresh slave state every tick, the full servo tick (mailboxes, telemetry, statistics), and
//! the mapping chain alone as a baseline.

use std::sync::Arc;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use teleop_kinematics::omni::{dh_to_raw, OmniCalibration};
use teleop_master::control::{ControlConfig, ControlInput, Controller, DesiredVariant};
use teleop_master::device::{DeviceButtons, DeviceSample, ServoCallback};
use teleop_master::servo::HapticServo;
use teleop_master::shared::Shared;
use teleop_protocol::common::SlaveMode;
use teleop_protocol::link::Received;
use teleop_protocol::slave_to_master::State;

const Q: [f64; 6] = [0.1, 0.7, 0.1, 0.2, -0.1, 0.3];

fn sample(q: [f64; 6], b1: bool) -> DeviceSample {
    let raw = dh_to_raw(&q, &OmniCalibration::default());
    DeviceSample {
        joints_rad: raw.joints_rad,
        gimbal_rad: raw.gimbal_rad,
        buttons: DeviceButtons {
            button1: b1,
            button2: false,
        },
        calibrated: true,
    }
}

fn engaged_controller(desired: DesiredVariant) -> (Controller, u64) {
    let mut cfg = ControlConfig::default();
    cfg.force.desired = desired;
    let mut c = Controller::new(cfg, Some(3.3)).unwrap();
    let mut now = 1_000_000;
    for b in [false, true] {
        now += 1_000_000;
        c.step(&ControlInput {
            sample: sample(Q, b),
            state: None,
            peer_ready: true,
            peer_session: 0,
            now_ns: now,
        });
    }
    (c, now)
}

fn state_for(seq: u64, sent_ns: u64) -> State {
    let mut s = State {
        seq,
        echo_seq: seq,
        echo_sent_ns: sent_ns,
        mode: SlaveMode::Engaged,
        ..State::default()
    };
    s.set_position_error_m([0.004, -0.002, 0.001]);
    s
}

fn bench(c: &mut Criterion) {
    for desired in [DesiredVariant::Echoed, DesiredVariant::Current] {
        let (mut ctl, mut now) = engaged_controller(desired);
        let mut version = 0;
        let mut last_seq = 2;
        let mut k = 0u64;
        c.bench_function(
            &format!("controller_step_engaged_{}", desired.as_str()),
            |b| {
                b.iter(|| {
                    now += 1_000_000;
                    version += 1;
                    k += 1;
                    let mut q = Q;
                    q[0] += 1e-4 * ((k % 100) as f64);
                    let out = ctl.step(&ControlInput {
                        sample: sample(q, true),
                        state: Some((version, state_for(last_seq, now - 2_000_000))),
                        peer_ready: true,
                        peer_session: 0,
                        now_ns: now,
                    });
                    if let Some(cmd) = out.command {
                        last_seq = cmd.seq;
                    }
                    black_box(out)
                })
            },
        );
    }

    let (ctl, _) = engaged_controller(DesiredVariant::Echoed);
    c.bench_function("baseline_mapping_chain_only", |b| {
        b.iter(|| black_box(ctl.map_sample(black_box(&sample(Q, true)))))
    });

    let (ctl, mut now) = engaged_controller(DesiredVariant::Echoed);
    let shared = Arc::new(Shared::new(1_000_000));
    shared
        .peer_ready
        .store(true, std::sync::atomic::Ordering::Release);
    let net = Arc::clone(&shared);
    let mut servo = HapticServo::new(ctl, shared, teleop_protocol::time::monotonic_ns);
    let mut k = 0u64;
    c.bench_function("servo_tick_with_mailboxes", |b| {
        b.iter(|| {
            now += 1_000_000;
            k += 1;
            // The network side's store, as it happens between ticks.
            if let Some(cmd) = net.command.load() {
                net.state.store(Received {
                    msg: state_for(cmd.seq, cmd.sent_ns),
                    recv_ns: now,
                });
            }
            let mut q = Q;
            q[1] += 1e-4 * ((k % 100) as f64);
            black_box(servo.servo(&sample(q, true), now))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
