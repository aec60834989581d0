//! The master's pure controller: one `step` per servo tick, time passed in.
//!
//! ```text
//! raw angles ─calibration─▶ DH q ─FK (Table I)─▶ stylus pose (device axes)
//!   ─eq. 3─▶ Baxter axes, mm ─eq. 5─▶ mapped pose (slave base frame)
//!   ─clutch offset, motion scale─▶ Command.pose
//! slave State.position_error_m ─eq. 10 (echoed or current x_d)─▶ slave-frame force
//!   ─(−δ, eq. 3⁻¹)─▶ device axes ─+ damping −B·v─▶ × gain (ramp/fade) ─clamp─▶
//!   ─passivity observer (+ −α·v when the port's energy goes negative)─▶ force
//! ```
//!
//! The controller holds no clock, thread or socket: the shell (the haptic loop, a device's
//! own scheduler, or a deterministic test harness on a virtual clock) calls
//! [`Controller::step`] with the sample, the latest slave state from the mailbox and `now`.
//! It allocates nothing per tick.
//!
//! Engagement (`engagement.rs`, a mode machine: per mode its enter, transition and run):
//! button 1 is the deadman — pressing it (after a release, with the link ready
//! and the device calibrated) engages with a new engage epoch; releasing it disengages at
//! once and the force drops to zero. Button 2 is the clutch — while held the command is
//! frozen (the slave holds) and the force fades; on release the offset between stylus and
//! target is re-captured, so the target continues from where it stopped, and a new epoch
//! tells the slave to re-capture too. The command pose is therefore continuous across
//! clutching and re-engaging.

mod config;
pub mod contact_model;
mod engagement;
mod events;
mod history;
pub mod passivity;
mod render;
pub mod two_port;

pub use config::{
    ControlConfig, ControlConfigError, DampingConfig, DesiredVariant, ForceConfig,
    DEFAULT_ECHOED_MAX_RTT_S, ECHOED_RESUME_FRACTION, MAX_FADE_S, MIN_PASSIVITY_FACTOR,
};
pub use contact_model::{ContactModel, ContactModelConfig, Surface};
pub use engagement::Engagement;
pub use events::{ControlEvent, ControlEvents};
pub use history::HISTORY_LEN;
pub use passivity::{PassivityConfig, PassivityObserver, PassivityScheme, PassivityStep};
pub use render::DampingSchedule;
pub use two_port::{MasterPort, PortSettings, TwoPortStep};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use teleop_kinematics::dh::DhChain;
use teleop_kinematics::frames::align_omni_pose;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::{omni_chain, raw_to_dh};
use teleop_protocol::common::{Buttons, ControlMode, Pose, SlaveMode};
use teleop_protocol::master_to_slave::Command;
use teleop_protocol::slave_to_master::State;

use crate::device::sample::{DeviceButtons, DeviceSample, ForceCommand};
use history::TargetHistory;
use render::{ForceRenderer, RenderInput};

/// One tick's input.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput {
    /// The device sample of this frame.
    pub sample: DeviceSample,
    /// The latest slave state and its mailbox version (the version tells a new state from
    /// the one seen last tick), or `None` if none has arrived yet.
    pub state: Option<(u64, State)>,
    /// Handshake with the slave completed and the link is up.
    pub peer_ready: bool,
    /// Which session of the network side the link is in (0 before the first): a change is
    /// a new session (a handshake after a loss, or a switch to another arm,
    /// [`crate::pairing`]), and a deadman held across it does not engage: a fresh press is
    /// needed, as the slave also asks.
    pub peer_session: u64,
    /// Time of this tick, ns (monotonic, master clock).
    pub now_ns: u64,
}

/// The stylus and its mapping, as computed this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mapped {
    /// DH angles of Table I, rad.
    pub q_dh_rad: [f64; 6],
    /// Stylus pose in the device axes, m (FK of Table I).
    pub stylus_device: Isometry3<f64>,
    /// Stylus pose after equations (3) and (5): slave base frame, m.
    pub mapped_slave: Isometry3<f64>,
}

/// What the controller reports each tick besides force and command (for status lines,
/// recordings and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// Engagement after this tick.
    pub engagement: Engagement,
    /// Whether the link was ready (handshake done, slave alive) as this tick saw it.
    pub peer_ready: bool,
    /// Current engage epoch.
    pub engage_epoch: u32,
    /// Force gain (ramp/fade), 0..1.
    pub gain: f64,
    /// Eq. 10 force before gain and damping, device axes, N.
    pub spring_force_n: Vector3<f64>,
    /// Damping force before gain, device axes, N.
    pub damping_force_n: Vector3<f64>,
    /// Scheduled damping, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Stiffness scale applied when the damping saturates (1 = none).
    pub stiffness_scale: f64,
    /// Round-trip estimate used for scheduling, s (0 before any state).
    pub rtt_estimate_s: f64,
    /// Age of the latest slave state, s (infinite before any state).
    pub state_age_s: f64,
    /// Whether the slave state is usable for rendering this tick.
    pub state_usable: bool,
    /// Filtered stylus velocity, device axes, m/s.
    pub stylus_velocity_m_s: Vector3<f64>,
    /// Energy the device port absorbed from the operator since the engagement began, J
    /// (the passivity observer's; negative means the master gave out energy).
    pub observed_energy_j: f64,
    /// Damping the passivity controller injected this tick, N·s/m.
    pub injected_damping_n_s_per_m: f64,
    /// Whether the passivity controller injected damping this tick.
    pub passivity_active: bool,
    /// The master port's energy sums of this engagement (what the commands report).
    pub port_energy: teleop_protocol::PortEnergy,
    /// The slave's reported input the two-port controller budgets against, J.
    pub peer_input_j: f64,
    /// The two-port controller's pool: what it may spend on changes of force, J.
    pub pool_j: f64,
    /// The contact model holds a surface this tick (the force is a contact's).
    pub in_contact: bool,
    /// The coupling stiffness rendered, at the slave's side, N/m (`Command.coupling_n_per_m`).
    pub coupling_n_per_m: f64,
    /// The mapping chain of this tick (when the sample was valid).
    pub mapped: Option<Mapped>,
    /// Desired position sent this tick, slave base frame, m.
    pub target_m: Option<Point3<f64>>,
}

/// One tick's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Force to render, device axes.
    pub force: ForceCommand,
    /// Command to send (none when the sample was unusable).
    pub command: Option<Command>,
    /// What happened.
    pub events: ControlEvents,
    /// Details.
    pub telemetry: Telemetry,
}

/// Motion scale changes are only accepted while the target is frozen.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ScaleError {
    /// Scale must be a positive number.
    #[error("motion scale {scale} is invalid: must be a positive number")]
    Invalid {
        /// The value.
        scale: f64,
    },
    /// Changing the scale while driving the slave would move it.
    #[error("motion scale can change only while clutched or disengaged (now {engagement})")]
    WhileEngaged {
        /// Current engagement.
        engagement: &'static str,
    },
}

/// The master controller.
#[derive(Debug, Clone)]
pub struct Controller {
    config: ControlConfig,
    chain: DhChain<6>,
    max_force_n: f64,
    engagement: Engagement,
    /// Deadman seen released since the last disengagement (a new press is needed).
    armed: bool,
    epoch: u32,
    seq: u64,
    /// First command sequence of the current epoch: older echoes belong to a previous
    /// engagement and are not rendered.
    epoch_first_seq: u64,
    /// Target pose frozen at the last re-index, and the mapped pose at that moment.
    anchor_target: Isometry3<f64>,
    anchor_mapped: Isometry3<f64>,
    /// Target sent last tick (frozen while clutched or disengaged).
    target: Option<Isometry3<f64>>,
    motion_scale: f64,
    pending_scale: Option<f64>,
    history: TargetHistory,
    renderer: ForceRenderer,
    last_state_version: Option<u64>,
    last_state_arrival_ns: Option<u64>,
    state_was_fresh: bool,
    slave_was_engaged: bool,
    /// The link was lost while engaged with the deadman held: the force fades out over
    /// `fade_s` instead of stopping at once (releasing the deadman still stops it at once).
    link_fade: bool,
    last_buttons: DeviceButtons,
    /// The network side's session the last tick saw ([`ControlInput::peer_session`]).
    peer_session: u64,
    /// Since when the clutch is held alone while disengaged (the gesture that asks for the
    /// next target), ns; and whether this hold already asked.
    clutch_alone_since_ns: Option<u64>,
    cycle_asked: bool,
}

impl Controller {
    /// A controller for a device whose own peak force is `device_max_force_n` (the lower of
    /// it and the configured one is used).
    pub fn new(
        config: ControlConfig,
        device_max_force_n: Option<f64>,
    ) -> Result<Controller, ControlConfigError> {
        config.validate()?;
        let max_force_n = match device_max_force_n {
            Some(d) if d.is_finite() && d > 0.0 => config.force.max_force_n.min(d),
            _ => config.force.max_force_n,
        };
        Ok(Controller {
            chain: omni_chain(),
            max_force_n,
            engagement: Engagement::Disengaged,
            armed: false,
            epoch: 0,
            seq: 0,
            epoch_first_seq: 1,
            anchor_target: Isometry3::identity(),
            anchor_mapped: Isometry3::identity(),
            target: None,
            motion_scale: config.motion_scale,
            pending_scale: None,
            history: TargetHistory::new(),
            renderer: ForceRenderer::new(&config.force),
            last_state_version: None,
            last_state_arrival_ns: None,
            state_was_fresh: false,
            slave_was_engaged: false,
            link_fade: false,
            last_buttons: Default::default(),
            peer_session: 0,
            clutch_alone_since_ns: None,
            cycle_asked: false,
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// Peak force actually used, N.
    pub fn max_force_n(&self) -> f64 {
        self.max_force_n
    }

    /// Lowers the passivity controller's damping ceiling to what the device reports it can
    /// render (`HD_NOMINAL_MAX_DAMPING`, converted to N·s/m); a higher or invalid value is
    /// ignored.
    pub fn limit_max_damping(&mut self, device_max_damping_n_s_per_m: f64) {
        self.renderer
            .observer_mut()
            .limit_max_damping(device_max_damping_n_s_per_m);
    }

    /// The passivity controller's damping ceiling in use, N·s/m.
    pub fn max_injected_damping_n_s_per_m(&self) -> f64 {
        self.renderer.observer().config().max_damping_n_s_per_m
    }

    /// Current engagement.
    pub fn engagement(&self) -> Engagement {
        self.engagement
    }

    /// Current engage epoch (0 before the first engagement).
    pub fn engage_epoch(&self) -> u32 {
        self.epoch
    }

    /// Motion scale in use.
    pub fn motion_scale(&self) -> f64 {
        self.motion_scale
    }

    /// Changes the motion scale; allowed while clutched or disengaged, applied at the next
    /// re-index (clutch release or engage), so nothing jumps.
    pub fn set_motion_scale(&mut self, scale: f64) -> Result<(), ScaleError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(ScaleError::Invalid { scale });
        }
        if self.engagement == Engagement::Engaged {
            return Err(ScaleError::WhileEngaged {
                engagement: self.engagement.as_str(),
            });
        }
        self.pending_scale = Some(scale);
        Ok(())
    }

    /// The mapping chain for a sample: DH angles, FK, eq. 3, eq. 5.
    pub fn map_sample(&self, sample: &DeviceSample) -> Mapped {
        map_dh(
            &self.chain,
            &self.config.mapping,
            raw_to_dh(&sample.raw_angles(), &self.config.calibration),
        )
    }

    /// One servo tick.
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let mut events = ControlEvents::NONE;
        let now_ns = input.now_ns;
        let sample = &input.sample;

        // Slave state: arrival time (stamped here when the mailbox version changes), round trip.
        if let Some((version, state)) = &input.state {
            if self.last_state_version != Some(*version) {
                self.last_state_version = Some(*version);
                self.last_state_arrival_ns = Some(now_ns);
                events.insert(ControlEvent::StateReceived);
                if state.echo_seq >= self.epoch_first_seq
                    && state.echo_sent_ns > 0
                    && state.echo_sent_ns <= now_ns
                {
                    self.renderer
                        .observe_rtt((now_ns - state.echo_sent_ns) as f64 * 1e-9);
                }
            }
        }
        let state_age_s = self
            .last_state_arrival_ns
            .map_or(f64::INFINITY, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        let fresh = state_age_s <= self.config.force.state_timeout_s;
        if fresh != self.state_was_fresh && self.last_state_arrival_ns.is_some() {
            events.insert(if fresh {
                ControlEvent::StateFresh
            } else {
                ControlEvent::StateStale
            });
        }
        self.state_was_fresh = fresh;

        // A sample we cannot trust: no command, zero force, disengage.
        let valid = sample.is_finite();
        if !valid {
            events.insert(ControlEvent::InvalidSample);
        }
        if !sample.calibrated {
            events.insert(ControlEvent::NotCalibrated);
        }
        let mapped = valid.then(|| self.map_sample(sample));

        self.update_engagement(input, mapped.as_ref(), &mut events);

        // Target: follows the stylus while engaged, frozen otherwise.
        self.run_engagement(mapped.as_ref());

        let command = match (&mapped, &self.target) {
            (Some(m), Some(target)) => {
                self.seq += 1;
                self.history
                    .record(self.seq, Point3::from(target.translation.vector));
                Some(Command {
                    // Stamped by the network side's publisher: the session is the link's.
                    session: teleop_protocol::SessionId::NONE,
                    seq: self.seq,
                    sent_ns: now_ns,
                    mode: self.config.mode,
                    pose: Pose::from_isometry(target),
                    omni_angles_rad: m.q_dh_rad,
                    buttons: Buttons {
                        operator_present: self.engagement != Engagement::Disengaged,
                        clutch: self.engagement == Engagement::Clutched,
                    },
                    engage_epoch: self.epoch,
                    // Filled in after the force of this tick is rendered.
                    energy: teleop_protocol::EnergyReport::ZERO,
                    coupling_n_per_m: 0.0,
                })
            }
            _ => None,
        };

        // Force.
        let slave_state = input.state.as_ref().map(|(_, s)| s);
        let slave_engaged = slave_state.is_some_and(|s| s.mode == SlaveMode::Engaged);
        if self.engagement == Engagement::Engaged {
            if slave_state.is_some_and(|s| s.mode == SlaveMode::Fault) {
                events.insert(ControlEvent::SlaveFault);
            }
            if !slave_engaged && self.slave_was_engaged {
                events.insert(ControlEvent::SlaveNotEngaged);
            }
        }
        self.slave_was_engaged = slave_engaged;
        let answering_this_epoch = slave_state.is_some_and(|s| s.echo_seq >= self.epoch_first_seq);
        let usable = self.engagement == Engagement::Engaged
            && fresh
            && slave_engaged
            && answering_this_epoch;
        let current_target = self
            .target
            .map(|t| Point3::from(t.translation.vector))
            .unwrap_or_else(Point3::origin);
        self.link_fade &= self.engagement == Engagement::Disengaged && sample.buttons.button1;
        let out = self.renderer.render(
            &RenderInput {
                engaged: self.engagement == Engagement::Engaged || self.link_fade,
                pressing: self.engagement == Engagement::Engaged,
                usable,
                state: slave_state,
                current_target_m: current_target,
                stylus_device_m: mapped.map(|m| Point3::from(m.stylus_device.translation.vector)),
                now_ns,
                device_stiffness_per_k_f: device_stiffness_per_k_f(
                    &self.config.mapping,
                    self.motion_scale,
                ),
                mapping: &self.config.mapping,
                max_force_n: self.max_force_n,
                min_motion_scale: 1000.0
                    * self.config.mapping.scale_m_per_mm.min()
                    * self.motion_scale,
            },
            &self.history,
            &mut events,
        );
        self.link_fade &= out.gain > 0.0;
        let port = *self.renderer.port();
        let command = command.map(|c| Command {
            energy: port.energy().report_with_grant(port.granted_j()),
            coupling_n_per_m: out.coupling_n_per_m as f32,
            ..c
        });

        ControlOutput {
            force: ForceCommand {
                force_n: out.force_n,
            },
            command,
            events,
            telemetry: Telemetry {
                engagement: self.engagement,
                peer_ready: input.peer_ready,
                engage_epoch: self.epoch,
                gain: out.gain,
                spring_force_n: out.spring_force_n,
                damping_force_n: out.damping_force_n,
                damping_n_s_per_m: out.damping.damping_n_s_per_m,
                stiffness_scale: out.damping.stiffness_scale,
                rtt_estimate_s: self.renderer.rtt_estimate_s(),
                state_age_s,
                state_usable: usable,
                stylus_velocity_m_s: out.velocity_m_s,
                observed_energy_j: out.passivity.energy_j,
                injected_damping_n_s_per_m: out.passivity.damping_n_s_per_m,
                passivity_active: out.passivity.active,
                port_energy: port.energy(),
                peer_input_j: port.peer_input_j(),
                pool_j: port.pool_j(),
                in_contact: self.renderer.in_contact(),
                coupling_n_per_m: out.coupling_n_per_m,
                mapped,
                target_m: command.map(|c| Point3::from(c.pose.position_m)),
            },
        }
    }
}

/// The mapping chain from DH angles: FK of Table I (device axes), eq. 3, eq. 5.
pub fn map_dh(chain: &DhChain<6>, mapping: &WorkspaceMapping, q_dh_rad: [f64; 6]) -> Mapped {
    let stylus_device = chain.fk(&q_dh_rad);
    let aligned = align_omni_pose(&stylus_device);
    let p_mm = Point3::from(aligned.translation.vector * 1000.0);
    let p_slave = mapping.master_to_slave(&p_mm);
    let r_slave = UnitQuaternion::from_rotation_matrix(&mapping.rotation()) * aligned.rotation;
    Mapped {
        q_dh_rad,
        stylus_device,
        mapped_slave: Isometry3::from_parts(Translation3::from(p_slave.coords), r_slave),
    }
}

/// Stiffness felt at the stylus per unit of `K_f`: a stylus displacement of 1 m moves the
/// target by `1000 · S · scale` m (S in m/mm), so the spring the operator feels is
/// `K_f · 1000 · max(S) · scale` N/m.
pub fn device_stiffness_per_k_f(mapping: &WorkspaceMapping, motion_scale: f64) -> f64 {
    1000.0 * mapping.scale_m_per_mm.max() * motion_scale
}

/// The mode the master commands.
pub fn mode_name(mode: ControlMode) -> &'static str {
    match mode {
        ControlMode::TaskSpace => "task-space",
        ControlMode::JointSpace => "joint-space",
    }
}
