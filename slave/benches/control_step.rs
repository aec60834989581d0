//! Control-step time: one full `Controller::step` while engaged in task space (CLIK,
//! damped least squares, position and pose tasks), with the safety stages and the State
//! message; and, as a baseline, a step while holding (no CLIK).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use teleop_kinematics::clik::ClikTask;
use teleop_protocol::{Buttons, Command, ControlMode, Pose, SlaveMode};
use teleop_slave::arm::model::NEUTRAL_Q_RAD;
use teleop_slave::arm::{ArmState, JOINTS};
use teleop_slave::control::{ControlConfig, Controller, ReceivedCommand, StepInput};

const TICK_NS: u64 = 2_000_000;

fn engaged(task: ClikTask) -> (Controller, Command, ArmState, u64) {
    let mut config = ControlConfig::default();
    config.clik.task = task;
    let mut ctl = Controller::new(config);
    let arm = ArmState {
        stamp_ns: 0,
        q_rad: NEUTRAL_Q_RAD,
        qd_rad_s: [0.0; JOINTS],
        ee_pose: None,
    };
    let pose = nalgebra::Isometry3::translation(0.6, 0.8, 0.2);
    let cmd = Command {
        session: teleop_protocol::SessionId::NONE,
        seq: 1,
        sent_ns: 0,
        mode: ControlMode::TaskSpace,
        pose: Pose::from_isometry(&pose),
        omni_angles_rad: [0.0; 6],
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 1,
        energy: teleop_protocol::EnergyReport::ZERO,
        coupling_n_per_m: 0.0,
    };
    // First tick: the arm is enabled (Disabled → Holding); then the operator releases and
    // presses (a slave engages only on a press it saw after a release).
    let mut now = TICK_NS;
    ctl.step(&input(now, None, arm));
    now += TICK_NS;
    let mut released = cmd;
    released.buttons.operator_present = false;
    ctl.step(&input(now, Some(released), arm));
    now += TICK_NS;
    let mut cmd = cmd;
    cmd.seq = 2;
    ctl.step(&input(now, Some(cmd), arm));
    assert_eq!(ctl.mode(), SlaveMode::Engaged);
    (ctl, cmd, arm, now)
}

fn input(now_ns: u64, command: Option<Command>, arm: ArmState) -> StepInput {
    let command = command.map(|command| ReceivedCommand {
        command,
        recv_ns: now_ns,
    });
    StepInput::connected(now_ns, command, arm)
}

fn bench(c: &mut Criterion) {
    for (name, task) in [
        ("step_engaged_clik_position", ClikTask::Position),
        ("step_engaged_clik_pose", ClikTask::Pose),
    ] {
        let (mut ctl, mut cmd, arm, mut now) = engaged(task);
        c.bench_function(name, |b| {
            b.iter(|| {
                now += TICK_NS;
                cmd.seq += 1;
                // Sent as it arrives: a constant stamp would grow the delay floor's queue
                // until the commands went stale and the arm held mid-bench.
                cmd.sent_ns = now;
                // A moving target, so that CLIK does real work every step.
                cmd.pose.position_m[0] = 0.6 + 0.05 * ((cmd.seq % 1000) as f64 * 0.00628).sin();
                black_box(ctl.step(&input(now, Some(cmd), arm)))
            })
        });
        assert_eq!(
            ctl.mode(),
            SlaveMode::Engaged,
            "{name}: the bench left Engaged"
        );
    }
    // Baseline: holding (no CLIK), same stages and state message.
    let mut ctl = Controller::new(ControlConfig::default());
    let arm = ArmState {
        stamp_ns: 0,
        q_rad: NEUTRAL_Q_RAD,
        qd_rad_s: [0.0; JOINTS],
        ee_pose: None,
    };
    let mut now = 0;
    c.bench_function("step_holding_baseline", |b| {
        b.iter(|| {
            now += TICK_NS;
            black_box(ctl.step(&input(now, None, arm)))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
