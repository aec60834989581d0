//! The mode machine of the slave controller: `Disabled → Holding ⇄ Engaged`, and `Fault`.
//!
//! Laid out as a teleoperation state machine reads best (dVRK's PSM teleoperation has the
//! same shape): per mode an *enter* function (what changes on the way in: the stop, the
//! anchor, the operator's re-arm), a *transition* function (the rules that leave it, checked
//! every tick), and a *run* function (the targets while in it, in `super`). The rules every
//! mode shares — an arm fault, the motors off, a stale arm, a new session, a fault reset —
//! come first, in [`Controller::transitions`].
//!
//! Engaging needs a new operator action after every disengage: [`OperatorActions`] is the
//! record of what the operator did since, fed by every command in sequence. One exception,
//! on by default (`resume_after_link_loss`): a hold the *link* caused (the watchdog, the
//! master's liveliness) while the operator kept pressing. Across a long link dropouts of
//! seconds are routine (DLR's Analog-1 saw them every few minutes), and a press that ended
//! at each one would end the work. The same press — same session, same engage epoch (the
//! master starts a new one at every press), the operator present throughout (a release seen
//! in between ends it) — engages again. On its own anchor when the stylus stayed within
//! [`RESUME_KEEP_ANCHOR_M`] of where it was (a press on a surface presses again); farther,
//! from where the arm is held, its offsets re-captured as after a clutch, so the arm
//! continues from rest and never runs after where the stylus went during the dropout.

use nalgebra::Vector3;
use teleop_protocol::{Command, ControlMode, FaultCode, SlaveMode};

use super::events::{Event, Events, Reason};
use super::safety::Stopper;
use super::{Anchor, Controller, MeasuredArm, StepInput};
use crate::arm::{ArmFault, ArmState, JOINTS};

/// Distance of the arm from its target beyond which a hold starts from the arm, m: more than
/// the servo's lag at rest, less than a press into a surface.
const HELD_AT_HOLD_M: f64 = 0.005;

/// Joint speed toward the target below which an arm that far from it is held, rad/s.
const HELD_STILL_RAD_S: f64 = 0.05;

/// How far the task target of an interrupted press may have moved during the dropout for the
/// press to go on with its own anchor, m; farther, the offsets are re-captured. A hand held
/// against a surface (its force rendered locally all along) moves by millimetres; but with
/// the deadband on a lossy link, a burst of lost keep-alives trips the watchdog for a few
/// tenths of a second in the middle of a stroke, and the hand goes on moving: 24 mm in one
/// such hold on the Analog-1-like trace. At 10 mm that hold re-captured the offsets above
/// the table, the press went on 24 mm short of it, and 0.16 N was felt instead of 0.90 N.
/// 30 mm is less than the arm lags a 5 cm/s stroke over a 0.8 s round trip in ordinary
/// tracking, so catching up that far asks nothing of it that tracking does not.
const RESUME_KEEP_ANCHOR_M: f64 = 0.03;

/// What the transitions leave for the rest of the step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Next {
    /// Compute the current mode's targets.
    Run,
    /// Send no targets this tick (the motors are off, or the arm's state is stale).
    Idle,
}

/// What the operator has done since the arm last left `Engaged`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct OperatorActions {
    /// A new operator action was seen: a fresh press with the clutch released engages.
    rearmed: bool,
    /// Disengaged by the clutch: releasing it counts as the new action.
    clutch_pending: bool,
    /// The engage epoch of the session's last command (the master changes it only at a new
    /// press).
    last_seen_epoch: Option<u32>,
    /// A joint-space refusal was reported for this press (once per press, not per tick).
    refused_reported: bool,
    /// The press a link-caused hold interrupted: its commands coming back engage again
    /// (when the configuration allows it).
    interrupted: Option<Interrupted>,
}

/// A press a link-caused hold interrupted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Interrupted {
    /// Its anchor.
    anchor: Anchor,
    /// The task target of its last command, base frame, m.
    target_m: Vector3<f64>,
}

impl OperatorActions {
    /// Takes in a command in sequence: the operator button seen released, or a change of
    /// engage epoch after the session's first command, re-arms; so does the clutch released
    /// after a clutch hold. The first command of a session sets the epoch and re-arms
    /// nothing.
    pub(super) fn observe(&mut self, cmd: &Command) {
        let present = cmd.buttons.operator_present;
        if !present
            || self
                .last_seen_epoch
                .is_some_and(|seen| seen != cmd.engage_epoch)
        {
            self.rearmed = true;
        }
        self.last_seen_epoch = Some(cmd.engage_epoch);
        if self.clutch_pending && !cmd.buttons.clutch {
            self.clutch_pending = false;
            self.rearmed = true;
        }
        if !present {
            self.refused_reported = false;
            // The interrupted press is over: only a new one engages.
            self.interrupted = None;
        }
    }

    /// Forgets everything (a new master session): engaging needs an action seen in it.
    pub(super) fn forget(&mut self) {
        self.last_seen_epoch = None;
        self.rearmed = false;
        self.clutch_pending = false;
        self.interrupted = None;
    }

    /// The next engage needs a new action.
    fn disarm(&mut self) {
        self.rearmed = false;
        self.interrupted = None;
    }

    /// Whether `cmd` continues the press a link-caused hold interrupted.
    fn resumes(&self, cmd: &Command) -> bool {
        self.interrupted
            .is_some_and(|i| i.anchor.epoch == cmd.engage_epoch && i.anchor.mode == cmd.mode)
    }

    /// A freshly started slave never engages on the first command: it needs an operator
    /// action it observed (release → press) in the current session.
    pub(super) fn new() -> Self {
        Self::default()
    }
}

impl Controller {
    pub(super) fn set_mode(&mut self, to: SlaveMode, reason: Reason, events: &mut Events) {
        if self.mode != to {
            events.push(Event::ModeChanged {
                from: self.mode,
                to,
                reason,
            });
            self.mode = to;
        }
    }

    /// Targets at the arm's joints, at rest: where a stop starts when there is no earlier
    /// target to continue from.
    fn rest_at(&mut self, q_rad: [f64; JOINTS]) {
        self.q_target = q_rad;
        self.target_v = [0.0; JOINTS];
        self.stopper = Stopper::new(q_rad, [0.0; JOINTS]);
    }

    // ---- enter ---------------------------------------------------------------------------

    /// Enter `Fault`. Faults hold where the arm *is*, not where it was told to go (it may be
    /// pushing on an obstacle), decelerating from its measured velocity. The target therefore
    /// moves back by the tracking lag at the fault: toward the arm, never away from it.
    pub(super) fn raise_fault(&mut self, code: FaultCode, arm: &ArmState, events: &mut Events) {
        if self.mode == SlaveMode::Fault {
            return;
        }
        self.fault = code;
        events.push(Event::FaultRaised { code });
        let v = core::array::from_fn(|i| {
            let vmax = self.velocity_rad_s[i] * self.config.speed_ratio;
            arm.qd_rad_s[i].clamp(-vmax, vmax)
        });
        self.stopper = Stopper::new(arm.q_rad, v);
        self.q_target = arm.q_rad;
        self.anchor = None;
        self.operator.disarm();
        self.set_mode(SlaveMode::Fault, Reason::Fault, events);
    }

    /// Enter `Holding`.
    ///
    /// - An arm that follows its target stops from where it *is*, decelerating from its
    ///   measured velocity, as a fault stops. A stop from the target instead went on from a
    ///   point up to a tracking lag ahead of the arm, at the target's speed: the fault
    ///   campaign saw the arm end 22 mm past the operator's last command after a loss during
    ///   a fast lift, and 1–8 mm in eleven other runs of a thousand.
    /// - An arm held short of its target (more than [`HELD_AT_HOLD_M`] from it and not
    ///   moving toward it: pressed into a surface) holds where it is, at rest: a stop that
    ///   went on from a target inside the surface would keep pressing and slide the arm along
    ///   it (the campaign saw 50 mm of slide along the table after a loss in contact).
    pub(super) fn enter_holding(
        &mut self,
        reason: Reason,
        measured: &MeasuredArm,
        events: &mut Events,
    ) {
        let arm = &measured.state;
        let gap_m = (measured.ee_m() - self.fk(&self.q_target).translation.vector).norm();
        // Moving toward its target (a following arm that lags) or not (a held one).
        let dq: [f64; JOINTS] = core::array::from_fn(|i| self.q_target[i] - arm.q_rad[i]);
        let dq_norm = dq.iter().map(|d| d * d).sum::<f64>().sqrt();
        let closing_rad_s = if dq_norm > 0.0 {
            (0..JOINTS).map(|i| arm.qd_rad_s[i] * dq[i]).sum::<f64>() / dq_norm
        } else {
            0.0
        };
        let held = gap_m > HELD_AT_HOLD_M && closing_rad_s < HELD_STILL_RAD_S;
        self.stopper = if held {
            self.q_target = arm.q_rad;
            self.target_v = [0.0; JOINTS];
            Stopper::new(arm.q_rad, [0.0; JOINTS])
        } else {
            Stopper::new(arm.q_rad, self.clamped_arm_velocity(arm))
        };
        self.braking = false;
        // A hold the link caused keeps the press it interrupted, so that the same press
        // can go on once its commands are back (see `holding_transitions`).
        let link_caused = matches!(reason, Reason::Watchdog | Reason::LinkLost);
        self.operator.interrupted = match (self.anchor, self.last_cmd) {
            (Some(anchor), Some(c)) if link_caused && self.config.resume_after_link_loss => {
                Some(Interrupted {
                    anchor,
                    target_m: Self::task_target(&anchor, &c.command).translation.vector,
                })
            }
            _ => None,
        };
        self.anchor = None;
        // Releasing the operator button is itself the start of a new operator action: the
        // next press engages. Every other cause needs a new action after it.
        self.operator.rearmed = reason == Reason::OperatorReleased;
        self.operator.refused_reported = false;
        self.set_mode(SlaveMode::Holding, reason, events);
    }

    /// Enter `Engaged` on the last command, unless joint space finds a mapped joint too far
    /// from the arm (refused, reported once per press; see the module docs of `super`).
    fn try_engage(&mut self, arm: &ArmState, reason: Reason, events: &mut Events) {
        let Some(rc) = self.last_cmd else { return };
        let cmd = rc.command;
        if cmd.mode == ControlMode::JointSpace {
            let mapped = self
                .config
                .joint_mapping
                .map(&cmd.omni_angles_rad, self.clik.chain());
            let worst = (0..JOINTS)
                .map(|i| (i, (mapped[i] - arm.q_rad[i]).abs()))
                .fold((0, 0.0_f64), |a, b| if b.1 > a.1 { b } else { a });
            if worst.1 > self.config.engage_max_joint_error_rad {
                if !self.operator.refused_reported {
                    self.operator.refused_reported = true;
                    events.push(Event::EngageRefused {
                        joint: worst.0,
                        error_rad: worst.1,
                    });
                }
                return;
            }
        }
        // Bumpless: continue from the hold target, at rest.
        self.q_target = self.stopper.target();
        self.target_v = [0.0; JOINTS];
        // A press the link interrupted keeps its anchor when the target it asks for now lies
        // within reach of the one it asked for before the loss: the arm goes back to what it
        // was doing (pressing on a surface presses again). Farther — the stylus moved during
        // the dropout — the offsets are re-captured where the arm is held, and nothing jumps.
        let kept = self.operator.interrupted.filter(|i| {
            reason == Reason::LinkResumed
                && cmd.mode != ControlMode::JointSpace
                && (Self::task_target(&i.anchor, &cmd).translation.vector - i.target_m).norm()
                    <= RESUME_KEEP_ANCHOR_M
        });
        match kept {
            Some(i) => self.resume(i.anchor, &cmd),
            None if reason == Reason::LinkResumed => self.recapture_after_loss(&cmd, events),
            None => self.capture(&cmd, events),
        }
        self.operator.disarm();
        self.set_mode(SlaveMode::Engaged, reason, events);
    }

    // ---- transitions ---------------------------------------------------------------------

    /// No arm state yet: `Disabled` (a fault stays).
    pub(super) fn without_arm(&mut self, events: &mut Events) {
        if self.mode != SlaveMode::Fault {
            self.set_mode(SlaveMode::Disabled, Reason::ArmDisabled, events);
        }
    }

    /// Every transition of this tick: first the rules all modes share, then the current
    /// mode's own (`Engaged`'s, then `Holding`'s, so that a disengage and the next engage's
    /// checks see the same tick, as they always have).
    pub(super) fn transitions(
        &mut self,
        input: &StepInput,
        arm: &MeasuredArm,
        now: u64,
        events: &mut Events,
    ) -> Next {
        if self.hold_from_arm {
            self.hold_from_arm = false;
            self.rest_at(arm.state.q_rad);
        }

        // Any mode → Fault on a fault the arm reports.
        if let Some(f) = input.arm_status.fault {
            let code = match f {
                ArmFault::EStop => FaultCode::EmergencyStop,
                _ => FaultCode::ArmFault,
            };
            self.raise_fault(code, &arm.state, events);
        }

        // Motors off → Disabled (a fault stays); no targets.
        if !input.arm_status.enabled {
            if self.mode != SlaveMode::Fault {
                self.anchor = None;
                self.set_mode(SlaveMode::Disabled, Reason::ArmDisabled, events);
            }
            self.rest_at(arm.state.q_rad);
            return Next::Idle;
        }
        // Disabled, motors on → Holding where the arm is.
        if self.mode == SlaveMode::Disabled {
            self.rest_at(arm.state.q_rad);
            self.operator.disarm();
            self.set_mode(SlaveMode::Holding, Reason::ArmEnabled, events);
        }

        if std::mem::take(&mut self.session_changed) && self.mode == SlaveMode::Engaged {
            self.enter_holding(Reason::SessionChanged, arm, events);
            self.operator.disarm();
        }

        // Fault → Holding only on an explicit reset, with the arm's own fault gone.
        if input.reset_fault && self.mode == SlaveMode::Fault && input.arm_status.fault.is_none() {
            self.fault = FaultCode::None;
            self.q_target = self.stopper.target();
            self.target_v = [0.0; JOINTS];
            self.tracking.reset();
            self.set_mode(SlaveMode::Holding, Reason::Reset, events);
            self.operator.disarm();
        }

        // An arm behind a network whose state is stale (or whose link is down) holds by
        // itself: no targets, Holding, and a new operator action once it is back.
        if input.arm_status.stale {
            if self.mode == SlaveMode::Engaged {
                self.enter_holding(Reason::ArmStale, arm, events);
            }
            if self.mode != SlaveMode::Fault {
                self.operator.disarm();
                self.rest_at(arm.state.q_rad);
            }
            return Next::Idle;
        }

        if self.mode == SlaveMode::Engaged {
            self.engaged_transitions(input, arm, now, events);
        }
        if self.mode == SlaveMode::Holding {
            self.holding_transitions(input, arm, now, events);
        }
        Next::Run
    }

    /// Leaving `Engaged`: shutdown, link loss, the watchdog, the operator button released,
    /// the clutch, a switch of control mode; a new engage epoch re-captures the offsets.
    fn engaged_transitions(
        &mut self,
        input: &StepInput,
        arm: &MeasuredArm,
        now: u64,
        events: &mut Events,
    ) {
        let cmd = self.last_cmd.map(|c| c.command);
        let anchor = self.anchor;
        if input.stop_requested {
            self.enter_holding(Reason::Shutdown, arm, events);
        } else if !input.link.ready() {
            self.enter_holding(Reason::LinkLost, arm, events);
        } else if !self.fresh(now) {
            let gap_ns = self.last_cmd.map_or(0, |c| now.saturating_sub(c.recv_ns));
            events.push(Event::WatchdogTimeout { gap_ns });
            self.enter_holding(Reason::Watchdog, arm, events);
        } else if let (Some(cmd), Some(anchor)) = (cmd, anchor) {
            if !cmd.buttons.operator_present {
                self.enter_holding(Reason::OperatorReleased, arm, events);
            } else if cmd.buttons.clutch {
                self.operator.clutch_pending = true;
                self.enter_holding(Reason::Clutch, arm, events);
            } else if cmd.mode != anchor.mode {
                self.enter_holding(Reason::ModeSwitch, arm, events);
            } else if cmd.engage_epoch != anchor.epoch {
                self.capture(&cmd, events);
            }
        }
    }

    /// Leaving `Holding` for `Engaged`: not shutting down, the link ready, a fresh command
    /// with the operator present and the clutch released, and a new operator action.
    fn holding_transitions(
        &mut self,
        input: &StepInput,
        arm: &MeasuredArm,
        now: u64,
        events: &mut Events,
    ) {
        if input.stop_requested || !input.link.ready() || !self.fresh(now) {
            return;
        }
        let Some(c) = self.last_cmd else { return };
        let resuming = !self.operator.rearmed && self.operator.resumes(&c.command);
        if !self.operator.rearmed && !resuming {
            return;
        }
        if c.command.buttons.operator_present && !c.command.buttons.clutch {
            let reason = if resuming {
                Reason::LinkResumed
            } else {
                Reason::OperatorEngaged
            };
            self.try_engage(&arm.state, reason, events);
        }
    }
}
