//! Scenarios as data: a TOML file names the operator's script, the control mode, the link in
//! each direction, the rates, gains and the scene, so an experiment is reviewed as a file and
//! rerun bit for bit.

use crate::link_model::Impairment;
use nalgebra::Vector3;
use serde::Deserialize;
use teleop_master::control::{ControlConfig as MasterConfig, DesiredVariant, PassivityScheme};
use teleop_master::device::sim::hand::HandParams;
use teleop_master::device::sim::script::{ExperimentA, Motion, Script};
use teleop_master::device::sim::SimConfig as DeviceConfig;
use teleop_protocol::ControlMode;
use teleop_slave::arm::sim::{Scene, SimConfig as ArmSimConfig};
use teleop_slave::control::ControlConfig as SlaveConfig;

/// Which simulated arm the slave drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ArmBackend {
    /// rapier3d physics: masses, PD motors, gravity, contacts.
    #[default]
    Physics,
    /// Rate-limited kinematic follower.
    Kinematic,
}

/// The link in both directions.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct LinkScenario {
    /// Master → slave.
    pub forward: Impairment,
    /// Slave → master.
    pub backward: Impairment,
}

impl LinkScenario {
    /// The same impairment both ways.
    pub fn symmetric(i: Impairment) -> Self {
        Self {
            forward: i.clone(),
            backward: i,
        }
    }
}

/// A harness run, as a TOML file describes it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Name, for reports.
    pub name: String,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Seed of the link and the operator's tremor.
    pub seed: u64,
    /// Operator script (`experiment-a`, `circle`, `figure-eight`, `push-down`, `hold`,
    /// `move-hold`, `contact`).
    pub script: String,
    /// `task-space` (CLIK) or `joint-space` (direct angle mapping).
    pub mode: ModeName,
    /// The arm.
    pub arm: ArmBackend,
    /// Master servo rate, Hz.
    pub master_rate_hz: f64,
    /// Command send rate, Hz (a divisor of the servo rate).
    pub command_rate_hz: f64,
    /// Slave control rate, Hz.
    pub slave_rate_hz: f64,
    /// The slave's clock minus the master's, ns (clocks are never assumed equal).
    pub slave_clock_offset_ns: u64,
    /// `K_f` of eq. 10, N/m.
    pub k_f_n_per_m: f64,
    /// Which desired position eq. 10 uses: `echoed` or `current`.
    pub desired: DesiredName,
    /// Measured round trip above which the master suspends the `echoed` variant and renders
    /// `current`, ms (0: never suspended; default the master's, 5 ms).
    pub echoed_max_rtt_ms: f64,
    /// Factor of the damping scheduled from the RTT (`B ≥ factor·K_dev·τ`, at least 0.2172).
    pub passivity_factor: f64,
    /// Schedule the master's damping from the round trip (false: no damping, full stiffness).
    /// With `passivity_observer = false` too, the master renders plain eq. 10.
    pub damping_schedule: bool,
    /// The master's time-domain passivity controller injects damping when the observed port
    /// energy goes negative (false: it only observes).
    pub passivity_observer: bool,
    /// Largest energy the passivity observer credits the port with, J.
    pub passivity_max_stored_energy_j: f64,
    /// Which passivity scheme guards the channel: `one-port` (the master's observer, with
    /// the RTT-scheduled damping; the slave's controller off) or `two-port` (the master's and
    /// the slave's ports of the two-port controller).
    pub passivity_scheme: SchemeName,
    /// The slave's velocity feedforward and servo lead (off: the paper's CLIK law alone).
    pub slave_feedforward: bool,
    /// The operator's hand holding the stylus.
    pub hand: HandScenario,
    /// Parameters of the `move-hold` script.
    pub move_hold: MoveHold,
    /// Parameters of the `contact` script.
    pub contact: Contact,
    /// Amplitude of the operator's tremor, N.
    pub tremor_force_n: f64,
    /// The link.
    pub link: LinkScenario,
    /// The scene around the arm (physics backend).
    pub scene: Option<Scene>,
    /// The damping the master renders at the stylus when it is not scheduled from the round
    /// trip (`damping_schedule = false`), N·s/m (default the master's, 0).
    pub min_damping_n_s_per_m: f64,
    /// The perceptual deadband both senders gate their messages with (default: off, every
    /// message sent).
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    /// Run time at which the hand lets go of the stylus (its grip's stiffness and damping
    /// drop to zero; the deadman stays pressed, as a slipping grip on a held button does),
    /// s; `None`: it holds to the end.
    pub let_go_s: Option<f64>,
}

/// The operator's hand: a mass pulled toward the scripted position by a spring and a damper
/// ([`HandParams`]); a light grip has little of either.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandScenario {
    /// Effective mass of hand and stylus, kg.
    pub mass_kg: f64,
    /// Grip stiffness, N/m.
    pub stiffness_n_per_m: f64,
    /// Grip damping, N·s/m.
    pub damping_n_s_per_m: f64,
}

impl Default for HandScenario {
    fn default() -> Self {
        let h = HandParams::default();
        Self {
            mass_kg: h.mass_kg,
            stiffness_n_per_m: h.stiffness_n_per_m,
            damping_n_s_per_m: h.damping_n_s_per_m,
        }
    }
}

impl HandScenario {
    /// A light fingertip grip (0.1 kg, 100 N/m, 1 N·s/m; damping ratio 0.16).
    pub fn light() -> Self {
        Self {
            mass_kg: 0.1,
            stiffness_n_per_m: 100.0,
            damping_n_s_per_m: 1.0,
        }
    }

    /// Fingertips barely holding the stylus (0.1 kg, 100 N/m, 0.2 N·s/m; damping ratio
    /// 0.03): the hand adds almost no damping of its own, so whatever energy the master
    /// gives out shows as motion. The worst case a renderer must stay stable with.
    pub fn barely_holding() -> Self {
        Self {
            damping_n_s_per_m: 0.2,
            ..Self::light()
        }
    }
}

/// The `move-hold` script: the hand moves the stylus by `displacement_m` (minimum jerk, in
/// `move_s`), then holds still for `hold_s`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MoveHold {
    /// Displacement, device axes (x right, y up, z toward the operator), m.
    pub displacement_m: [f64; 3],
    /// Script time at which the move starts, s (after the force has ramped in).
    pub start_s: f64,
    /// Duration of the move, s.
    pub move_s: f64,
    /// Time held still after the move, s.
    pub hold_s: f64,
}

impl Default for MoveHold {
    /// 40 mm to the right in 0.4 s (peak 0.19 m/s), from 2 s on, then 6 s still.
    fn default() -> Self {
        Self {
            displacement_m: [0.04, 0.0, 0.0],
            start_s: 2.0,
            move_s: 0.4,
            hold_s: 6.0,
        }
    }
}

impl MoveHold {
    /// Script time at which the hand stops and holds, s.
    pub fn hold_start_s(&self) -> f64 {
        self.start_s + self.move_s
    }

    /// Script time at which the hold ends, s.
    pub fn end_s(&self) -> f64 {
        self.hold_start_s() + self.hold_s
    }

    /// The script: experiment A's translation with no turn, the hold as its pause.
    pub fn script(&self) -> Script {
        let mut s = Script::new(
            "move-hold",
            Motion::ExperimentA(ExperimentA {
                translation_m: Vector3::from(self.displacement_m),
                translate_s: self.move_s,
                pause_s: self.hold_s,
                turn_rad: [0.0; 3],
                turn_s: 1e-3,
            }),
        );
        s.motion_start_s = self.start_s;
        s.tail_s = 0.0;
        s
    }
}

/// The `contact` script: the stylus goes down by `depth_m` (device −y) in `move_s`, which
/// presses the arm into the table under it, holds there for `hold_s`, comes back up in
/// `move_s`, and then rests until the run ends.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Contact {
    /// Depth below the start, m.
    pub depth_m: f64,
    /// Script time at which the descent starts, s.
    pub start_s: f64,
    /// Time to go down (and to come back up), s.
    pub move_s: f64,
    /// Time held at the bottom, s.
    pub hold_s: f64,
}

impl Default for Contact {
    /// 60 mm down in 2 s from 2 s on (at the paper's 4.1 mm of arm per stylus millimetre,
    /// the arm's 0.2 m above the default table and some more: it presses into the table),
    /// 20 s held, 2 s up.
    fn default() -> Self {
        Self {
            depth_m: 0.06,
            start_s: 2.0,
            move_s: 2.0,
            hold_s: 20.0,
        }
    }
}

#[cfg(test)]
mod contact_tests {
    use super::*;

    #[test]
    fn the_default_contact_is_the_masters_contact_script() {
        // `bench wan` runs the real master's `contact` script and compares with this task.
        let ours = Contact::default().script(28.0);
        let theirs = Script::contact();
        assert_eq!(ours.motion, theirs.motion);
        assert_eq!(ours.motion_start_s, theirs.motion_start_s);
        assert_eq!(ours.duration_s(), theirs.duration_s());
    }
}

impl Contact {
    /// Script time at which the hold at the bottom starts and ends, s.
    pub fn hold_window_s(&self) -> (f64, f64) {
        let t0 = self.start_s + self.move_s;
        (t0, t0 + self.hold_s)
    }

    /// The script, running until `end_s`.
    pub fn script(&self, end_s: f64) -> Script {
        let mut s = Script::new(
            "contact",
            Motion::PushDown {
                depth_m: self.depth_m,
                move_s: self.move_s,
                hold_s: self.hold_s,
            },
        );
        s.motion_start_s = self.start_s;
        s.tail_s = (end_s - (self.start_s + 2.0 * self.move_s + self.hold_s)).max(0.0);
        s
    }
}

/// Control mode names in scenario files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ModeName {
    /// CLIK on the mapped pose.
    #[default]
    TaskSpace,
    /// Direct joint-angle mapping.
    JointSpace,
}

/// Passivity schemes in scenario files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SchemeName {
    /// The master's one-port observer with the damping scheduled from the round trip, the
    /// slave's controller off: the paper's experiments on the harness.
    #[default]
    OnePort,
    /// Both ports of the two-port controller.
    TwoPort,
}

impl SchemeName {
    /// The name in files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SchemeName::OnePort => "one-port",
            SchemeName::TwoPort => "two-port",
        }
    }
}

/// Desired-position variants of eq. 10 in scenario files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DesiredName {
    /// The target the slave was answering.
    Echoed,
    /// The master's current target.
    #[default]
    Current,
    /// The master's model of the arm's contact, against its current target.
    Model,
}

impl Default for Scenario {
    fn default() -> Self {
        let master = MasterConfig::default();
        Self {
            name: "experiment-a".into(),
            duration_s: 20.0,
            seed: 1,
            script: "experiment-a".into(),
            mode: ModeName::TaskSpace,
            arm: ArmBackend::Physics,
            master_rate_hz: 1000.0,
            command_rate_hz: 1000.0,
            slave_rate_hz: 500.0,
            slave_clock_offset_ns: 0,
            k_f_n_per_m: master.force.k_f_n_per_m,
            desired: DesiredName::default(),
            echoed_max_rtt_ms: master.force.echoed_max_rtt_s.map_or(0.0, |s| s * 1e3),
            passivity_factor: master.force.damping.passivity_factor,
            // The paper's experiments run the one-port scheme with eq. 10 as the paper has it,
            // whatever the programs' default scheme (the delay sweep compares them).
            damping_schedule: true,
            passivity_observer: master.force.passivity.enabled,
            passivity_max_stored_energy_j: master.force.passivity.max_stored_energy_j,
            passivity_scheme: SchemeName::default(),
            slave_feedforward: SlaveConfig::default().feedforward.is_some(),
            hand: HandScenario::default(),
            move_hold: MoveHold::default(),
            contact: Contact::default(),
            tremor_force_n: 0.0,
            link: LinkScenario::default(),
            scene: None,
            deadband: teleop_protocol::deadband::DeadbandConfig::default(),
            min_damping_n_s_per_m: master.force.damping.min_n_s_per_m,
            let_go_s: None,
        }
    }
}

/// A scenario is invalid.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The file is not valid TOML for a scenario.
    #[error("scenario: {0}")]
    Parse(#[from] toml::de::Error),
    /// A number is out of range.
    #[error("scenario field `{field}` = {value} is invalid: {expected}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is expected.
        expected: &'static str,
    },
    /// A link impairment is invalid.
    #[error("scenario link: {0}")]
    Link(#[from] crate::link_model::ImpairmentError),
}

impl Scenario {
    /// Parses a TOML scenario and validates it.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// Checks ranges.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let check = |field, value: f64, ok: bool, expected| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(ScenarioError::Invalid {
                    field,
                    value,
                    expected,
                })
            }
        };
        check(
            "duration_s",
            self.duration_s,
            self.duration_s > 0.0 && self.duration_s <= 3600.0,
            "0 < s ≤ 3600",
        )?;
        check(
            "master_rate_hz",
            self.master_rate_hz,
            (100.0..=10_000.0).contains(&self.master_rate_hz),
            "100–10000 Hz",
        )?;
        check(
            "slave_rate_hz",
            self.slave_rate_hz,
            (10.0..=10_000.0).contains(&self.slave_rate_hz),
            "10–10000 Hz",
        )?;
        let ratio = self.master_rate_hz / self.command_rate_hz;
        check(
            "command_rate_hz",
            self.command_rate_hz,
            self.command_rate_hz > 0.0 && ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9,
            "a divisor of master_rate_hz",
        )?;
        if let Some(t) = self.let_go_s {
            check("let_go_s", t, t >= 0.0, "seconds ≥ 0")?;
        }
        check(
            "k_f_n_per_m",
            self.k_f_n_per_m,
            self.k_f_n_per_m >= 0.0,
            "≥ 0",
        )?;
        check(
            "min_damping_n_s_per_m",
            self.min_damping_n_s_per_m,
            self.min_damping_n_s_per_m >= 0.0,
            "≥ 0",
        )?;
        check(
            "echoed_max_rtt_ms",
            self.echoed_max_rtt_ms,
            self.echoed_max_rtt_ms >= 0.0,
            "≥ 0 ms (0: never suspended)",
        )?;
        check(
            "passivity_factor",
            self.passivity_factor,
            self.passivity_factor >= 0.2172,
            "≥ 0.2172 (use damping_schedule = false for none)",
        )?;
        check(
            "hand.mass_kg",
            self.hand.mass_kg,
            self.hand.mass_kg > 0.0,
            "> 0",
        )?;
        check(
            "hand.stiffness_n_per_m",
            self.hand.stiffness_n_per_m,
            self.hand.stiffness_n_per_m > 0.0,
            "> 0",
        )?;
        check(
            "hand.damping_n_s_per_m",
            self.hand.damping_n_s_per_m,
            self.hand.damping_n_s_per_m >= 0.0,
            "≥ 0",
        )?;
        let mh = &self.move_hold;
        for (field, value) in [
            ("move_hold.displacement_m[0]", mh.displacement_m[0]),
            ("move_hold.displacement_m[1]", mh.displacement_m[1]),
            ("move_hold.displacement_m[2]", mh.displacement_m[2]),
        ] {
            check(field, value, value.abs() <= 0.1, "|d| ≤ 0.1 m")?;
        }
        check("move_hold.start_s", mh.start_s, mh.start_s >= 0.0, "≥ 0")?;
        check("move_hold.move_s", mh.move_s, mh.move_s > 0.0, "> 0")?;
        check("move_hold.hold_s", mh.hold_s, mh.hold_s >= 0.0, "≥ 0")?;
        check(
            "tremor_force_n",
            self.tremor_force_n,
            self.tremor_force_n >= 0.0,
            "≥ 0",
        )?;
        self.link.forward.validate()?;
        self.link.backward.validate()?;
        Ok(())
    }

    /// The operator's script: a built-in one by name, or `move-hold` ([`MoveHold`]).
    pub fn script(&self) -> anyhow::Result<Script> {
        if self.script == "move-hold" {
            let s = self.move_hold.script();
            s.validate()?;
            return Ok(s);
        }
        if self.script == "contact" {
            let s = self.contact.script(self.duration_s);
            s.validate()?;
            return Ok(s);
        }
        Ok(Script::named(&self.script)?)
    }

    /// The simulated device's settings.
    pub fn device_config(&self) -> DeviceConfig {
        DeviceConfig {
            hand: HandParams {
                mass_kg: self.hand.mass_kg,
                stiffness_n_per_m: self.hand.stiffness_n_per_m,
                damping_n_s_per_m: self.hand.damping_n_s_per_m,
            },
            tremor_force_n: self.tremor_force_n,
            seed: self.seed,
            ..DeviceConfig::default()
        }
    }

    /// The master controller's settings.
    pub fn master_config(&self) -> MasterConfig {
        let mut c = MasterConfig {
            mode: self.control_mode(),
            ..MasterConfig::default()
        };
        c.force.k_f_n_per_m = self.k_f_n_per_m;
        c.force.desired = match self.desired {
            DesiredName::Echoed => DesiredVariant::Echoed,
            DesiredName::Current => DesiredVariant::Current,
            DesiredName::Model => DesiredVariant::Model,
        };
        c.force.echoed_max_rtt_s =
            (self.echoed_max_rtt_ms > 0.0).then_some(self.echoed_max_rtt_ms * 1e-3);
        c.force.damping.passivity_factor = self.passivity_factor;
        c.force.damping.enabled = self.damping_schedule;
        c.force.damping.min_n_s_per_m = self.min_damping_n_s_per_m;
        c.force.passivity.enabled = self.passivity_observer;
        c.force.passivity.max_stored_energy_j = self.passivity_max_stored_energy_j;
        c.force.passivity.scheme = match self.passivity_scheme {
            SchemeName::OnePort => PassivityScheme::OnePort,
            SchemeName::TwoPort => PassivityScheme::TwoPort,
        };
        c
    }

    /// The slave controller's settings.
    pub fn slave_config(&self) -> SlaveConfig {
        let mut c = SlaveConfig::default();
        if !self.slave_feedforward {
            c.feedforward = None;
        }
        c.passivity.enabled = self.passivity_scheme == SchemeName::TwoPort;
        c
    }

    /// The physics simulator's settings.
    pub fn sim_config(&self) -> anyhow::Result<ArmSimConfig> {
        Ok(ArmSimConfig {
            scene: self.scene.clone().unwrap_or_default(),
            ..ArmSimConfig::default()
        })
    }

    fn control_mode(&self) -> ControlMode {
        match self.mode {
            ModeName::TaskSpace => ControlMode::TaskSpace,
            ModeName::JointSpace => ControlMode::JointSpace,
        }
    }
}
