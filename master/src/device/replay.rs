//! Replay of a recorded session: the device reports the recorded samples verbatim and
//! ignores the forces written to it (there is no hand to push).
//!
//! Used to re-run a real operator's motion against a slave, or to feed the controller a
//! recording for regression tests. After the recording's end the device keeps the last pose
//! with both buttons released, so the controller disengages instead of holding a stale
//! command forever.

use nalgebra::{Point3, Vector3};
use teleop_kinematics::omni::OmniCalibration;

use super::recording::{Recording, RecordingKind};
use super::{
    check_force, DeviceButtons, DeviceError, DeviceInfo, DeviceSample, ForceCommand, HapticDevice,
};
use teleop_kinematics::omni::dh_to_raw;
use teleop_kinematics::omni::geometry::wrist_ik_device;

const NAME: &str = "replay";

/// A device that plays back a recording.
#[derive(Debug, Clone)]
pub struct ReplayDevice {
    recording: Recording,
    calibration: OmniCalibration,
    start_ns: Option<u64>,
    hint: usize,
    last_force_n: Vector3<f64>,
    finished: bool,
}

impl ReplayDevice {
    /// Plays `recording`; pose recordings are turned into raw angles with `calibration`
    /// (closed-form position IK, DH gimbal angles through the calibration's inverse).
    pub fn new(recording: Recording, calibration: OmniCalibration) -> ReplayDevice {
        ReplayDevice {
            recording,
            calibration,
            start_ns: None,
            hint: 0,
            last_force_n: Vector3::zeros(),
            finished: false,
        }
    }

    /// True once playback has passed the last row.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// The last force the controller asked for, N (for inspection).
    pub fn last_force_n(&self) -> Vector3<f64> {
        self.last_force_n
    }

    /// The sample at `now_ns` (time 0 = first call).
    pub fn sample_at(&mut self, now_ns: u64) -> DeviceSample {
        let start = *self.start_ns.get_or_insert(now_ns);
        let t_s = now_ns.saturating_sub(start) as f64 * 1e-9;
        self.finished = t_s > self.recording.duration_s();
        let row = self.recording.sample_at(t_s, &mut self.hint);
        let (joints_rad, gimbal_rad) = match self.recording.kind {
            RecordingKind::RawAngles => (row.values, row.gimbal_rad),
            RecordingKind::Pose => {
                let p = Point3::from(row.values);
                let q = wrist_ik_device(&p).q_rad;
                let g = row.gimbal_rad;
                let raw = dh_to_raw(&[q[0], q[1], q[2], g[0], g[1], g[2]], &self.calibration);
                (raw.joints_rad, raw.gimbal_rad)
            }
        };
        let buttons = match (self.finished, row.buttons) {
            (true, _) => DeviceButtons::default(),
            (false, Some([b1, b2])) => DeviceButtons {
                button1: b1,
                button2: b2,
            },
            (false, None) => DeviceButtons {
                button1: true,
                button2: false,
            },
        };
        DeviceSample {
            joints_rad,
            gimbal_rad,
            buttons,
            calibrated: true,
        }
    }
}

impl HapticDevice for ReplayDevice {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: NAME,
            max_force_n: None,
            max_damping_n_s_per_m: None,
            servo_rate_hz: 1000.0,
        }
    }

    fn finished(&self) -> bool {
        Self::finished(self)
    }

    fn read(&mut self, now_ns: u64) -> Result<DeviceSample, DeviceError> {
        Ok(self.sample_at(now_ns))
    }

    fn write_force(&mut self, force: &ForceCommand, _now_ns: u64) -> Result<(), DeviceError> {
        check_force(NAME, force)?;
        self.last_force_n = force.force_n;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_recording_is_played_verbatim_then_released() {
        let rec = Recording::parse(
            "t_s,j1_rad,j2_rad,j3_rad,g1_rad,g2_rad,g3_rad,button1,button2\n\
             0,0.1,0.2,0.3,0.4,0.5,0.6,1,0\n1,0.2,0.2,0.3,0.4,0.5,0.6,1,1\n",
        )
        .unwrap();
        let mut dev = ReplayDevice::new(rec, OmniCalibration::default());
        let s0 = dev.read(5_000).unwrap();
        assert_eq!(s0.joints_rad, [0.1, 0.2, 0.3]);
        assert!(s0.buttons.button1 && !s0.buttons.button2);
        let s1 = dev.read(5_000 + 1_000_000_000).unwrap();
        assert_eq!(s1.joints_rad, [0.2, 0.2, 0.3]);
        assert!(s1.buttons.button2);
        let s2 = dev.read(5_000 + 2_000_000_000).unwrap();
        assert!(dev.finished());
        assert_eq!(s2.buttons, DeviceButtons::default());
        assert!(dev
            .write_force(
                &ForceCommand {
                    force_n: Vector3::new(f64::NAN, 0.0, 0.0)
                },
                0
            )
            .is_err());
    }
}
