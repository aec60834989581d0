//! Control-tick time: one full `SlaveTick::tick` engaged in task space (mailbox, session
//! check, the arm advanced and read, the controller's step, the targets to the arm, the
//! complete `State`), 2 ms per tick as the program's default 500 Hz loop.
//!
//! Four arms behind the same tick, to tell the controller's cost from the simulator's:
//! - `tick_engaged_physics_inline`: the rapier arm, stepped inline (two 1 ms physics steps a
//!   tick), as the lab's harness runs it;
//! - `tick_engaged_physics_threaded`: the same arm on its own thread
//!   ([`teleop_slave::arm::threaded::ThreadedArm`]), as the program runs it; ticked on the
//!   real clock every 2 ms (the thread's physics needs real time to pass), and only the tick
//!   is timed, not the wait for the next one;
//! - `tick_engaged_kinematic`: the kinematic follower (two cheap integration steps);
//! - `tick_engaged_no_arm_cost`: an arm that takes its targets at once and costs nothing,
//!   which is what the tick would pay if the simulator ran anywhere else.

use std::time::{Duration, Instant};

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use teleop_kinematics::baxter::Side;
use teleop_protocol::link::Received;
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::time::{monotonic_ns, sleep_until};
use teleop_protocol::{Buttons, Command, ControlMode, Pose, SessionId, SessionTag, SlaveMode};
use teleop_slave::arm::kinematic::{KinematicArm, KinematicConfig};
use teleop_slave::arm::model::{joint_names, ArmModel, NEUTRAL_Q_RAD};
use teleop_slave::arm::sim::{SimArm, SimConfig};
use teleop_slave::arm::threaded::ThreadedArm;
use teleop_slave::arm::{Arm, ArmError, ArmState, ArmStatus, JOINTS};
use teleop_slave::control::{ControlConfig, Controller};
use teleop_slave::runtime::tick::{SlaveTick, TickInput, TickSession};

const TICK_NS: u64 = 2_000_000;

const HELD: TickSession = TickSession {
    id: SessionId([7; 16]),
    tag: SessionTag(77),
    generation: 1,
};

/// An arm that is where it was last told to be, at once, for free.
struct Snap {
    q_rad: [f64; JOINTS],
    stamp_ns: u64,
}

impl Arm for Snap {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        joint_names(Side::Left)
    }
    fn advance(&mut self, now_ns: u64) {
        self.stamp_ns = now_ns;
    }
    fn state(&self) -> Option<ArmState> {
        Some(ArmState {
            stamp_ns: self.stamp_ns,
            q_rad: self.q_rad,
            qd_rad_s: [0.0; JOINTS],
            ee_pose: None,
        })
    }
    fn status(&self) -> ArmStatus {
        ArmStatus {
            enabled: true,
            fault: None,
            stale: false,
        }
    }
    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        self.q_rad = *q_target_rad;
        Ok(())
    }
    fn enable(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
    fn disable(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
    fn reset(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}

fn command(seq: u64, present: bool, sent_ns: u64) -> Command {
    Command {
        session: HELD.id,
        seq,
        sent_ns,
        mode: ControlMode::TaskSpace,
        pose: Pose::from_isometry(&nalgebra::Isometry3::translation(0.6, 0.8, 0.2)),
        omni_angles_rad: [0.0; 6],
        buttons: Buttons {
            operator_present: present,
            clutch: false,
        },
        engage_epoch: 1,
        energy: teleop_protocol::EnergyReport::ZERO,
        coupling_n_per_m: 0.0,
    }
}

fn input(now_ns: u64) -> TickInput {
    TickInput {
        now_ns,
        arm_time_ns: now_ns,
        session: HELD,
        peer_alive: true,
        ..TickInput::default()
    }
}

/// Ticks `arm` to `Engaged` (enable, release, press) and benches the engaged tick.
fn bench_arm<A: Arm>(c: &mut Criterion, name: &str, mut arm: A) {
    arm.enable().unwrap();
    let mut tick = SlaveTick::new(Controller::new(ControlConfig::default()));
    let mailbox = Mailbox::new();
    let mut now = 0;
    let mut seq = 0;
    for present in [false, false, true] {
        now += TICK_NS;
        seq += 1;
        mailbox.store(Received {
            msg: command(seq, present, now),
            recv_ns: now,
        });
        tick.tick(&input(now), &mailbox, &mut arm, || now);
    }
    assert_eq!(tick.controller().mode(), SlaveMode::Engaged);
    let mut cmd = command(seq, true, now);
    c.bench_function(name, |b| {
        b.iter(|| {
            now += TICK_NS;
            cmd.seq += 1;
            // Sent as it arrives: the delay floor sees no queue, the command is fresh.
            cmd.sent_ns = now;
            // A moving target, so that CLIK does real work every tick.
            cmd.pose.position_m[0] = 0.6 + 0.05 * ((cmd.seq % 1000) as f64 * 0.00628).sin();
            mailbox.store(Received {
                msg: cmd,
                recv_ns: now,
            });
            black_box(tick.tick(&input(now), &mailbox, &mut arm, || now))
        })
    });
    assert_eq!(tick.controller().mode(), SlaveMode::Engaged, "{name}");
}

/// Ticks `arm` on the monotonic clock every 2 ms, as the program's loop does, to `Engaged`,
/// then benches the engaged tick alone (the sleeps between ticks are not timed).
fn bench_arm_real_time<A: Arm>(c: &mut Criterion, name: &str, mut arm: A) {
    arm.enable().unwrap();
    let mut tick = SlaveTick::new(Controller::new(ControlConfig::default()));
    let mailbox = Mailbox::new();
    let t0 = monotonic_ns();
    let mut next = t0;
    let mut seq = 0;
    let mut one = |tick: &mut SlaveTick, arm: &mut A, seq: u64, present: bool| {
        next += TICK_NS;
        sleep_until(next, 100_000, monotonic_ns);
        let now = monotonic_ns() - t0;
        let mut cmd = command(seq, present, now);
        // A moving target, so that CLIK does real work every tick.
        cmd.pose.position_m[0] = 0.6 + 0.05 * ((seq % 1000) as f64 * 0.00628).sin();
        mailbox.store(Received {
            msg: cmd,
            recv_ns: now,
        });
        let started = Instant::now();
        black_box(tick.tick(&input(now), &mailbox, arm, || monotonic_ns() - t0));
        started.elapsed()
    };
    for present in [false, false, true] {
        seq += 1;
        one(&mut tick, &mut arm, seq, present);
    }
    assert_eq!(tick.controller().mode(), SlaveMode::Engaged);
    c.bench_function(name, |b| {
        b.iter_custom(|iters| {
            (0..iters)
                .map(|_| {
                    seq += 1;
                    one(&mut tick, &mut arm, seq, true)
                })
                .sum::<Duration>()
        })
    });
    assert_eq!(tick.controller().mode(), SlaveMode::Engaged, "{name}");
}

fn bench(c: &mut Criterion) {
    let sim = SimArm::new(&ArmModel::baxter(), SimConfig::default()).unwrap();
    bench_arm(c, "tick_engaged_physics_inline", sim);
    let sim = SimArm::new(&ArmModel::baxter(), SimConfig::default()).unwrap();
    let step_ns = sim.dt_ns();
    let threaded = ThreadedArm::spawn(sim, step_ns, "bench-sim").unwrap();
    bench_arm_real_time(c, "tick_engaged_physics_threaded", threaded);
    let kin = KinematicArm::new(ArmModel::baxter(), KinematicConfig::default()).unwrap();
    bench_arm(c, "tick_engaged_kinematic", kin);
    bench_arm(
        c,
        "tick_engaged_no_arm_cost",
        Snap {
            q_rad: NEUTRAL_Q_RAD,
            stamp_ns: 0,
        },
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
