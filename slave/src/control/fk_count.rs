//! How many times a step runs the forward kinematics of the arm's own angles: once (see
//! [`super::measured`]), whatever the mode.
//!
//! The controller's one `fk` records every call's angles here in a test build (a
//! thread-local list: each test runs on its own thread); the tests count the calls with
//! the arm's angles. Counting, not timing: the count says the work is not repeated on any
//! machine.

use std::cell::RefCell;

use crate::arm::JOINTS;

thread_local! {
    static CALLS: RefCell<Vec<[f64; JOINTS]>> = const { RefCell::new(Vec::new()) };
}

/// Records one forward kinematics of `q_rad`.
pub(super) fn record(q_rad: &[f64; JOINTS]) {
    CALLS.with(|c| c.borrow_mut().push(*q_rad));
}

/// The angles of every call since the last `take`, and forgets them.
fn take() -> Vec<[f64; JOINTS]> {
    CALLS.with(|c| std::mem::take(&mut *c.borrow_mut()))
}

mod tests {
    use super::*;
    use crate::arm::model::NEUTRAL_Q_RAD;
    use crate::arm::ArmState;
    use crate::control::{ControlConfig, Controller, ReceivedCommand, StepInput};
    use teleop_protocol::{Buttons, Command, ControlMode, Pose, SlaveMode};

    const TICK_NS: u64 = 2_000_000;
    const TICK_S: f64 = 2e-3;

    /// An arm that follows its targets halfway each tick and drifts a little besides (a
    /// real arm's servo, its sag): its angles are never exactly a target's, so the calls
    /// with them are the step's own measurement.
    struct Follower {
        q_rad: [f64; JOINTS],
        qd_rad_s: [f64; JOINTS],
    }

    impl Follower {
        fn follow(&mut self, targets_rad: Option<[f64; JOINTS]>) {
            let target = targets_rad.unwrap_or(self.q_rad);
            let before = self.q_rad;
            self.q_rad = core::array::from_fn(|i| before[i] + 0.5 * (target[i] - before[i]) + 1e-6);
            self.qd_rad_s = core::array::from_fn(|i| (self.q_rad[i] - before[i]) / TICK_S);
        }
    }

    fn input(now_ns: u64, command: Option<Command>, arm: &Follower) -> StepInput {
        let command = command.map(|command| ReceivedCommand {
            command,
            recv_ns: now_ns,
        });
        let state = ArmState {
            stamp_ns: now_ns,
            q_rad: arm.q_rad,
            qd_rad_s: arm.qd_rad_s,
            ee_pose: None,
        };
        StepInput::connected(now_ns, command, state)
    }

    fn command(seq: u64, present: bool, x_m: f64) -> Command {
        Command {
            seq,
            mode: ControlMode::TaskSpace,
            pose: Pose::from_isometry(&nalgebra::Isometry3::translation(x_m, 0.8, 0.2)),
            buttons: Buttons {
                operator_present: present,
                clutch: false,
            },
            engage_epoch: 1,
            ..Command::default()
        }
    }

    /// How many of the calls since the last count had the angles `q_rad`.
    fn calls_with(q_rad: &[f64; JOINTS]) -> usize {
        take().iter().filter(|q| *q == q_rad).count()
    }

    #[test]
    fn every_step_runs_the_forward_kinematics_of_the_arm_once() {
        let mut ctl = Controller::new(ControlConfig::default());
        let mut arm = Follower {
            q_rad: NEUTRAL_Q_RAD,
            qd_rad_s: [0.0; JOINTS],
        };
        let mut now = TICK_NS;
        // Disabled → Holding where the arm is: this step's target is the arm's own angles,
        // so its forward kinematics (the error's reference) cannot be told from the arm's
        // here; it is not counted.
        let out = ctl.step(&input(now, Some(command(1, false, 0.6)), &arm));
        arm.follow(out.targets_rad);
        take();
        // Holding, then a press: Holding → Engaged, and engaged ticks toward a moving
        // command; then a release, Engaged → Holding (the hold measures the arm's gap to
        // its target too), and holding ticks.
        for seq in 2..60 {
            now += TICK_NS;
            let present = (3..50).contains(&seq);
            let x_m = 0.6 + 0.0002 * seq as f64;
            let out = ctl.step(&input(now, Some(command(seq, present, x_m)), &arm));
            let expected = if present {
                SlaveMode::Engaged
            } else {
                SlaveMode::Holding
            };
            assert_eq!(ctl.mode(), expected, "seq {seq}");
            assert_eq!(calls_with(&arm.q_rad), 1, "seq {seq}, {expected:?}");
            arm.follow(out.targets_rad);
        }
    }
}
