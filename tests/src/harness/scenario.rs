//! Scenarios as data: a TOML file names the operator's script, the control mode, the link in
//! each direction, the rates, gains and the scene, so an experiment is reviewed as a file and
//! rerun bit for bit.

use crate::link_model::Impairment;
use serde::Deserialize;
use teleop_master::control::{ControlConfig as MasterConfig, DesiredVariant};
use teleop_master::device::sim::script::Script;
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
    /// Operator script (`experiment-a`, `circle`, `figure-eight`, `push-down`, …).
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
    /// Damping scheduled from the RTT (`B ≥ factor·K_f·τ`); 0 renders plain eq. 10.
    pub passivity_factor: f64,
    /// Amplitude of the operator's tremor, N.
    pub tremor_force_n: f64,
    /// The link.
    pub link: LinkScenario,
    /// The scene around the arm (physics backend).
    pub scene: Option<Scene>,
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

/// Desired-position variants of eq. 10 in scenario files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DesiredName {
    /// The target the slave was answering.
    #[default]
    Echoed,
    /// The master's current target.
    Current,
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
            desired: DesiredName::Echoed,
            passivity_factor: master.force.damping.passivity_factor,
            tremor_force_n: 0.0,
            link: LinkScenario::default(),
            scene: None,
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
        check(
            "k_f_n_per_m",
            self.k_f_n_per_m,
            self.k_f_n_per_m >= 0.0,
            "≥ 0",
        )?;
        check(
            "passivity_factor",
            self.passivity_factor,
            self.passivity_factor >= 0.0,
            "≥ 0",
        )?;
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

    /// The operator's script.
    pub fn script(&self) -> anyhow::Result<Script> {
        Ok(Script::named(&self.script)?)
    }

    /// The simulated device's settings.
    pub fn device_config(&self) -> DeviceConfig {
        DeviceConfig {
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
        };
        c.force.damping.passivity_factor = self.passivity_factor;
        c
    }

    /// The slave controller's settings.
    pub fn slave_config(&self) -> SlaveConfig {
        SlaveConfig::default()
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
