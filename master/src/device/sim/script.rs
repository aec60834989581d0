//! Scripted operator motions, in the device's own workspace.
//!
//! A script says where the operator's hand wants the stylus at each instant: the wrist-centre
//! position in the Omni's device axes (x to the operator's right, y up, z toward the operator;
//! metres, origin where the waist and shoulder axes meet) and the DH gimbal angles `q4..q6`. The hand
//! model then pulls the stylus there, against whatever force the master renders. Defining the
//! motions in the device workspace (not in the slave's) keeps the whole mapping chain —
//! raw angles → DH → FK → eq. 3 → eq. 5 — in the loop, as with a real operator.
//!
//! Every motion starts and ends at rest (minimum-jerk profiles), so the slave is never asked
//! for a step.

use nalgebra::{Point3, Vector3};

use super::buttons::ButtonScript;
use crate::device::recording::{Recording, RecordingKind};
use teleop_kinematics::omni::geometry::wrist_position_device_m;
use teleop_kinematics::omni::{raw_to_dh, OmniCalibration, OmniRawAngles};

/// DH angles of the default workspace centre (q1, q2, q3): upper arm raised 0.7 rad, forearm
/// at right angles to it, so every scripted motion below stays well inside the reach.
pub const DEFAULT_CENTER_Q_RAD: [f64; 3] = [0.0, 0.7, 0.0];

/// Where the hand wants the stylus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StylusTarget {
    /// Wrist-centre position, device axes, m.
    pub position_m: Point3<f64>,
    /// DH gimbal angles q4..q6, rad.
    pub gimbal_rad: [f64; 3],
}

/// Experiment A of the paper (section V.A): a slow translation, then a turn of the stylus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentA {
    /// Displacement of the translation, m (device frame).
    pub translation_m: Vector3<f64>,
    /// Duration of the translation, s.
    pub translate_s: f64,
    /// Pause between translation and turn, s.
    pub pause_s: f64,
    /// Change of the DH gimbal angles during the turn, rad.
    pub turn_rad: [f64; 3],
    /// Duration of the turn, s.
    pub turn_s: f64,
}

impl Default for ExperimentA {
    fn default() -> Self {
        ExperimentA {
            translation_m: Vector3::new(0.05, 0.02, -0.03),
            translate_s: 4.0,
            pause_s: 1.0,
            turn_rad: [0.6, 0.3, 0.0],
            turn_s: 3.0,
        }
    }
}

/// A motion of the stylus, relative to the script's centre.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Motion {
    /// Stay at the centre.
    Hold,
    /// The paper's experiment A.
    ExperimentA(ExperimentA),
    /// A horizontal circle (device x–z plane) starting at the centre.
    Circle {
        /// Radius, m.
        radius_m: f64,
        /// Time per turn, s.
        period_s: f64,
        /// Number of turns.
        turns: f64,
    },
    /// A horizontal figure eight (Lissajous 1:2 in the device x–z plane) through the centre.
    FigureEight {
        /// Half width along device x (left–right), m.
        half_width_m: f64,
        /// Half depth along device z (toward–away from the operator), m.
        half_height_m: f64,
        /// Time per figure, s.
        period_s: f64,
        /// Number of figures.
        loops: f64,
    },
    /// Straight down (device −y) by `depth_m`, hold, and back up: with a table under
    /// the slave this presses the arm into it.
    PushDown {
        /// Depth, m.
        depth_m: f64,
        /// Time to go down (and to come back), s.
        move_s: f64,
        /// Time held at the bottom, s.
        hold_s: f64,
    },
    /// A recorded trajectory (pose or raw angles), followed by the hand.
    Replay(Recording),
}

/// A complete operator script: motion, buttons, timing.
#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    /// Name (for logs and reports).
    pub name: String,
    /// Motion relative to `center`.
    pub motion: Motion,
    /// Buttons over time.
    pub buttons: ButtonScript,
    /// Wrist-centre position the motion is relative to, device axes, m.
    pub center_m: Point3<f64>,
    /// Script time at which the motion starts, s (before it the hand holds the start).
    pub motion_start_s: f64,
    /// Time after the motion ends that the script still runs, s.
    pub tail_s: f64,
}

/// Names accepted by [`Script::named`].
pub const SCRIPT_NAMES: [&str; 6] = [
    "experiment-a",
    "circle",
    "figure-eight",
    "push-down",
    "contact",
    "hold",
];

/// Errors building a script.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScriptError {
    /// Unknown script name.
    #[error("unknown script `{name}` (known: experiment-a, circle, figure-eight, push-down, contact, hold; or a CSV file via replay)")]
    UnknownName {
        /// The name given.
        name: String,
    },
    /// A parameter out of range.
    #[error("script parameter `{field}` = {value} is invalid: {reason}")]
    Invalid {
        /// Field.
        field: &'static str,
        /// Value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
}

impl Script {
    /// A script with the defaults of `motion`: operator present from 0.5 s on, motion from
    /// 1.5 s (after the force ramp), 1 s of tail.
    pub fn new(name: &str, motion: Motion) -> Script {
        Script {
            name: name.to_string(),
            motion,
            buttons: ButtonScript::present_from(0.5),
            center_m: wrist_position_device_m(&DEFAULT_CENTER_Q_RAD),
            motion_start_s: 1.5,
            tail_s: 1.0,
        }
    }

    /// One of the built-in scripts ([`SCRIPT_NAMES`]) with its default parameters.
    pub fn named(name: &str) -> Result<Script, ScriptError> {
        let motion = match name {
            "experiment-a" => Motion::ExperimentA(ExperimentA::default()),
            "circle" => Motion::Circle {
                radius_m: 0.04,
                period_s: 6.0,
                turns: 2.0,
            },
            "figure-eight" => Motion::FigureEight {
                half_width_m: 0.05,
                half_height_m: 0.03,
                period_s: 8.0,
                loops: 1.0,
            },
            "push-down" => Motion::PushDown {
                depth_m: 0.04,
                move_s: 2.0,
                hold_s: 2.0,
            },
            "hold" => Motion::Hold,
            "contact" => return Ok(Script::contact()),
            other => {
                return Err(ScriptError::UnknownName {
                    name: other.to_string(),
                })
            }
        };
        let script = Script::new(name, motion);
        script.validate()?;
        Ok(script)
    }

    /// The delay sweep's contact task (`teleop-lab experiment delay-sweep`): from 2 s on,
    /// 60 mm down in 2 s (at the default mapping the arm presses into the simulator's table),
    /// 20 s held there, 2 s back up, 2 s at rest.
    pub fn contact() -> Script {
        let mut s = Script::new(
            "contact",
            Motion::PushDown {
                depth_m: 0.06,
                move_s: 2.0,
                hold_s: 20.0,
            },
        );
        s.motion_start_s = 2.0;
        s.tail_s = 2.0;
        s
    }

    /// A script that follows a recording; buttons come from the recording when it has them.
    /// Raw-angle recordings are converted with `cal`; the motion is absolute (not relative
    /// to a centre) and starts at once.
    pub fn replay(recording: Recording, cal: &OmniCalibration) -> Script {
        let buttons = ButtonScript::from_recording(&recording)
            .unwrap_or_else(|| ButtonScript::present_from(0.5));
        let recording = to_pose_recording(recording, cal);
        Script {
            name: "replay".to_string(),
            motion: Motion::Replay(recording),
            buttons,
            center_m: Point3::origin(),
            motion_start_s: 0.0,
            tail_s: 1.0,
        }
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), ScriptError> {
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ScriptError::Invalid {
                    field,
                    value,
                    reason: "must be a positive number",
                })
            }
        };
        let non_negative = |field: &'static str, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(ScriptError::Invalid {
                    field,
                    value,
                    reason: "must be zero or positive",
                })
            }
        };
        non_negative("motion_start_s", self.motion_start_s)?;
        non_negative("tail_s", self.tail_s)?;
        match &self.motion {
            Motion::Hold | Motion::Replay(_) => Ok(()),
            Motion::ExperimentA(a) => {
                positive("translate_s", a.translate_s)?;
                positive("turn_s", a.turn_s)?;
                non_negative("pause_s", a.pause_s)
            }
            Motion::Circle {
                radius_m,
                period_s,
                turns,
            } => {
                positive("radius_m", *radius_m)?;
                positive("period_s", *period_s)?;
                positive("turns", *turns)
            }
            Motion::FigureEight {
                half_width_m,
                half_height_m,
                period_s,
                loops,
            } => {
                positive("half_width_m", *half_width_m)?;
                positive("half_height_m", *half_height_m)?;
                positive("period_s", *period_s)?;
                positive("loops", *loops)
            }
            Motion::PushDown {
                depth_m,
                move_s,
                hold_s,
            } => {
                positive("depth_m", *depth_m)?;
                positive("move_s", *move_s)?;
                non_negative("hold_s", *hold_s)
            }
        }
    }

    /// Duration of the motion itself, s.
    pub fn motion_duration_s(&self) -> f64 {
        match &self.motion {
            Motion::Hold => 0.0,
            Motion::ExperimentA(a) => a.translate_s + a.pause_s + a.turn_s,
            Motion::Circle {
                period_s, turns, ..
            } => period_s * turns,
            Motion::FigureEight {
                period_s, loops, ..
            } => period_s * loops,
            Motion::PushDown { move_s, hold_s, .. } => 2.0 * move_s + hold_s,
            Motion::Replay(r) => r.duration_s(),
        }
    }

    /// Total script length, s: start delay, motion, tail.
    pub fn duration_s(&self) -> f64 {
        self.motion_start_s + self.motion_duration_s() + self.tail_s
    }

    /// Where the hand wants the stylus at script time `t_s`. `hint` speeds up replay lookups.
    pub fn target_at(&self, t_s: f64, hint: &mut usize) -> StylusTarget {
        let t = (t_s - self.motion_start_s).max(0.0);
        let (offset, gimbal_rad) = match &self.motion {
            Motion::Hold => (Vector3::zeros(), [0.0; 3]),
            Motion::ExperimentA(a) => {
                let s_move = min_jerk(t / a.translate_s);
                let s_turn = min_jerk((t - a.translate_s - a.pause_s) / a.turn_s);
                (
                    a.translation_m * s_move,
                    core::array::from_fn(|i| a.turn_rad[i] * s_turn),
                )
            }
            Motion::Circle {
                radius_m,
                period_s,
                turns,
            } => {
                // Phase runs with a min-jerk profile so the circle starts and ends at rest;
                // the path starts at the centre and circles around (centre + r, 0).
                let total = period_s * turns;
                let phase = core::f64::consts::TAU * turns * min_jerk(t / total);
                let o = Vector3::new(radius_m * (1.0 - phase.cos()), 0.0, radius_m * phase.sin());
                (o, [0.0; 3])
            }
            Motion::FigureEight {
                half_width_m,
                half_height_m,
                period_s,
                loops,
            } => {
                let total = period_s * loops;
                let phase = core::f64::consts::TAU * loops * min_jerk(t / total);
                let o = Vector3::new(
                    half_width_m * phase.sin(),
                    0.0,
                    half_height_m * (2.0 * phase).sin(),
                );
                (o, [0.0; 3])
            }
            Motion::PushDown {
                depth_m,
                move_s,
                hold_s,
            } => {
                let down = min_jerk(t / move_s);
                let up = min_jerk((t - move_s - hold_s) / move_s);
                (Vector3::new(0.0, -depth_m * (down - up), 0.0), [0.0; 3])
            }
            Motion::Replay(r) => {
                let s = r.sample_at(t, hint);
                (Vector3::from(s.values), s.gimbal_rad)
            }
        };
        StylusTarget {
            position_m: self.center_m + offset,
            gimbal_rad,
        }
    }
}

/// Minimum-jerk profile 0 → 1 over `s` in [0, 1] (held outside).
fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// Converts a raw-angle recording to wrist positions and DH gimbal angles.
fn to_pose_recording(recording: Recording, cal: &OmniCalibration) -> Recording {
    match recording.kind {
        RecordingKind::Pose => recording,
        RecordingKind::RawAngles => Recording {
            kind: RecordingKind::Pose,
            samples: recording
                .samples
                .into_iter()
                .map(|mut s| {
                    let q = raw_to_dh(
                        &OmniRawAngles {
                            joints_rad: s.values,
                            gimbal_rad: s.gimbal_rad,
                        },
                        cal,
                    );
                    let p = wrist_position_device_m(&[q[0], q[1], q[2]]);
                    s.values = [p.x, p.y, p.z];
                    s.gimbal_rad = [q[3], q[4], q[5]];
                    s
                })
                .collect(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_named_script_starts_and_ends_at_rest_at_its_centre_or_end() {
        for name in SCRIPT_NAMES {
            let s = Script::named(name).unwrap();
            let mut hint = 0;
            let start = s.target_at(0.0, &mut hint);
            assert_eq!(start.position_m, s.center_m, "{name}");
            // At rest at both ends: two close samples agree.
            let end_t = s.duration_s();
            let a = s.target_at(end_t - 0.001, &mut hint);
            let b = s.target_at(end_t, &mut hint);
            assert!((a.position_m - b.position_m).norm() < 1e-9, "{name}");
            let c = s.target_at(s.motion_start_s + 1e-3, &mut hint);
            assert!((c.position_m - start.position_m).norm() < 1e-6, "{name}");
        }
    }

    #[test]
    fn experiment_a_translates_then_turns() {
        let s = Script::named("experiment-a").unwrap();
        let Motion::ExperimentA(a) = s.motion.clone() else {
            panic!("not experiment A")
        };
        let mut hint = 0;
        let after_move = s.target_at(s.motion_start_s + a.translate_s, &mut hint);
        assert!((after_move.position_m - (s.center_m + a.translation_m)).norm() < 1e-12);
        assert_eq!(after_move.gimbal_rad, [0.0; 3]);
        let end = s.target_at(s.duration_s(), &mut hint);
        assert_eq!(end.gimbal_rad, a.turn_rad);
        assert!((end.position_m - after_move.position_m).norm() < 1e-12);
    }

    #[test]
    fn circle_keeps_its_radius_and_push_down_returns() {
        let s = Script::named("circle").unwrap();
        let mut hint = 0;
        let ring_center = s.center_m + Vector3::new(0.04, 0.0, 0.0);
        for k in 0..100 {
            let p = s.target_at(s.motion_start_s + 0.12 * k as f64, &mut hint);
            assert!(((p.position_m - ring_center).norm() - 0.04).abs() < 1e-12);
        }
        let s = Script::named("push-down").unwrap();
        let bottom = s.target_at(s.motion_start_s + 3.0, &mut hint);
        assert!((bottom.position_m.y - (s.center_m.y - 0.04)).abs() < 1e-12);
        let back = s.target_at(s.duration_s(), &mut hint);
        assert!((back.position_m - s.center_m).norm() < 1e-12);
    }

    #[test]
    fn unknown_names_and_bad_parameters_are_refused() {
        assert!(matches!(
            Script::named("spiral"),
            Err(ScriptError::UnknownName { .. })
        ));
        let mut s = Script::named("circle").unwrap();
        s.motion = Motion::Circle {
            radius_m: -1.0,
            period_s: 1.0,
            turns: 1.0,
        };
        let err = s.validate().unwrap_err();
        assert!(err.to_string().contains("radius_m"), "{err}");
    }
}
