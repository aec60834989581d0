//! The simulated operator: a scripted hand holding a simulated Omni.
//!
//! The script says where the operator wants the stylus ([`script`]); the hand model pulls the
//! stylus there against the rendered force ([`hand`]); the buttons follow their own script
//! ([`buttons`]). The device reports what a real Omni would: raw actuator and gimbal angles
//! (through the closed-form position inverse kinematics and the inverse of the calibration),
//! so the controller runs its full chain on simulated input.
//!
//! Deterministic: the state depends only on the script, the config (including the seed of
//! the tremor) and the sequence of times the device is advanced to. Script time 0 is the
//! `now_ns` of the first call.

pub mod buttons;
pub mod hand;
pub mod script;

use nalgebra::{Point3, Vector3};
use rand_chacha::rand_core::{RngCore, SeedableRng};
use teleop_kinematics::omni::geometry::{
    wrist_ik_device, wrist_position_device_m, GIMBAL_LIMITS_RAD,
};
use teleop_kinematics::omni::{dh_to_raw, OmniCalibration};

use self::buttons::ButtonScript;
use self::hand::{HandParams, HandState};
use self::script::{Script, ScriptError, StylusTarget};
use super::{
    check_force, DeviceButtons, DeviceError, DeviceInfo, DeviceSample, ForceCommand, HapticDevice,
};

const NAME: &str = "sim";

/// Configuration of the simulated device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// The operator's hand.
    pub hand: HandParams,
    /// Calibration the simulated device "has": raw angles are produced through its inverse,
    /// so the controller must use the same one to recover the DH angles.
    pub calibration: OmniCalibration,
    /// Peak force the simulated device renders (and reports), N; larger forces are clamped
    /// in norm, as the vendor driver does.
    pub max_force_n: f64,
    /// Integration substep of the hand model, s.
    pub substep_s: f64,
    /// Amplitude of the physiological tremor force (two sines per axis, 8–12 Hz), N.
    pub tremor_force_n: f64,
    /// Seed of the tremor's frequencies and phases.
    pub seed: u64,
    /// Whether the device reports calibrated encoders.
    pub calibrated: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            hand: HandParams::default(),
            calibration: OmniCalibration::default(),
            max_force_n: 3.3,
            substep_s: 2.5e-4,
            tremor_force_n: 0.0,
            seed: 0,
            calibrated: true,
        }
    }
}

/// Errors building a simulated device.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// The script is invalid.
    #[error(transparent)]
    Script(#[from] ScriptError),
    /// A config value is out of range.
    #[error("sim config `{field}` = {value} is invalid: {reason}")]
    Invalid {
        /// Field.
        field: &'static str,
        /// Value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
}

#[derive(Debug, Clone, Copy)]
struct Tremor {
    freq_hz: [[f64; 2]; 3],
    phase_rad: [[f64; 2]; 3],
}

impl Tremor {
    fn new(seed: u64) -> Tremor {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut unit = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut freq_hz = [[0.0; 2]; 3];
        let mut phase_rad = [[0.0; 2]; 3];
        for axis in 0..3 {
            for k in 0..2 {
                freq_hz[axis][k] = 8.0 + 4.0 * unit();
                phase_rad[axis][k] = core::f64::consts::TAU * unit();
            }
        }
        Tremor { freq_hz, phase_rad }
    }

    fn force_n(&self, amplitude_n: f64, t_s: f64) -> Vector3<f64> {
        if amplitude_n == 0.0 {
            return Vector3::zeros();
        }
        Vector3::from_fn(|axis, _| {
            (0..2)
                .map(|k| {
                    let w = core::f64::consts::TAU * self.freq_hz[axis][k];
                    0.5 * amplitude_n * (w * t_s + self.phase_rad[axis][k]).sin()
                })
                .sum()
        })
    }
}

/// The simulated device.
#[derive(Debug, Clone)]
pub struct SimDevice {
    config: SimConfig,
    script: Script,
    tremor: Tremor,
    hand: HandState,
    target: StylusTarget,
    /// Time of the first advance, ns.
    start_ns: Option<u64>,
    /// Script time the hand state is at, s.
    t_s: f64,
    force_n: Vector3<f64>,
    replay_hint: usize,
    q_dh_rad: [f64; 6],
    at_stop: bool,
}

impl SimDevice {
    /// A simulated device running `script` with `config`.
    pub fn new(script: Script, config: SimConfig) -> Result<SimDevice, SimError> {
        script.validate()?;
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(SimError::Invalid {
                    field,
                    value,
                    reason: "must be a positive number",
                })
            }
        };
        positive("hand.mass_kg", config.hand.mass_kg)?;
        positive("hand.stiffness_n_per_m", config.hand.stiffness_n_per_m)?;
        positive("max_force_n", config.max_force_n)?;
        positive("substep_s", config.substep_s)?;
        if !(config.hand.damping_n_s_per_m.is_finite() && config.hand.damping_n_s_per_m >= 0.0) {
            return Err(SimError::Invalid {
                field: "hand.damping_n_s_per_m",
                value: config.hand.damping_n_s_per_m,
                reason: "must be zero or positive",
            });
        }
        if !(config.tremor_force_n.is_finite() && config.tremor_force_n >= 0.0) {
            return Err(SimError::Invalid {
                field: "tremor_force_n",
                value: config.tremor_force_n,
                reason: "must be zero or positive",
            });
        }
        let mut hint = 0;
        let target = script.target_at(0.0, &mut hint);
        let mut device = SimDevice {
            config,
            tremor: Tremor::new(config.seed),
            hand: HandState::at_rest(target.position_m),
            target,
            script,
            start_ns: None,
            t_s: 0.0,
            force_n: Vector3::zeros(),
            replay_hint: hint,
            q_dh_rad: [0.0; 6],
            at_stop: false,
        };
        device.update_joints();
        Ok(device)
    }

    /// A built-in script by name ([`script::SCRIPT_NAMES`]) with the default config.
    pub fn named(name: &str) -> Result<SimDevice, SimError> {
        SimDevice::new(Script::named(name)?, SimConfig::default())
    }

    /// Replaces the button script (for tests that engage, clutch and release on cue).
    pub fn set_buttons(&mut self, buttons: ButtonScript) {
        self.script.buttons = buttons;
    }

    /// Advances the hand model to `now_ns` (no-op for times not after the current one).
    pub fn advance_to(&mut self, now_ns: u64) {
        let start = *self.start_ns.get_or_insert(now_ns);
        let t_end = now_ns.saturating_sub(start) as f64 * 1e-9;
        while self.t_s < t_end - 1e-12 {
            let dt = self.config.substep_s.min(t_end - self.t_s);
            let t_next = self.t_s + dt;
            let next = self.script.target_at(t_next, &mut self.replay_hint);
            let target_velocity = (next.position_m - self.target.position_m) / dt;
            let external = self.force_n + self.tremor.force_n(self.config.tremor_force_n, t_next);
            self.hand.step(
                &self.config.hand,
                &next.position_m,
                &target_velocity,
                &external,
                dt,
            );
            self.target = next;
            self.t_s = t_next;
            self.update_joints();
        }
    }

    /// Converts the hand position to joint angles; a target outside the mechanism's range
    /// meets a mechanical stop (the stylus stays at the nearest reachable point, at rest).
    fn update_joints(&mut self) {
        let ik = wrist_ik_device(&self.hand.position_m);
        if ik.clamped {
            self.hand = HandState::at_rest(wrist_position_device_m(&ik.q_rad));
        }
        self.at_stop = ik.clamped;
        let g = self.target.gimbal_rad;
        self.q_dh_rad = [
            ik.q_rad[0],
            ik.q_rad[1],
            ik.q_rad[2],
            g[0].clamp(GIMBAL_LIMITS_RAD[0].0, GIMBAL_LIMITS_RAD[0].1),
            g[1].clamp(GIMBAL_LIMITS_RAD[1].0, GIMBAL_LIMITS_RAD[1].1),
            g[2].clamp(GIMBAL_LIMITS_RAD[2].0, GIMBAL_LIMITS_RAD[2].1),
        ];
    }

    /// The sample the device reports now.
    pub fn sample(&self) -> DeviceSample {
        let raw = dh_to_raw(&self.q_dh_rad, &self.config.calibration);
        DeviceSample {
            joints_rad: raw.joints_rad,
            gimbal_rad: raw.gimbal_rad,
            buttons: self.buttons(),
            calibrated: self.config.calibrated,
        }
    }

    /// Buttons now.
    pub fn buttons(&self) -> DeviceButtons {
        self.script.buttons.at(self.t_s)
    }

    /// Applies a force (clamped to the device's peak, as its driver would).
    pub fn apply_force(&mut self, force_n: &Vector3<f64>) {
        let norm = force_n.norm();
        self.force_n = if norm > self.config.max_force_n {
            force_n * (self.config.max_force_n / norm)
        } else {
            *force_n
        };
    }

    /// Stylus (wrist-centre) position, device axes, m.
    pub fn stylus_position_m(&self) -> Point3<f64> {
        self.hand.position_m
    }

    /// Stylus velocity, m/s.
    pub fn stylus_velocity_m_s(&self) -> Vector3<f64> {
        self.hand.velocity_m_s
    }

    /// DH angles the device is at, rad.
    pub fn dh_angles_rad(&self) -> [f64; 6] {
        self.q_dh_rad
    }

    /// Where the operator wants the stylus now.
    pub fn target(&self) -> StylusTarget {
        self.target
    }

    /// The force acting on the stylus, N.
    pub fn applied_force_n(&self) -> Vector3<f64> {
        self.force_n
    }

    /// Whether the stylus is at a mechanical stop.
    pub fn at_mechanical_stop(&self) -> bool {
        self.at_stop
    }

    /// Script time, s.
    pub fn script_time_s(&self) -> f64 {
        self.t_s
    }

    /// The script.
    pub fn script(&self) -> &Script {
        &self.script
    }

    /// True once the script has run to its end.
    pub fn finished(&self) -> bool {
        self.t_s >= self.script.duration_s()
    }

    /// Changes the hand from now on (a grip that tightens, or a hand that lets go: zero
    /// stiffness and damping leave the stylus to its mass and the rendered force).
    pub fn set_hand(&mut self, hand: HandParams) {
        self.config.hand = hand;
    }

    /// The config.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }
}

impl HapticDevice for SimDevice {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: NAME,
            max_force_n: Some(self.config.max_force_n),
            max_damping_n_s_per_m: None,
            servo_rate_hz: 1000.0,
        }
    }

    fn finished(&self) -> bool {
        Self::finished(self)
    }

    fn read(&mut self, now_ns: u64) -> Result<DeviceSample, DeviceError> {
        self.advance_to(now_ns);
        Ok(self.sample())
    }

    fn write_force(&mut self, force: &ForceCommand, now_ns: u64) -> Result<(), DeviceError> {
        check_force(NAME, force)?;
        if self.start_ns.is_some() {
            self.advance_to(now_ns);
        }
        self.apply_force(&force.force_n);
        Ok(())
    }
}
