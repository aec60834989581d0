//! The controller's typed, validated configuration.

use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::OmniCalibration;
use teleop_protocol::common::ControlMode;

use super::passivity::PassivityConfig;

/// Which "desired position" equation (10) compares the slave with.
///
/// The paper renders `K_f (x_s − x_d)` on one computer, where the slave position and the
/// desired one belong to the same instant. Over a link with round-trip delay τ they do not:
/// the state that arrives now tells where the slave was when it answered the command sent τ
/// ago.
///
/// * [`DesiredVariant::Echoed`]: `x_d` is the target the slave was answering (the command it
///   echoes). The force is the slave's own tracking error, `K_f · position_error_m` as
///   reported: it measures how well the slave follows. In free space it is the slave's lag
///   times the operator's speed, a damper; over a link that damper acts a round trip late,
///   and a delayed damper of `K_dev` × lag (about 10 N·s/m here) drives a lightly held
///   stylus into oscillation from 50 ms of RTT on, which no damping within the device's
///   ceiling cures without lowering the stiffness far more than `Current` needs. For LANs.
/// * [`DesiredVariant::Current`]: `x_d` is the target being sent now,
///   `K_f (x_d(echo) + error − x_d(now))`. It also includes the motion made during the
///   round trip, so in free space a fast motion feels like dragging the slave through a
///   spring — the delay becomes perceptible (a drag proportional to speed × τ), which tells
///   the operator the slave is behind. It is a delayed spring, the case the passivity bound
///   `B ≥ 0.2172·K·τ` is derived for, so the RTT-scheduled damping keeps it passive at any
///   delay (`cargo lab experiment stability`). At zero delay both feel the same: the slave's
///   own lag dominates.
/// * [`DesiredVariant::Model`] (the default): no `x_d` from the past at all. The states tell
///   where the arm is held (a surface and its normal, [`super::contact_model`]), and the
///   force is that surface's spring against the target being sent now: nothing in free
///   space, eq. 10's force at rest in contact, and no loop through the network, so the
///   stylus comes to rest as the hand does at any delay (`cargo lab experiment
///   delay-sweep`). With the two-port scheme, a surface found a round trip late is paid
///   from the channel's pool, never rendered as an unpaid jump.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DesiredVariant {
    /// The target the slave answered (its reported error).
    Echoed,
    /// The target being sent now.
    Current,
    /// The surface the arm is held by, modelled from the states and rendered against the
    /// target being sent now ([`super::contact_model`]): no force in free space, eq. 10's
    /// force at rest in contact, and no loop through the network. The default.
    #[default]
    Model,
}

impl DesiredVariant {
    /// The config name.
    pub fn as_str(self) -> &'static str {
        match self {
            DesiredVariant::Echoed => "echoed",
            DesiredVariant::Current => "current",
            DesiredVariant::Model => "model",
        }
    }
}

/// Damping scheduled from the measured round trip: `B = factor · K_dev · (τ + lag)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampingConfig {
    /// Schedule the damping from the round trip (default false: the default two-port scheme
    /// needs none; the one-port scheme does). When false the damping is
    /// `min_n_s_per_m` and the stiffness is never lowered: with the passivity observer also
    /// off, this is plain eq. 10, for comparisons.
    pub enabled: bool,
    /// Passivity factor (≥ 0.2172 for a passive master port; default 0.22).
    pub passivity_factor: f64,
    /// Servo lag of the slave added to the measured round trip, s.
    pub servo_lag_s: f64,
    /// Damping never below this, N·s/m (default 0).
    pub min_n_s_per_m: f64,
    /// Damping never above this, N·s/m (what the device renders stably; default 3). When the
    /// passivity condition asks for more, the stiffness is lowered instead.
    pub max_n_s_per_m: f64,
    /// How fast the round-trip estimate decays toward lower measurements, s (it rises at once).
    pub rtt_decay_s: f64,
    /// Cut-off of the stylus velocity filter, Hz.
    pub velocity_cutoff_hz: f64,
}

impl Default for DampingConfig {
    fn default() -> Self {
        DampingConfig {
            // The default scheme (two-port with the contact model) needs no damping
            // scheduled from the round trip; the one-port scheme does (set it true).
            enabled: false,
            passivity_factor: 0.22,
            servo_lag_s: 0.01,
            min_n_s_per_m: 0.0,
            max_n_s_per_m: 3.0,
            rtt_decay_s: 1.0,
            velocity_cutoff_hz: 30.0,
        }
    }
}

/// Force rendering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceConfig {
    /// `K_f`, N per metre of slave error (default 50: 10 mm of error → 0.5 N).
    pub k_f_n_per_m: f64,
    /// Peak force, N (default 3.3, the Omni's nominal peak; the device's own limit wins when lower).
    pub max_force_n: f64,
    /// Which desired position equation (10) uses.
    pub desired: DesiredVariant,
    /// Round trip above which [`DesiredVariant::Echoed`] is suspended and the force rendered
    /// as [`DesiredVariant::Current`] until the round trip falls back below
    /// [`ECHOED_RESUME_FRACTION`] of it, s (default 0.005; `None`: never suspended). The
    /// echoed force is a damper delayed by the round trip and drives a lightly held stylus
    /// into oscillation over any but the shortest links; a LAN that degrades must not turn a
    /// choice that was stable on it into that.
    pub echoed_max_rtt_s: Option<f64>,
    /// Ramp-in time after engaging, s (default 0.5).
    pub ramp_s: f64,
    /// Fastest the rendered spring force changes, N/s (default 200: 0.2 N per 1 ms tick,
    /// five times what a 0.2 m/s stroke into the stiffest rendered wall asks). A new state
    /// that moves the force further (a surface found a round trip late, a link that comes
    /// back) is felt within tens of milliseconds, never as a knock in one tick.
    pub max_rate_n_per_s: f64,
    /// The clearance cue at the clearance, N (default 1.0, about the Omni's continuous
    /// force): on a two-armed robot, while the slave's guard slows or holds the arm near the
    /// other arm or the body, the stylus is pushed along the direction that opens the gap,
    /// from zero at the slow-down band's outer edge to this at the clearance (`State.
    /// clearance`). It rides on the rendered spring, so the gain, the clamp and the
    /// passivity controller shape it like every other force. 0: no cue.
    pub clearance_cue_n: f64,
    /// Fade-out time on stale or non-engaged slave state, s (default 0.05, at most 0.05).
    pub fade_s: f64,
    /// Slave state older than this is stale, s (default 0.1).
    pub state_timeout_s: f64,
    /// Damping scheduling.
    pub damping: DampingConfig,
    /// Time-domain passivity observer/controller at the device port.
    pub passivity: PassivityConfig,
}

impl Default for ForceConfig {
    fn default() -> Self {
        ForceConfig {
            k_f_n_per_m: 50.0,
            max_force_n: 3.3,
            desired: DesiredVariant::Model,
            echoed_max_rtt_s: Some(DEFAULT_ECHOED_MAX_RTT_S),
            ramp_s: 0.5,
            max_rate_n_per_s: 200.0,
            clearance_cue_n: 1.0,
            fade_s: 0.05,
            state_timeout_s: 0.1,
            damping: DampingConfig::default(),
            passivity: PassivityConfig::default(),
        }
    }
}

impl ForceConfig {
    /// What this choice of force rendering and passivity scheme does over a long link, in a
    /// sentence (`check-config` prints it).
    pub fn scheme_summary(&self) -> &'static str {
        use super::passivity::PassivityScheme::{OnePort, TwoPort};
        match (self.desired, self.passivity.scheme, self.damping.enabled) {
            (DesiredVariant::Model, TwoPort, _) => {
                "the contact model on the two-port pools (the default): passive at any delay, \
                 no force in free space, the surface's spring in contact, the stylus at rest \
                 as the hand is; the slave's [passivity] must be on (its default)"
            }
            (DesiredVariant::Model, OnePort, _) => {
                "the contact model with the one-port observer: a surface found a round trip \
                 late appears as a jump the observer can only damp afterwards; use \
                 scheme = \"two-port\""
            }
            (DesiredVariant::Current, TwoPort, _) => {
                "eq. 10 on the two-port pools: passive at any delay, the delay felt as drag, \
                 and the stylus settles in seconds, not tenths, over long links"
            }
            (DesiredVariant::Current, OnePort, true) => {
                "eq. 10 with the one-port observer and the RTT-scheduled damping: passive up \
                 to the round trips the damping covers, by lowering the stiffness (a fifth of \
                 the contact force is left at 1 s); the slave's [passivity] gets no grants: \
                 turn it off"
            }
            (DesiredVariant::Current, OnePort, false) => {
                "eq. 10 with the one-port observer and no scheduled damping: not passive over \
                 a delayed link (set force.damping.enabled = true)"
            }
            (DesiredVariant::Echoed, _, _) => {
                "the echoed error: a damper delayed by the round trip, for LANs only (it is \
                 suspended above echoed_max_rtt_ms)"
            }
        }
    }
}

/// Everything the pure controller needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// Task space (pose through CLIK) or joint space (direct angles).
    pub mode: ControlMode,
    /// Device calibration (raw angles → DH angles).
    pub calibration: OmniCalibration,
    /// Workspace mapping of equation (5).
    pub mapping: WorkspaceMapping,
    /// Motion scale applied to stylus displacements after the mapping (default 1).
    pub motion_scale: f64,
    /// Force rendering.
    pub force: ForceConfig,
}

impl ControlConfig {
    /// The paper's rendering: eq. 10 against the current target with the one-port observer
    /// and the damping scheduled from the round trip (the defaults otherwise). What the
    /// paper's experiments run, and the scheme the tests of eq. 10 itself use.
    pub fn eq10_one_port() -> ControlConfig {
        let mut c = ControlConfig::default();
        c.force.desired = DesiredVariant::Current;
        c.force.passivity.scheme = super::passivity::PassivityScheme::OnePort;
        c.force.damping.enabled = true;
        c
    }
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            mode: ControlMode::TaskSpace,
            calibration: OmniCalibration::default(),
            mapping: WorkspaceMapping::paper_left(),
            motion_scale: 1.0,
            force: ForceConfig::default(),
        }
    }
}

/// A configuration value out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlConfigError {
    /// A number outside its range.
    #[error("`{field}` = {value} is invalid: {reason}")]
    OutOfRange {
        /// Dotted field name.
        field: &'static str,
        /// Value given.
        value: f64,
        /// The rule.
        reason: &'static str,
    },
    /// The calibration or mapping was refused by the kinematics crate.
    #[error("`{field}` is invalid: {reason}")]
    Kinematics {
        /// Field.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    reason: &'static str,
) -> Result<(), ControlConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ControlConfigError::OutOfRange {
            field,
            value,
            reason,
        })
    }
}

/// Default round trip above which the echoed variant is suspended, s. On the harness, with our
/// rendering, a light grip (0.1 kg, 100 N/m, 1 N·s/m) comes to rest with the observer's energy
/// positive up to 5 ms and not from 10–20 ms on; a firm grip is stable to 50 ms; a barely
/// holding one only below 2 ms (docs/force-feedback.md).
pub const DEFAULT_ECHOED_MAX_RTT_S: f64 = 0.005;

/// A suspended echoed variant resumes when the round trip falls below this fraction of
/// [`ForceConfig::echoed_max_rtt_s`] (hysteresis: a jittery round trip near the limit must not
/// switch the rendering back and forth).
pub const ECHOED_RESUME_FRACTION: f64 = 0.8;

/// Largest allowed fade time, s: the force must be gone within 50 ms of losing the slave.
pub const MAX_FADE_S: f64 = 0.05;

/// Smallest passivity factor accepted (the bound of the delayed-spring analysis).
pub const MIN_PASSIVITY_FACTOR: f64 = 0.2172;

impl ControlConfig {
    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), ControlConfigError> {
        let f = &self.force;
        let d = &f.damping;
        check(
            "motion_scale",
            self.motion_scale,
            self.motion_scale > 0.0,
            "must be positive",
        )?;
        check(
            "force.k_f_n_per_m",
            f.k_f_n_per_m,
            f.k_f_n_per_m >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.max_force_n",
            f.max_force_n,
            f.max_force_n > 0.0,
            "must be positive",
        )?;
        check(
            "force.max_rate_n_per_s",
            f.max_rate_n_per_s,
            f.max_rate_n_per_s > 0.0,
            "N/s > 0",
        )?;
        check(
            "force.clearance_cue_n",
            f.clearance_cue_n,
            (0.0..=f.max_force_n).contains(&f.clearance_cue_n),
            "N, from 0 to force.max_force_n",
        )?;
        check(
            "force.ramp_s",
            f.ramp_s,
            f.ramp_s >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.fade_s",
            f.fade_s,
            f.fade_s > 0.0 && f.fade_s <= MAX_FADE_S,
            "must be in (0, 0.05] s",
        )?;
        if let Some(rtt_s) = f.echoed_max_rtt_s {
            check(
                "force.echoed_max_rtt_s",
                rtt_s,
                rtt_s > 0.0,
                "must be positive (or absent: never suspended)",
            )?;
        }
        check(
            "force.state_timeout_s",
            f.state_timeout_s,
            f.state_timeout_s > 0.0,
            "must be positive",
        )?;
        check(
            "force.damping.passivity_factor",
            d.passivity_factor,
            d.passivity_factor >= MIN_PASSIVITY_FACTOR,
            "must be at least 0.2172 (passivity of the delayed spring)",
        )?;
        check(
            "force.damping.servo_lag_s",
            d.servo_lag_s,
            d.servo_lag_s >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.damping.min_n_s_per_m",
            d.min_n_s_per_m,
            d.min_n_s_per_m >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.damping.max_n_s_per_m",
            d.max_n_s_per_m,
            d.max_n_s_per_m >= d.min_n_s_per_m,
            "must be at least min_n_s_per_m",
        )?;
        check(
            "force.damping.rtt_decay_s",
            d.rtt_decay_s,
            d.rtt_decay_s > 0.0,
            "must be positive",
        )?;
        check(
            "force.passivity.max_damping_n_s_per_m",
            f.passivity.max_damping_n_s_per_m,
            f.passivity.max_damping_n_s_per_m >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.passivity.max_stored_energy_j",
            f.passivity.max_stored_energy_j,
            f.passivity.max_stored_energy_j > 0.0,
            "must be positive",
        )?;
        check(
            "force.passivity.initial_energy_j",
            f.passivity.initial_energy_j,
            f.passivity.initial_energy_j >= 0.0
                && f.passivity.initial_energy_j <= f.passivity.max_stored_energy_j,
            "must be in [0, max_stored_energy_j]",
        )?;
        check(
            "force.passivity.harvest_damping_n_s_per_m",
            f.passivity.harvest_damping_n_s_per_m,
            f.passivity.harvest_damping_n_s_per_m >= 0.0
                && f.passivity.harvest_damping_n_s_per_m <= f.passivity.max_damping_n_s_per_m,
            "must be in [0, max_damping_n_s_per_m]",
        )?;
        check(
            "force.passivity.reserve_j",
            f.passivity.reserve_j,
            f.passivity.reserve_j >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.passivity.pool_time_constant_s",
            f.passivity.pool_time_constant_s,
            f.passivity.pool_time_constant_s >= 0.0,
            "must not be negative",
        )?;
        check(
            "force.passivity.book_stiffness_ratio",
            f.passivity.book_stiffness_ratio,
            (1.0..=100.0).contains(&f.passivity.book_stiffness_ratio),
            "must be in [1, 100] (the books' spring over the rendering's)",
        )?;
        check(
            "force.damping.velocity_cutoff_hz",
            d.velocity_cutoff_hz,
            d.velocity_cutoff_hz > 0.0,
            "must be positive",
        )?;
        self.calibration
            .validate()
            .map_err(|e| ControlConfigError::Kinematics {
                field: "calibration",
                reason: e.to_string(),
            })?;
        self.mapping
            .validate()
            .map_err(|e| ControlConfigError::Kinematics {
                field: "mapping",
                reason: e.to_string(),
            })?;
        Ok(())
    }
}
