//! The brake for a silent stream: an engaged arm whose commands stopped arriving is brought
//! to rest before it passes the last one, without waiting for the watchdog.
//!
//! Why a brake of its own: when a blackout freezes the command in the middle of a fast
//! stroke, the target sits on that command while the arm still runs toward it at the
//! stroke's speed. The arm's position servo has momentum: the fault campaign saw the physics
//! arm reach its last command at 0.3 m/s, a tenth of a second before the watchdog held it,
//! and end 6.7 mm past it. Stopping there at that speed would need several m/s²; stopping
//! 30 mm earlier, when the silence began, needs the controlled stop's ordinary deceleration.
//!
//! The brake acts only when the commands are silent *and* the controlled stop started now,
//! from the arm's measured position and velocity, would end within a margin of the last
//! command (its predicted stop point, plus the servo's lag at the arm's speed), and the arm
//! heads there fast enough for its servo to overshoot. Silent means two command periods
//! without one, however the link has bunched them. The feedforward's own test widens with
//! the recent arrival gaps, and one 80 ms loss burst widened it past the watchdog (two
//! campaign runs then ran 4–5 mm past their commands); widening it by the link's jitter
//! instead let two others run 2–4 mm past. Two bare periods also fall in the ordinary gaps
//! of a jittery or bunched stream; the brake's two floors (the arm more than 1 cm from the
//! command, heading there faster than 0.2 m/s) keep it out of those, and experiment A tracks
//! as without a brake (6.8 mm at 500 ± 50 ms, docs/force-feedback.md). A burst far from the
//! command costs nothing; a burst near it stops the arm a little early, and the next command
//! takes it on from where its targets are, as after any tick.

use nalgebra::Vector3;

use super::safety::Stopper;
use super::{Controller, MeasuredArm};
use crate::arm::{ArmState, JOINTS};

/// Distance short of the last command at which a predicted stop already counts as reaching
/// it, m: the campaign's bound on a held arm past its command is 1 mm; the brake starts
/// with that much again to spare.
const BRAKE_MARGIN_M: f64 = 0.002;

/// Tip speed toward the command below which the brake leaves the arm to CLIK, m/s. The
/// servo's momentum carried the physics arm about 19 mm past a frozen command per m/s of
/// approach (6.7 mm at 0.35 m/s); the campaign's overshoots were all in strokes above
/// 0.3 m/s. Slower approaches are where an arm presses a surface (braking there lets go of
/// the press) and where ordinary teleoperation runs: at 0.05 m/s the brake also fired in
/// the gaps a flood of forged commands put into the real stream, and doubled the arm's
/// error to the master's path.
const BRAKE_MIN_SPEED_M_S: f64 = 0.2;

/// Distance from the last command below which the brake leaves the arm to CLIK, m. Run 182's
/// arm was 39 mm behind its command when the blackout began; an arm that tracks within a
/// centimetre (the kinematic arm in the authority tests, during a flood of forged commands
/// that bunches the real ones) was braked in every gap and left the master's path by 6 mm.
const BRAKE_MIN_GAP_M: f64 = 0.01;

/// Time step of the finite difference that turns joint speeds into the tip's speed, s.
const VELOCITY_PROBE_S: f64 = 1e-3;

impl Controller {
    /// The brake's targets for this engaged tick, or `None` to run CLIK as usual.
    ///
    /// `silent`: no command for longer than the stream's usual gap (the feedforward's test);
    /// `commanded_m`: the last command's position in the base frame.
    pub(super) fn silence_brake(
        &mut self,
        measured: &MeasuredArm,
        silent: bool,
        commanded_m: Vector3<f64>,
        dt_s: f64,
    ) -> Option<[f64; JOINTS]> {
        if !silent {
            self.braking = false;
            return None;
        }
        if !self.braking {
            let arm = &measured.state;
            let v = self.clamped_arm_velocity(arm);
            if !self.stop_reaches(measured, &v, commanded_m) {
                return None;
            }
            self.braking = true;
            self.stopper = Stopper::new(arm.q_rad, v);
            // The targets move back to the arm (toward it, never away): the rate limits
            // start from there, as for a hold.
            self.q_target = arm.q_rad;
        }
        Some(self.stopper.step(dt_s, &self.config.stop_decel_rad_s2))
    }

    /// The arm's joint speeds, clamped to the speed limits (where a stop starts).
    pub(super) fn clamped_arm_velocity(&self, arm: &ArmState) -> [f64; JOINTS] {
        core::array::from_fn(|i| {
            let vmax = self.velocity_rad_s[i] * self.config.speed_ratio;
            arm.qd_rad_s[i].clamp(-vmax, vmax)
        })
    }

    /// Whether the controlled stop started now from the arm would end within
    /// [`BRAKE_MARGIN_M`] plus the servo's lag of the last command, along the way to it.
    fn stop_reaches(
        &self,
        measured: &MeasuredArm,
        v: &[f64; JOINTS],
        commanded_m: Vector3<f64>,
    ) -> bool {
        let arm = &measured.state;
        let decel = &self.config.stop_decel_rad_s2;
        let stop_q: [f64; JOINTS] = core::array::from_fn(|i| {
            if decel[i] > 0.0 {
                arm.q_rad[i] + v[i] * v[i].abs() / (2.0 * decel[i])
            } else {
                arm.q_rad[i]
            }
        });
        let arm_m = measured.ee_m();
        let to_cmd = commanded_m - arm_m;
        let gap_m = to_cmd.norm();
        if gap_m <= f64::EPSILON {
            return false;
        }
        if gap_m <= BRAKE_MIN_GAP_M {
            // An arm that close follows its command; its servo's momentum is not the risk.
            return false;
        }
        let toward = to_cmd / gap_m;
        let probe: [f64; JOINTS] = core::array::from_fn(|i| arm.q_rad[i] + v[i] * VELOCITY_PROBE_S);
        let speed_m_s =
            (self.fk(&probe).translation.vector - arm_m).dot(&toward) / VELOCITY_PROBE_S;
        if speed_m_s <= BRAKE_MIN_SPEED_M_S {
            // Not heading for the command, or too slowly to pass it.
            return false;
        }
        let servo_lag_s = self.config.feedforward.map_or(0.0, |ff| ff.servo_lag_s);
        let stop_m = self.fk(&stop_q).translation.vector;
        let past_m = (stop_m - commanded_m).dot(&toward) + speed_m_s * servo_lag_s;
        past_m >= -BRAKE_MARGIN_M
    }
}
