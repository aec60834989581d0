//! The pure control core on a virtual clock, driving the kinematic arm (and, where the
//! arm's own dynamics matter, the physics arm): every mode transition, every safety stage,
//! the watchdog, bumpless engagement.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use teleop_kinematics::clik::ClikTask;
use teleop_protocol::{Buttons, Command, ControlMode, FaultCode, Pose, SlaveMode};
use teleop_slave::arm::kinematic::{KinematicArm, KinematicConfig};
use teleop_slave::arm::model::{ArmModel, NEUTRAL_Q_RAD};
use teleop_slave::arm::sim::{Scene, SimArm, SimConfig};
use teleop_slave::arm::{Arm, ArmFault, ArmState, ArmStatus, JOINTS};
use teleop_slave::control::{
    ControlConfig, Controller, Event, LinkStatus, Reason, ReceivedCommand, RejectReason, StepInput,
    StepOutput,
};
use teleop_slave::shared::CommandFilter;

const TICK_NS: u64 = 2_000_000;

/// The master's clock counts from its own start: here 5 s ahead of the slave's.
const MASTER_CLOCK_AHEAD_NS: u64 = 5_000_000_000;

struct Rig {
    ctl: Controller,
    arm: Box<dyn Arm>,
    now_ns: u64,
    seq: u64,
    link: LinkStatus,
    /// Overrides the arm's state (a stuck arm) when set.
    frozen: Option<ArmState>,
    fault: Option<ArmFault>,
    /// The arm reports its state stale (a robot behind a network).
    stale: bool,
    reset: bool,
    stop: bool,
    /// One-way delay of the commands being made now, ns.
    delay_ns: u64,
    /// The network side's sequence filter, in front of the controller as in the program.
    filter: CommandFilter,
    /// The session generation the filter is told (a new handshake raises it).
    generation: u64,
}

impl Rig {
    fn new(config: ControlConfig) -> Self {
        Self::with_arm(
            config,
            Box::new(KinematicArm::new(ArmModel::baxter(), KinematicConfig::default()).unwrap()),
        )
    }

    fn with_arm(config: ControlConfig, arm: Box<dyn Arm>) -> Self {
        Self {
            ctl: Controller::new(config),
            arm,
            now_ns: 0,
            seq: 0,
            link: LinkStatus {
                handshake_ok: true,
                peer_alive: true,
            },
            frozen: None,
            fault: None,
            stale: false,
            reset: false,
            stop: false,
            delay_ns: 0,
            filter: CommandFilter::default(),
            generation: 1,
        }
    }

    fn neutral_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        )
    }

    fn command(
        &mut self,
        pose: Isometry3<f64>,
        present: bool,
        clutch: bool,
        epoch: u32,
    ) -> Command {
        self.seq += 1;
        Command {
            session: teleop_protocol::SessionId::NONE,
            seq: self.seq,
            sent_ns: self.now_ns + MASTER_CLOCK_AHEAD_NS - self.delay_ns,
            mode: ControlMode::TaskSpace,
            pose: Pose::from_isometry(&pose),
            omni_angles_rad: [0.0; 6],
            buttons: Buttons {
                operator_present: present,
                clutch,
            },
            engage_epoch: epoch,
            energy: teleop_protocol::EnergyReport::ZERO,
            coupling_n_per_m: 0.0,
        }
    }

    /// A new master session: the controller forgets it, the filter's sequence starts again
    /// and so do the master's sequence numbers.
    fn new_session(&mut self) {
        self.ctl.new_session();
        self.generation += 1;
        self.seq = 0;
    }

    /// One tick: advance the arm to now, step the controller, apply targets.
    fn tick(&mut self, cmd: Option<Command>) -> StepOutput {
        self.now_ns += TICK_NS;
        self.arm.advance(self.now_ns);
        let arm = self.frozen.or(self.arm.state());
        // As the program's network side: only commands in sequence reach the controller, and
        // the filter's drops count as reordered in the state.
        let cmd = cmd.filter(|c| self.filter.admit(self.generation, c.seq));
        let mut out = self.ctl.step(&StepInput {
            now_ns: self.now_ns,
            command: cmd.map(|command| ReceivedCommand {
                command,
                recv_ns: self.now_ns,
            }),
            arm,
            arm_status: ArmStatus {
                enabled: self.arm.status().enabled,
                fault: self.fault,
                stale: self.stale,
            },
            link: self.link,
            reset_fault: self.reset,
            stop_requested: self.stop,
            sibling: None,
        });
        out.state.counters.reordered += self.filter.filtered() as u32;
        if let Some(t) = out.targets_rad {
            assert!(t.iter().all(|v| v.is_finite()));
            self.arm.command_positions(&t).unwrap();
        }
        out
    }

    fn run(
        &mut self,
        ticks: usize,
        mut f: impl FnMut(&mut Rig) -> Option<Command>,
    ) -> Vec<StepOutput> {
        (0..ticks)
            .map(|_| {
                let c = f(self);
                self.tick(c)
            })
            .collect()
    }

    /// A released command at the neutral pose: the operator action a press needs before it.
    fn release(&mut self) {
        let p = self.neutral_pose();
        let c = self.command(p, false, false, 1);
        self.tick(Some(c));
    }

    /// Engaged at epoch 1 with the command at `neutral_pose`.
    fn engaged() -> Self {
        Self::engaged_with(ControlConfig::default())
    }

    /// [`Rig::engaged`] with `config`.
    fn engaged_with(config: ControlConfig) -> Self {
        let mut r = Rig::new(config);
        r.tick(None);
        let p = r.neutral_pose();
        // Released, then pressed: the press the slave saw after a release engages.
        let c = r.command(p, false, false, 1);
        r.tick(Some(c));
        let c = r.command(p, true, false, 1);
        r.tick(Some(c));
        assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
        r
    }
}

#[test]
fn a_fresh_controller_or_session_engages_only_on_a_press_it_saw_after_a_release() {
    let mut r = Rig::new(ControlConfig::default());
    r.tick(None);
    let p = r.neutral_pose();
    // The button held from the first command on: no engagement, however long.
    for _ in 0..50 {
        let c = r.command(p, true, false, 1);
        r.tick(Some(c));
        assert_eq!(
            r.ctl.mode(),
            SlaveMode::Holding,
            "engaged on a press held over"
        );
    }
    // Release, press: engaged.
    let c = r.command(p, false, false, 1);
    r.tick(Some(c));
    let c = r.command(p, true, false, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
    // A new session: holds, and the press held into it does nothing.
    r.new_session();
    for _ in 0..5 {
        let c = r.command(p, true, false, 1);
        r.tick(Some(c));
    }
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    // The first command of a session sets the epoch; a later change of epoch is a new press.
    let c = r.command(p, true, false, 2);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
}

#[test]
fn a_controller_started_in_fault_holds_where_the_arm_is_until_reset() {
    let mut r = Rig::new(ControlConfig::default());
    r.ctl = Controller::new_in_fault(ControlConfig::default(), FaultCode::TrackingErrorLimit);
    let out = r.tick(None);
    assert_eq!(out.state.mode, SlaveMode::Fault);
    assert_eq!(out.state.fault, FaultCode::TrackingErrorLimit);
    let t = out.targets_rad.expect("a faulted slave holds the arm");
    for i in 0..JOINTS {
        assert!(
            (t[i] - NEUTRAL_Q_RAD[i]).abs() < 1e-9,
            "held away from the arm"
        );
    }
    let p = r.neutral_pose();
    for present in [false, true] {
        let c = r.command(p, present, false, 1);
        r.tick(Some(c));
    }
    assert_eq!(r.ctl.mode(), SlaveMode::Fault);
}

fn changed_to(out: &StepOutput, to: SlaveMode, reason: Reason) -> bool {
    out.events.any(
        |e| matches!(e, Event::ModeChanged { to: t, reason: r, .. } if *t == to && *r == reason),
    )
}

fn shifted(p: Isometry3<f64>, dx: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(p.translation.vector + Vector3::new(dx, 0.0, 0.0)),
        p.rotation,
    )
}

#[test]
fn disabled_until_the_arm_is_enabled_then_holding() {
    let mut r = Rig::new(ControlConfig::default());
    r.arm.disable().unwrap();
    let out = r.tick(None);
    assert_eq!(out.state.mode, SlaveMode::Disabled);
    assert_eq!(out.targets_rad, None);
    r.arm.enable().unwrap();
    let out = r.tick(None);
    assert!(changed_to(&out, SlaveMode::Holding, Reason::ArmEnabled));
    // Holding at rest holds exactly where the arm is.
    let t = out.targets_rad.unwrap();
    for i in 0..JOINTS {
        assert!((t[i] - NEUTRAL_Q_RAD[i]).abs() < 1e-12);
    }
    // Disabling again while holding goes back to Disabled.
    r.arm.disable().unwrap();
    let out = r.tick(None);
    assert!(changed_to(&out, SlaveMode::Disabled, Reason::ArmDisabled));
}

#[test]
fn engage_needs_handshake_fresh_command_operator_and_no_clutch() {
    let mut r = Rig::new(ControlConfig::default());
    r.tick(None);
    let p = r.neutral_pose();
    // No handshake.
    r.link.handshake_ok = false;
    let c = r.command(p, true, false, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    r.link.handshake_ok = true;
    // Peer not alive.
    r.link.peer_alive = false;
    let c = r.command(p, true, false, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    r.link.peer_alive = true;
    // Operator absent.
    let c = r.command(p, false, false, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    // Clutch pressed.
    let c = r.command(p, true, true, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    // No fresh command: the last one is older than the timeout.
    r.run(60, |_| None);
    let out = r.tick(None);
    assert_eq!(out.state.mode, SlaveMode::Holding);
    // Everything holds: engage.
    let c = r.command(p, true, false, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(
        &out,
        SlaveMode::Engaged,
        Reason::OperatorEngaged
    ));
    assert!(out
        .events
        .any(|e| matches!(e, Event::Captured { epoch: 1 })));
}

#[test]
fn bumpless_engage_far_from_the_command_pose() {
    let mut r = Rig::new(ControlConfig::default());
    r.tick(None);
    r.release();
    let before = r.ctl.target_rad();
    // The command pose is nowhere near the slave's pose: nothing may jump.
    let far = Isometry3::translation(-0.5, 0.9, 1.1);
    let c = r.command(far, true, false, 7);
    let out = r.tick(Some(c));
    assert_eq!(out.state.mode, SlaveMode::Engaged);
    let after = out.targets_rad.unwrap();
    let step = r.ctl.config().max_step_rad;
    for i in 0..JOINTS {
        assert!((after[i] - before[i]).abs() <= step, "joint {i} jumped");
    }
    // Holding the same command: the end effector stays put (the error is measured from the
    // anchor; the joints may drift in the null space toward mid-range, the hand does not).
    let x0 = r.ctl.fk_position(&before);
    let outs = r.run(100, |r| Some(r.command(far, true, false, 7)));
    let last = outs.last().unwrap();
    assert!(
        last.state.tracking_error_m < 1e-3,
        "{}",
        last.state.tracking_error_m
    );
    let x1 = r.ctl.fk_position(&last.targets_rad.unwrap());
    assert!((x1 - x0).norm() < 1e-3, "{x0} → {x1}");
}

#[test]
fn task_space_follows_relative_motion() {
    let mut r = Rig::engaged();
    let p0 = r.neutral_pose();
    let x0 = r.ctl.fk_position(&r.arm.state().unwrap().q_rad);
    let target = shifted(p0, 0.05);
    r.run(1000, |r| Some(r.command(target, true, false, 1)));
    let x1 = r.ctl.fk_position(&r.arm.state().unwrap().q_rad);
    let d = x1 - x0;
    assert!(
        (d - Vector3::new(0.05, 0.0, 0.0)).norm() < 3e-3,
        "moved {d:?}"
    );
    let c = r.command(target, true, false, 1);
    let out = r.tick(Some(c));
    assert!(out.state.tracking_error_m < 3e-3);
    assert_eq!(out.state.echo_seq, r.seq);
}

#[test]
fn watchdog_holds_within_timeout_plus_one_tick_and_needs_a_new_engage_without_resume() {
    let mut r = Rig::engaged_with(ControlConfig {
        resume_after_link_loss: false,
        ..ControlConfig::default()
    });
    let p0 = r.neutral_pose();
    // Move so that the targets are in motion when the commands stop.
    let mut k = 0.0;
    r.run(100, |r| {
        k += 1.0;
        Some(r.command(shifted(p0, 0.0005 * k), true, false, 1))
    });
    let last_cmd_ns = r.now_ns;
    let timeout = r.ctl.config().cmd_timeout_ns;
    let mut fired_at = None;
    let mut prev = r.ctl.target_rad();
    let mut prev_v = [0.0; JOINTS];
    // Stop ticks seen: the stop starts at the arm (a step back by the tracking lag from the
    // last target), so its velocity is known from its second tick and its deceleration
    // from its third.
    let mut stop_ticks = 0;
    for _ in 0..200 {
        let arm_before = r.arm.state().unwrap();
        let out = r.tick(None);
        let t = out.targets_rad.unwrap();
        if let Some(gap) = out.events.iter().find_map(|e| match e {
            Event::WatchdogTimeout { gap_ns } => Some(*gap_ns),
            _ => None,
        }) {
            assert!(gap > timeout && gap <= timeout + TICK_NS, "gap {gap}");
            fired_at = Some(r.now_ns);
            assert_eq!(out.state.mode, SlaveMode::Holding);
            // The stop starts where the arm is, at its velocity: within a tick or two of
            // its motion (4 µrad here), where the last target led it by the tracking lag.
            for i in 0..JOINTS {
                let from_arm = (t[i] - arm_before.q_rad[i]).abs();
                let two_ticks = 2.0 * arm_before.qd_rad_s[i].abs() * TICK_NS as f64 * 1e-9;
                assert!(
                    from_arm <= two_ticks + 1e-6,
                    "joint {i}: {from_arm} rad from the arm, {two_ticks} rad in two ticks"
                );
            }
        }
        // Controlled stop: deceleration within the configured limit.
        let v: [f64; JOINTS] = std::array::from_fn(|i| (t[i] - prev[i]) / (TICK_NS as f64 * 1e-9));
        if fired_at.is_some() {
            stop_ticks += 1;
        }
        if stop_ticks >= 3 {
            for i in 0..JOINTS {
                let a = (v[i] - prev_v[i]).abs() / (TICK_NS as f64 * 1e-9);
                assert!(
                    a <= r.ctl.config().stop_decel_rad_s2[i] * 1.01 + 1e-6,
                    "joint {i} decel {a}"
                );
            }
        }
        prev = t;
        prev_v = v;
    }
    let fired_at = fired_at.expect("the watchdog fired");
    assert!(fired_at - last_cmd_ns <= timeout + TICK_NS);
    // The arm comes to rest.
    let s = r.arm.state().unwrap();
    assert!(
        s.qd_rad_s.iter().all(|v| v.abs() < 1e-3),
        "{:?}",
        s.qd_rad_s
    );
    // Commands resume with the same epoch and the button still held: no motion.
    r.run(20, |r| Some(r.command(p0, true, false, 1)));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    // A new engage epoch (a new operator action) engages again.
    let c = r.command(p0, true, false, 2);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
}

/// The arm's end-effector position in the state of `out`, m.
fn ee_m(out: &StepOutput) -> Vector3<f64> {
    Vector3::from(out.state.ee_pose.position_m).cast::<f64>()
}

/// Engaged at `p`, settled there, then 150 ticks (300 ms) without commands: the watchdog
/// holds. Returns the arm's position at the hold's end.
fn dropout_while_pressing(r: &mut Rig, p: Isometry3<f64>) -> Vector3<f64> {
    r.run(200, |r| Some(r.command(p, true, false, 1)));
    let outs = r.run(150, |_| None);
    assert!(outs
        .iter()
        .any(|o| changed_to(o, SlaveMode::Holding, Reason::Watchdog)));
    ee_m(outs.last().unwrap())
}

#[test]
fn a_dropout_in_one_press_resumes_on_its_own_anchor_when_the_target_stayed() {
    let mut r = Rig::engaged();
    let p = shifted(r.neutral_pose(), 0.02);
    let held = dropout_while_pressing(&mut r, p);
    // The same press's commands come back, 25 mm on (a stroke that went on through a short
    // hold: 24 mm on the Analog-1-like trace with the deadband): engaged again with the
    // anchor it had, and the arm follows the 25 mm. Re-capturing there, at 10 mm, lost the
    // press (tried).
    let outs = r.run(300, |r| Some(r.command(shifted(p, 0.025), true, false, 1)));
    assert!(outs
        .iter()
        .any(|o| changed_to(o, SlaveMode::Engaged, Reason::LinkResumed)));
    assert!(!outs
        .iter()
        .any(|o| o.events.any(|e| matches!(e, Event::Captured { .. }))));
    let moved = ee_m(outs.last().unwrap()) - held;
    // The kinematic arm tracks to well under a millimetre in 0.6 s (measured 0.01 mm).
    assert!(
        (moved - Vector3::new(0.025, 0.0, 0.0)).norm() < 5e-4,
        "{moved}"
    );
}

#[test]
fn a_dropout_resumes_from_where_the_arm_is_held_when_the_stylus_moved_away() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    let held = dropout_while_pressing(&mut r, p);
    // The stylus moved 50 mm during the dropout: engaged again, offsets re-captured, the arm
    // stays where it was held; then it follows the stylus's next 5 mm.
    let far = shifted(p, 0.05);
    let outs = r.run(100, |r| Some(r.command(far, true, false, 1)));
    assert!(outs
        .iter()
        .any(|o| changed_to(o, SlaveMode::Engaged, Reason::LinkResumed)));
    for o in &outs {
        // Bumpless: the held arm does not go toward the stylus (measured 0.0 mm).
        assert!((ee_m(o) - held).norm() < 5e-4, "{}", ee_m(o) - held);
    }
    let outs = r.run(300, |r| {
        Some(r.command(shifted(far, 0.005), true, false, 1))
    });
    let moved = ee_m(outs.last().unwrap()) - held;
    assert!(
        (moved - Vector3::new(0.005, 0.0, 0.0)).norm() < 5e-4,
        "{moved}"
    );
}

#[test]
fn a_release_seen_after_a_dropout_ends_the_press() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    dropout_while_pressing(&mut r, p);
    // The button was let go during the dropout and pressed again with the same epoch (a
    // master that did not see the release): the release re-arms, so the press engages as a
    // new one, with its offsets captured.
    let c = r.command(p, false, false, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    let c = r.command(p, true, false, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(
        &out,
        SlaveMode::Engaged,
        Reason::OperatorEngaged
    ));
    // A hold the operator caused never resumes on its own.
    let c = r.command(p, false, false, 1);
    r.tick(Some(c));
    let outs = r.run(50, |r| Some(r.command(p, true, false, 1)));
    assert!(outs
        .iter()
        .any(|o| changed_to(o, SlaveMode::Engaged, Reason::OperatorEngaged)));
    let c = r.command(p, true, true, 1);
    r.tick(Some(c));
    let outs = r.run(50, |r| Some(r.command(p, true, false, 1)));
    assert!(!outs
        .iter()
        .any(|o| changed_to(o, SlaveMode::Engaged, Reason::LinkResumed)));
}

#[test]
fn operator_release_holds_and_a_re_press_engages() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    let c = r.command(p, false, false, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(
        &out,
        SlaveMode::Holding,
        Reason::OperatorReleased
    ));
    // The release itself re-arms; pressing again (same epoch) engages.
    let c = r.command(p, true, false, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(
        &out,
        SlaveMode::Engaged,
        Reason::OperatorEngaged
    ));
}

#[test]
fn clutch_holds_and_release_re_captures() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    let c = r.command(p, true, true, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(&out, SlaveMode::Holding, Reason::Clutch));
    let held = r.ctl.target_rad();
    // While clutched the operator moves the stylus 10 cm: the slave holds.
    let moved = shifted(p, 0.10);
    r.run(50, |r| Some(r.command(moved, true, true, 1)));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    // Released at the new place: engage, re-captured there, so nothing jumps.
    let c = r.command(moved, true, false, 1);
    let out = r.tick(Some(c));
    assert_eq!(out.state.mode, SlaveMode::Engaged);
    assert!(out.events.any(|e| matches!(e, Event::Captured { .. })));
    let t = out.targets_rad.unwrap();
    for i in 0..JOINTS {
        assert!((t[i] - held[i]).abs() <= r.ctl.config().max_step_rad);
    }
    assert!(out.state.tracking_error_m < 1e-3);
}

#[test]
fn new_epoch_while_engaged_re_captures_without_leaving() {
    let mut r = Rig::engaged();
    let far = shifted(r.neutral_pose(), 0.3);
    let c = r.command(far, true, false, 2);
    let out = r.tick(Some(c));
    assert_eq!(out.state.mode, SlaveMode::Engaged);
    assert!(out
        .events
        .any(|e| matches!(e, Event::Captured { epoch: 2 })));
    // The 30 cm jump of the command was absorbed by the new anchor.
    assert!(out.state.tracking_error_m < 1e-3);
}

#[test]
fn link_loss_and_mode_switch_hold() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    r.link.peer_alive = false;
    let c = r.command(p, true, false, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(&out, SlaveMode::Holding, Reason::LinkLost));

    let mut r = Rig::engaged();
    let mut c = r.command(p, true, false, 1);
    c.mode = ControlMode::JointSpace;
    let out = r.tick(Some(c));
    assert!(changed_to(&out, SlaveMode::Holding, Reason::ModeSwitch));
}

#[test]
fn invalid_reordered_and_stale_commands_are_dropped_and_counted() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    let before = r.ctl.target_rad();
    // Non-finite.
    let mut c = r.command(p, true, false, 1);
    c.pose.position_m[0] = f64::NAN;
    let out = r.tick(Some(c));
    assert!(out.events.any(|e| matches!(
        e,
        Event::CommandRejected {
            reason: RejectReason::NonFinite,
            ..
        }
    )));
    assert_eq!(out.state.counters.invalid, 1);
    // Out of range.
    let mut c = r.command(p, true, false, 1);
    c.pose.position_m = [5.0, 0.0, 0.0];
    let out = r.tick(Some(c));
    assert_eq!(out.state.counters.invalid, 2);
    // Duplicate and older sequence numbers.
    let c = r.command(shifted(p, 0.01), true, false, 1);
    r.tick(Some(c));
    let out = r.tick(Some(c));
    assert_eq!(out.state.counters.reordered, 1);
    let mut old = c;
    old.seq -= 2;
    old.pose.position_m[0] += 0.5;
    let out = r.tick(Some(old));
    assert_eq!(out.state.counters.reordered, 2);
    assert_eq!(out.state.echo_seq, c.seq);
    // Stale: it arrived 150 ms before it was read.
    let s = r.command(p, true, false, 1);
    r.now_ns += 200_000_000;
    let out = r.ctl.step(&StepInput {
        now_ns: r.now_ns,
        command: Some(ReceivedCommand {
            command: s,
            recv_ns: r.now_ns - 150_000_000,
        }),
        arm: r.arm.state(),
        arm_status: r.arm.status(),
        link: r.link,
        reset_fault: false,
        stop_requested: false,
        sibling: None,
    });
    assert_eq!(out.state.counters.stale, 1);
    // None of them moved the target beyond the small valid move.
    for i in 0..JOINTS {
        assert!((r.ctl.target_rad()[i] - before[i]).abs() < 0.05);
    }
}

#[test]
fn velocity_and_step_limits_bound_every_tick() {
    let mut config = ControlConfig {
        speed_ratio: 0.3,
        ..ControlConfig::default()
    };
    // Only the velocity stage is under test: no tracking fault for the far move.
    config.tracking.max_position_error_m = 10.0;
    let mut r = Rig::new(config);
    r.tick(None);
    r.release();
    let p = r.neutral_pose();
    let c = r.command(p, true, false, 1);
    r.tick(Some(c));
    let vmax = [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0];
    let far = shifted(p, 0.4);
    let mut prev = r.ctl.target_rad();
    let mut limited = false;
    for _ in 0..300 {
        let c = r.command(far, true, false, 1);
        let t = r.tick(Some(c)).targets_rad.unwrap();
        for i in 0..JOINTS {
            let step = (t[i] - prev[i]).abs();
            assert!(
                step <= vmax[i] * 0.3 * TICK_NS as f64 * 1e-9 + 1e-12,
                "joint {i} step {step}"
            );
            limited |= step > vmax[i] * 0.3 * TICK_NS as f64 * 1e-9 * 0.999;
        }
        prev = t;
    }
    assert!(limited, "the big move must have hit the velocity limit");
    assert!(r.ctl.limit_counters().velocity > 0);
}

#[test]
fn step_limit_caps_a_late_tick() {
    // Full speed and a long max_dt, so that only the per-tick step cap can bound a late tick.
    let mut config = ControlConfig {
        speed_ratio: 1.0,
        max_dt_s: 0.5,
        ..ControlConfig::default()
    };
    config.tracking.max_position_error_m = 10.0;
    let mut r = Rig::new(config);
    r.tick(None);
    r.release();
    let p = r.neutral_pose();
    let c = r.command(p, true, false, 1);
    r.tick(Some(c));
    let before = r.ctl.target_rad();
    r.now_ns += 200_000_000;
    let c = r.command(shifted(p, -0.4), true, false, 1);
    let out = r.tick(Some(c));
    assert_eq!(out.state.mode, SlaveMode::Engaged);
    let t = out.targets_rad.unwrap();
    let cap = r.ctl.config().max_step_rad;
    assert!(
        (0..JOINTS).any(|i| (t[i] - before[i]).abs() > cap * 0.999),
        "the cap must bind"
    );
    for i in 0..JOINTS {
        assert!((t[i] - before[i]).abs() <= cap + 1e-12);
    }
    assert!(r.ctl.limit_counters().step > 0);
}

#[test]
fn joint_limit_margin_is_never_crossed() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    let model = ArmModel::baxter();
    let margin = r.ctl.config().joint_limit_margin_rad;
    // Push far out of reach: the CLIK drives joints toward their limits.
    let far = Isometry3::from_parts(
        Translation3::from(p.translation.vector + Vector3::new(0.8, 0.8, -0.8)),
        p.rotation,
    );
    for _ in 0..2500 {
        let c = r.command(far, true, false, 1);
        let out = r.tick(Some(c));
        if out.state.mode != SlaveMode::Engaged {
            break;
        }
        let t = out.targets_rad.unwrap();
        for i in 0..JOINTS {
            assert!(t[i] >= model.joints[i].lower_rad + margin - 1e-12);
            assert!(t[i] <= model.joints[i].upper_rad - margin + 1e-12);
        }
    }
}

#[test]
fn an_unreachable_pose_is_felt_as_a_wall_not_faulted() {
    // Both the position task and the full pose (the orientation limit is checked too).
    for task in [ClikTask::Position, ClikTask::Pose] {
        let mut config = ControlConfig::default();
        config.clik.task = task;
        let mut r = Rig::new(config);
        r.tick(None);
        r.release();
        let p = r.neutral_pose();
        let c = r.command(p, true, false, 1);
        r.tick(Some(c));
        assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
        // Far beyond the reach (1.4 m away), for 5 s: the targets stop at the limits, the arm
        // follows them, and the reported error (what the operator feels) grows.
        let far = Isometry3::from_parts(
            Translation3::from(p.translation.vector + Vector3::new(0.8, 0.8, -0.8)),
            UnitQuaternion::from_euler_angles(1.2, -0.8, 0.5) * p.rotation,
        );
        let mut worst_servo_m: f64 = 0.0;
        let mut reported_m = 0.0;
        for _ in 0..2500 {
            let c = r.command(far, true, false, 1);
            let out = r.tick(Some(c));
            assert_eq!(out.state.mode, SlaveMode::Engaged, "{task:?}");
            worst_servo_m = worst_servo_m.max(r.ctl.servo_error_m());
            reported_m = Vector3::from(out.state.position_error_m_f64()).norm();
        }
        assert!(reported_m > 0.5, "{task:?}: reported {reported_m} m");
        // The arm's own lag behind its targets (a 50 ms servo at full speed), well below the
        // fault's limit.
        let limit_m = r.ctl.config().tracking.max_position_error_m;
        assert!(
            worst_servo_m > 0.0 && worst_servo_m < 0.75 * limit_m,
            "{task:?}: servo error {worst_servo_m} m"
        );
        // Back within reach: it tracks again, without a new engage.
        let outs = r.run(1500, |r| Some(r.command(p, true, false, 1)));
        let last = outs.last().unwrap();
        assert_eq!(last.state.mode, SlaveMode::Engaged);
        let back_m = Vector3::from(last.state.position_error_m_f64()).norm();
        assert!(
            back_m < 0.005,
            "{task:?}: {back_m} m from the command after coming back"
        );
    }
}

#[test]
fn sustained_tracking_error_faults_and_needs_reset() {
    let mut r = Rig::engaged();
    let p = r.neutral_pose();
    // The arm is stuck (as against an obstacle): its state never changes.
    r.frozen = r.arm.state();
    let far = shifted(p, 0.3);
    let mut faulted_at = None;
    for k in 0..400 {
        let c = r.command(far, true, false, 1);
        let out = r.tick(Some(c));
        if out.state.mode == SlaveMode::Fault {
            assert_eq!(out.state.fault, FaultCode::TrackingErrorLimit);
            faulted_at = Some(k);
            // Holds where the arm is.
            let t = out.targets_rad.unwrap();
            let q = r.frozen.unwrap().q_rad;
            for i in 0..JOINTS {
                assert!((t[i] - q[i]).abs() < 1e-9);
            }
            break;
        }
    }
    let k = faulted_at.expect("fault raised");
    // Not at the first excursion: it had to be sustained for 200 ms (100 ticks).
    assert!(k >= 100, "faulted after {k} ticks");
    r.frozen = None;
    // Stays in Fault, whatever the master sends, until reset.
    r.run(20, |r| Some(r.command(p, true, false, 2)));
    assert_eq!(r.ctl.mode(), SlaveMode::Fault);
    r.reset = true;
    let out = r.tick(None);
    r.reset = false;
    assert!(changed_to(&out, SlaveMode::Holding, Reason::Reset));
    assert_eq!(out.state.fault, FaultCode::None);
    // Engaging again needs a new operator action.
    let c = r.command(p, true, false, 2);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    let c = r.command(p, true, false, 3);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
}

#[test]
fn arm_fault_and_estop_fault_the_controller() {
    let mut r = Rig::engaged();
    r.fault = Some(ArmFault::EStop);
    let p = r.neutral_pose();
    let c = r.command(p, true, false, 1);
    let out = r.tick(Some(c));
    assert_eq!(out.state.mode, SlaveMode::Fault);
    assert_eq!(out.state.fault, FaultCode::EmergencyStop);
    // Reset is refused while the arm still reports the fault.
    r.reset = true;
    r.tick(None);
    assert_eq!(r.ctl.mode(), SlaveMode::Fault);
    r.fault = None;
    r.tick(None);
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
}

#[test]
fn shutdown_request_holds_and_never_engages() {
    let mut r = Rig::engaged();
    r.stop = true;
    let p = r.neutral_pose();
    let c = r.command(p, true, false, 1);
    let out = r.tick(Some(c));
    assert!(changed_to(&out, SlaveMode::Holding, Reason::Shutdown));
    let c = r.command(p, true, false, 9);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
}

fn omni_for(q: &[f64; JOINTS]) -> [f64; 6] {
    // Inverse of the default joint mapping: s0 = q1, s1 = −q2, e1 = π/2 − q3, w0..w2 = q4..q6.
    [
        q[0],
        -q[1],
        std::f64::consts::FRAC_PI_2 - q[3],
        q[4],
        q[5],
        q[6],
    ]
}

#[test]
fn joint_space_refuses_far_engage_and_tracks_when_aligned() {
    let mut r = Rig::new(ControlConfig::default());
    r.tick(None);
    r.release();
    let p = r.neutral_pose();
    let mut far = NEUTRAL_Q_RAD;
    far[0] += 0.5;
    let mut c = r.command(p, true, false, 1);
    c.mode = ControlMode::JointSpace;
    c.omni_angles_rad = omni_for(&far);
    let out = r.tick(Some(c));
    assert_eq!(out.state.mode, SlaveMode::Holding);
    assert!(out
        .events
        .any(|e| matches!(e, Event::EngageRefused { joint: 0, .. })));
    // The operator brings the master within 0.3 rad: it engages.
    let mut near = NEUTRAL_Q_RAD;
    near[0] += 0.1;
    let mut c = r.command(p, true, false, 1);
    c.mode = ControlMode::JointSpace;
    c.omni_angles_rad = omni_for(&near);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
    for _ in 0..500 {
        let mut c = r.command(p, true, false, 1);
        c.mode = ControlMode::JointSpace;
        c.omni_angles_rad = omni_for(&near);
        r.tick(Some(c));
    }
    let q = r.arm.state().unwrap().q_rad;
    for i in 0..JOINTS {
        let expected = if i == 2 { 0.0 } else { near[i] };
        assert!(
            (q[i] - expected).abs() < 1e-3,
            "joint {i}: {} vs {expected}",
            q[i]
        );
    }
}

#[test]
fn a_stale_arm_holds_without_targets_and_needs_a_new_engage() {
    let mut r = Rig::engaged();
    let p0 = r.neutral_pose();
    r.stale = true;
    let cmd = r.command(p0, true, false, 1);
    let out = r.tick(Some(cmd));
    assert!(changed_to(&out, SlaveMode::Holding, Reason::ArmStale));
    assert!(out.targets_rad.is_none(), "a stale arm gets no targets");
    let outs = r.run(50, |r| Some(r.command(p0, true, false, 1)));
    assert!(outs
        .iter()
        .all(|o| o.targets_rad.is_none() && o.state.mode == SlaveMode::Holding));
    // Back: holding with targets again, but the same operator action does not re-engage.
    r.stale = false;
    let outs = r.run(50, |r| Some(r.command(p0, true, false, 1)));
    assert!(outs
        .iter()
        .all(|o| o.targets_rad.is_some() && o.state.mode == SlaveMode::Holding));
    // Release and press again: engaged.
    r.run(5, |r| Some(r.command(p0, false, false, 1)));
    let outs = r.run(5, |r| Some(r.command(p0, true, false, 1)));
    assert_eq!(outs.last().unwrap().state.mode, SlaveMode::Engaged);
}

#[test]
fn a_steady_long_delay_is_followed_and_a_queue_building_up_is_stale() {
    let mut r = Rig::new(ControlConfig::default());
    let max_queue_ns = r.ctl.config().max_command_queue_ns.unwrap();
    // A satellite-like path: every command 800 ms old on arrival, steadily. It is followed.
    r.delay_ns = 800_000_000;
    r.tick(None);
    r.release();
    let p0 = r.neutral_pose();
    let mut k = 0.0;
    let outs = r.run(500, |r| {
        k += 1.0;
        Some(r.command(shifted(p0, 0.0001 * k), true, false, 1))
    });
    assert!(outs
        .iter()
        .skip(1)
        .all(|o| o.state.mode == SlaveMode::Engaged));
    assert_eq!(r.ctl.counters().stale, 0);

    // A queue builds up on the way (each command waits 1 ms longer than the one before),
    // while commands keep arriving every tick: the first to have waited more than the limit
    // is dropped as stale, and the watchdog holds the arm as for a lost link.
    let mut first_queued = None;
    let mut held_at = None;
    for i in 0..400u64 {
        r.delay_ns = 800_000_000 + i * 1_000_000;
        k += 1.0;
        let c = r.command(shifted(p0, 0.0001 * k), true, false, 1);
        let out = r.tick(Some(c));
        for e in out.events.iter() {
            if let Event::CommandQueued { queued_ns, .. } = e {
                first_queued.get_or_insert((r.now_ns, *queued_ns));
            }
        }
        if out.state.mode == SlaveMode::Holding && held_at.is_none() {
            assert!(changed_to(&out, SlaveMode::Holding, Reason::Watchdog));
            held_at = Some(r.now_ns);
        }
    }
    let (queued_at, queued_ns) = first_queued.expect("a queued command was dropped");
    assert!(
        queued_ns > max_queue_ns && queued_ns <= max_queue_ns + 1_000_000,
        "first dropped after {queued_ns} ns of queueing"
    );
    let held_at = held_at.expect("the slave held");
    assert!(held_at - queued_at <= r.ctl.config().cmd_timeout_ns + 2 * TICK_NS);
    assert!(r.ctl.counters().stale > 200);

    // The queue drains: commands are fresh again, and the same press goes on from where the
    // arm is held (the command went back 90 mm meanwhile: the offsets are re-captured, the
    // arm does not jump).
    let held = ee_m(r.run(100, |_| None).last().unwrap());
    r.delay_ns = 800_000_000;
    let outs = r.run(50, |r| Some(r.command(p0, true, false, 1)));
    assert!(outs
        .iter()
        .any(|o| changed_to(o, SlaveMode::Engaged, Reason::LinkResumed)));
    for o in &outs {
        assert!((ee_m(o) - held).norm() < 5e-4, "{}", ee_m(o) - held);
    }
    // Without the resume, the slave stays in Holding until the operator engages anew.
    let mut r = Rig::new(ControlConfig {
        resume_after_link_loss: false,
        ..ControlConfig::default()
    });
    r.tick(None);
    r.release();
    r.run(100, |r| Some(r.command(p0, true, false, 1)));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
    r.run(100, |_| None);
    r.run(50, |r| Some(r.command(p0, true, false, 1)));
    assert_eq!(r.ctl.mode(), SlaveMode::Holding);
    let c = r.command(p0, true, false, 2);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
}

#[test]
fn a_new_master_session_brings_a_new_clock_origin() {
    let mut r = Rig::engaged();
    let p0 = r.neutral_pose();
    r.run(100, |r| Some(r.command(p0, true, false, 1)));
    // The master restarts: its clock counts from 0 again, so its commands' `recv − sent` is
    // 5 s larger. Without a new session they look queued; after the handshake they do not.
    let restarted = |r: &mut Rig, epoch| {
        let mut c = r.command(p0, true, false, epoch);
        c.sent_ns -= MASTER_CLOCK_AHEAD_NS;
        c
    };
    let c = restarted(&mut r, 1);
    let out = r.tick(Some(c));
    assert!(out.events.any(|e| matches!(e, Event::CommandQueued { .. })));
    r.new_session();
    let stale_before = r.ctl.counters().stale;
    r.run(100, |r| Some(restarted(r, 1)));
    assert_eq!(r.ctl.counters().stale, stale_before);
}

/// How far past the last command the arm goes when the master, moving at 0.1 m/s (along
/// +x), stops: with `cut` the link is cut there (from the last command through Holding and
/// 0.5 s after), without it the master stops dead and keeps sending that pose for 0.6 s,
/// metres.
fn furthest_past_the_last_command_m(mut r: Rig, cut: bool, speed_m_s: f64) -> f64 {
    r.tick(None);
    r.release();
    let p0 = r.neutral_pose();
    let c = r.command(p0, true, false, 1);
    r.tick(Some(c));
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
    let per_tick_m = speed_m_s * TICK_NS as f64 * 1e-9;
    let mut k = 0.0;
    r.run(500, |r| {
        k += 1.0;
        Some(r.command(shifted(p0, per_tick_m * k), true, false, 1))
    });
    assert_eq!(r.ctl.mode(), SlaveMode::Engaged);
    let last = shifted(p0, per_tick_m * k);
    let mut worst_m = f64::MIN;
    let mut held = false;
    for _ in 0..300 {
        let c = (!cut).then(|| r.command(last, true, false, 1));
        let out = r.tick(c);
        // position_error_m is x_arm − x_last_command in the commands' frame; the motion was
        // along +x, so a positive x error is the arm past the last command.
        worst_m = worst_m.max(f64::from(out.state.position_error_m[0]));
        held |= out.state.mode == SlaveMode::Holding;
    }
    assert_eq!(held, cut, "the watchdog held: {held}");
    worst_m
}

/// Link loss while the master moves at 0.1 m/s: between the last command and Holding (and
/// after it) the arm passes the last commanded position by little. Once commands stop the
/// slave drops the velocity feedforward and takes the lead out of the target in one step.
/// Measured: kinematic arm 0.35 mm, physics arm 1.73 mm, and 2.17 mm at 0.35 m/s; each bound
/// is about twice that. (The brake for a silent stream acts only above 0.2 m/s; with a
/// 0.05 m/s floor it took the kinematic arm to 0.000 mm here.) Without the decay of the feedforward CLIK keeps aiming
/// `v · (1/K + servo lag)` (8 mm here) past the last command until the watchdog holds
/// (5.4 mm kinematic, 6.5 mm physics); with the decay but without the one-step correction
/// the target drifts back at CLIK's rate (0.90 mm kinematic, 2.25 mm physics). The physics
/// arm's PD servo (about 20 rad/s) coasts on its own momentum: stopping the master abruptly
/// with the link up takes it 3.0 mm past, so its bound is about the arm, not the link. (An
/// arm that runs at its command from far behind, as after a quick move, is the campaign's
/// run 182 in `tests/tests/campaign.rs`.)
#[test]
fn after_the_last_command_the_arm_never_passes_it() {
    let physics_rig = || {
        let sim = SimArm::new(
            &ArmModel::baxter(),
            SimConfig {
                scene: Scene::empty(),
                ..SimConfig::default()
            },
        )
        .unwrap();
        Rig::with_arm(ControlConfig::default(), Box::new(sim))
    };
    let kinematic = furthest_past_the_last_command_m(Rig::new(ControlConfig::default()), true, 0.1);
    let physics = furthest_past_the_last_command_m(physics_rig(), true, 0.1);
    let physics_stop = furthest_past_the_last_command_m(physics_rig(), false, 0.1);
    let physics_fast = furthest_past_the_last_command_m(physics_rig(), true, 0.35);
    eprintln!(
        "furthest past the last command: link cut: kinematic {:.3} mm, physics {:.3} mm, \
         physics at 0.35 m/s {:.3} mm; physics, master stopping with the link up: {:.3} mm",
        kinematic * 1e3,
        physics * 1e3,
        physics_fast * 1e3,
        physics_stop * 1e3
    );
    // Losing the link never takes the arm further than the master stopping would.
    assert!(physics <= physics_stop);
    for (arm, m, bound_m) in [
        ("kinematic", kinematic, 0.7e-3),
        ("physics", physics, 3.5e-3),
        ("physics at 0.35 m/s", physics_fast, 4.5e-3),
    ] {
        assert!(
            m <= bound_m,
            "{arm} arm went {:.2} mm past the last command",
            m * 1e3
        );
    }
}
