//! The deterministic harness: the programs' own ticks between a simulated operator, a
//! simulated arm and a virtual link, on one virtual clock with no sleeping.
//!
//! Ten seconds of teleoperation run in a fraction of that, and the same scenario gives
//! bit-identical results on every run (tested), so experiments, delay-stability checks and
//! most end-to-end tests run here; the real-time path over real zenoh sockets is tested
//! separately.
//!
//! Why it runs the programs' ticks and not their controllers: what the lab measures must be
//! what the programs do around the controllers too. Only the edges are simulated (the
//! operator and its device, the arm, the sockets); the middle is the programs' code. The
//! master side is the master's [`HapticServo::servo`] on its shared block
//! ([`teleop_master::shared::Shared`]): the state mailbox it reads, the command mailbox it
//! stores into, and its status observer (the session totals, state ages and events the
//! programs keep, installed as they install it); the harness reads each tick's controller
//! output through a [`TickObserver`] of its own after it, as the recorder does. The slave side is the slave's control tick
//! ([`SlaveTick::tick`]) on the slave's shared block ([`teleop_slave::shared::Shared`]): each
//! command the link delivers goes in through [`teleop_slave::shared::Shared::offer_command`]
//! (the program's sequence filter and latest-value mailbox), and the tick builds the complete
//! state, session tag and network counters included, as in the program. Commands leave
//! through the master's own publisher step ([`CommandStep`]: rate, session stamp and
//! deadband, as the program's publisher thread decides); states through the protocol's
//! [`Deadband`], as the slave's publisher thread gates them. The harness keeps the clock, the
//! link (per direction, the shared impairment model) and the metrics. A session is granted at the start and never ends: the handshake,
//! its keys and the tags are the real-process tests' (`tests/tests/authority.rs`).
//!
//! What is not modelled: thread scheduling jitter and the network stack's own latency (the
//! real-process tests cover those).

mod scenario;
pub mod stability;

pub use self::FeedbackSample as Feedback;
pub use scenario::{
    ArmBackend, Contact, DesiredName, HandScenario, LinkScenario, ModeName, MoveHold, Scenario,
    ScenarioError, SchemeName,
};

use crate::figures::TraceSample;
use crate::link_model::VirtualLink;
use anyhow::Context;
use nalgebra::Vector3;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use teleop_kinematics::baxter::baxter_arm;
use teleop_kinematics::frames::omni_to_baxter;
use teleop_master::command_step::{CommandStep, Publish, SessionStamp};
use teleop_master::control::{ControlOutput, Controller as MasterController, Engagement};
use teleop_master::device::sim::SimDevice;
use teleop_master::device::ServoCallback;
use teleop_master::servo::{HapticServo, Tick, TickObserver};
use teleop_master::shared::Shared as MasterShared;
use teleop_protocol::deadband::Deadband;
use teleop_protocol::link::Received;
use teleop_protocol::{Command, SessionId, SessionTag, SlaveMode, State};
use teleop_slave::arm::kinematic::{KinematicArm, KinematicConfig};
use teleop_slave::arm::model::{ArmModel, NEUTRAL_Q_RAD};
use teleop_slave::arm::sim::{SimArm, SimConfig};
use teleop_slave::arm::Arm;
use teleop_slave::control::Controller as SlaveController;
use teleop_slave::runtime::tick::{network_counters, SlaveTick, TickInput, TickSession};
use teleop_slave::shared::Shared as SlaveShared;

const NS_PER_S: f64 = 1e9;

/// Metrics of one run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RunMetrics {
    /// Simulated seconds.
    pub duration_s: f64,
    /// Seconds the slave spent Engaged.
    pub engaged_s: f64,
    /// Largest master–slave position error while engaged (target vs actual), m.
    pub max_error_m: f64,
    /// RMS of the same, m.
    pub rms_error_m: f64,
    /// Largest force written to the device, N.
    pub max_force_n: f64,
    /// Mean of the same while engaged, N.
    pub mean_force_n: f64,
    /// Commands sent by the master / received by the slave.
    pub commands_sent: u64,
    /// Commands the link delivered.
    pub commands_delivered: u64,
    /// States sent by the slave.
    pub states_sent: u64,
    /// States the link delivered.
    pub states_delivered: u64,
    /// Commands the slave dropped as stale, reordered or invalid.
    pub commands_dropped: u64,
    /// Round-trip estimate the master ended with, s.
    pub final_rtt_estimate_s: f64,
    /// Times the slave entered Holding from Engaged.
    pub disengagements: u64,
    /// The lowest energy stored in the channel over the ticks both ends were engaged, J:
    /// the master port's exact net input (the hand model's motion against the force written)
    /// plus the slave port's net input (its own sums). Below zero the channel generated
    /// energy.
    pub min_channel_energy_j: f64,
    /// How far the slave's passivity controller held its target back from the command at
    /// the end of the run, m.
    pub final_drift_m: f64,
    /// Slave ticks in which its passivity controller cut the target's motion.
    pub slave_passivity_steps: u64,
    /// How far the arm went past the last command it had followed while the slave held
    /// after an engagement ended (a loss, a release): beyond that command along the way the
    /// arm was heading to it, or any distance from it when the arm had reached it, m.
    pub max_hold_overshoot_m: f64,
    /// Master ticks, engaged in both, between which the force written changed by more than
    /// [`FORCE_JUMP_N`].
    pub force_jumps: u64,
    /// The largest change of the force written between two engaged master ticks, N.
    pub max_force_step_n: f64,
    /// Times the slave entered Fault.
    pub faults: u64,
}

/// A change of the force written between two engaged ticks above this is a jump, N.
pub const FORCE_JUMP_N: f64 = 0.5;

/// Everything one run produced.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Metrics.
    pub metrics: RunMetrics,
    /// One sample per slave tick while engaged.
    pub trace: Vec<TraceSample>,
    /// Stylus positions (device axes, m) and velocities (m/s) per master tick, for stability
    /// analysis.
    pub stylus: Vec<StylusSample>,
    /// Per master tick while the master renders from a usable state: the error it renders
    /// from and the force it wrote, both in the slave frame (experiment B).
    pub feedback: Vec<FeedbackSample>,
    /// Every state the slave sent, with its send time (ns, virtual clock).
    pub states: Vec<(u64, State)>,
    /// Every command the master sent, with its send time.
    pub commands: Vec<(u64, Command)>,
    /// Round trips the master observed (a state's arrival minus the send time of the command
    /// it echoes), µs.
    pub rtt_us: Vec<f64>,
}

/// What the operator felt against what the slave reported, one master tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedbackSample {
    /// Time, s.
    pub t_s: f64,
    /// The slave's error (actual − target) in the state rendered from, slave frame, m.
    pub error_m: [f64; 3],
    /// The force written to the device, turned into the slave frame, N.
    pub force_slave_n: [f64; 3],
    /// Ramp/fade gain of the tick (1 when fully engaged).
    pub gain: f64,
}

/// The operator's side of one master tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StylusSample {
    /// Time, s.
    pub t_s: f64,
    /// Stylus position, device axes, m.
    pub position_m: [f64; 3],
    /// Stylus velocity (the hand model's, exact), device axes, m/s.
    pub velocity_m_s: [f64; 3],
    /// Stylus speed, m/s.
    pub speed_m_s: f64,
    /// Force acting on the stylus after this tick (as the device clamps it), device axes, N.
    pub force_vec_n: [f64; 3],
    /// Force written, N (norm).
    pub force_n: f64,
    /// Master engaged.
    pub engaged: bool,
    /// The master's ramp/fade gain.
    pub gain: f64,
    /// The master's scheduled damping, N·s/m.
    pub damping_n_s_per_m: f64,
    /// The master's round-trip estimate, s.
    pub rtt_estimate_s: f64,
    /// Age of the slave state the master rendered from, s (infinite before any).
    pub state_age_s: f64,
    /// The master's passivity observer: energy its port absorbed since engaging, J.
    pub observed_energy_j: f64,
    /// Damping the master's passivity controller injected this tick, N·s/m.
    pub injected_damping_n_s_per_m: f64,
    /// Whether it injected any.
    pub passivity_active: bool,
    /// The exact energy the operator put into the device since the master engaged, J:
    /// `Σ −f · Δx` with the force held between ticks and the hand model's own motion, an
    /// independent check of the observer's bookkeeping.
    pub port_energy_j: f64,
    /// Energy stored in the channel, J: `port_energy_j` plus the slave port's net input
    /// (its latest sums); meaningful while both ends are engaged (`channel_engaged`).
    pub channel_energy_j: f64,
    /// Both ends engaged this tick: the master, and the slave as its latest state says.
    pub channel_engaged: bool,
    /// The master port's own sums (its controller's bookkeeping), J: into the channel, out.
    pub master_port_j: [f64; 2],
    /// The slave's reported input the master's port uses as its budget, J.
    pub master_peer_input_j: f64,
    /// The master port's pool, J.
    pub master_pool_j: f64,
    /// The master's contact model held a surface.
    pub in_contact: bool,
}

/// The session the harness grants at the start: the id the master's commands carry (the
/// programs' command publisher stamps it) and the tag the slave's states carry.
const SESSION: TickSession = TickSession {
    id: SessionId([0x5e; 16]),
    tag: SessionTag(0x5e55_1011),
    generation: 1,
};

/// The master's tick output as the harness reads it: the servo hands each tick to its
/// observers, and this one keeps the last.
#[derive(Debug, Default)]
struct LastOutput(Option<ControlOutput>);

impl TickObserver for LastOutput {
    fn observe(&mut self, tick: &Tick<'_>) {
        self.0 = Some(*tick.output);
    }
}

/// The servo's clock for its compute time: the virtual clock has none to measure.
fn no_compute_clock() -> u64 {
    0
}

enum SimulatedArm {
    Physics(Box<SimArm>),
    Kinematic(Box<KinematicArm>),
}

impl SimulatedArm {
    fn arm(&mut self) -> &mut dyn Arm {
        match self {
            SimulatedArm::Physics(a) => a.as_mut(),
            SimulatedArm::Kinematic(a) => a.as_mut(),
        }
    }
}

/// Runs a scenario to completion.
pub fn run(scenario: &Scenario) -> anyhow::Result<RunResult> {
    scenario.validate()?;
    let mut device = SimDevice::new(scenario.script()?, scenario.device_config())
        .context("building the simulated operator")?;
    let master_cfg = scenario.master_config();
    let master_controller = MasterController::new(master_cfg, Some(device.config().max_force_n))
        .context("building the master controller")?;
    let max_force_n = master_controller.max_force_n();
    let master_period_ns = (NS_PER_S / scenario.master_rate_hz).round() as u64;
    let master_shared = Arc::new(MasterShared::new(master_period_ns));
    master_shared.peer_ready.store(true, Ordering::Release);
    // The programs' status observer first (their totals, state ages and events), then the
    // harness's reader.
    let mut master = HapticServo::observed(
        master_controller,
        Arc::clone(&master_shared),
        no_compute_clock,
        LastOutput::default(),
    );
    let slave_cfg = scenario.slave_config();
    let mut slave = SlaveTick::new(SlaveController::new(slave_cfg));
    let slave_shared = SlaveShared::new();
    // Joint-space mode engages only when the arm matches the mapped master angles (the slave
    // refuses to jump there); a lab operator would first align the arm, so the run starts
    // with the arm at the mapped angles of the operator's first pose.
    let initial_q_rad = match master_cfg.mode {
        teleop_protocol::ControlMode::JointSpace => {
            device.advance_to(0);
            let chain = baxter_arm(slave_cfg.side, slave_cfg.lengths);
            slave_cfg.joint_mapping.map(&device.dh_angles_rad(), &chain)
        }
        teleop_protocol::ControlMode::TaskSpace => NEUTRAL_Q_RAD,
    };
    let model = ArmModel::baxter();
    let mut arm = match scenario.arm {
        ArmBackend::Physics => SimulatedArm::Physics(Box::new(
            SimArm::new(
                &model,
                SimConfig {
                    initial_q_rad,
                    ..scenario.sim_config()?
                },
            )
            .context("building the arm simulator")?,
        )),
        ArmBackend::Kinematic => SimulatedArm::Kinematic(Box::new(
            KinematicArm::new(
                model,
                KinematicConfig {
                    initial_q_rad,
                    ..KinematicConfig::default()
                },
            )
            .context("building the kinematic arm")?,
        )),
    };

    let mut m2s: VirtualLink<Command> =
        VirtualLink::new(scenario.link.forward.clone(), scenario.seed, 0)?;
    let mut s2m: VirtualLink<State> = VirtualLink::new(
        scenario.link.backward.clone(),
        scenario.seed.wrapping_add(1),
        0,
    )?;

    let slave_period_ns = (NS_PER_S / scenario.slave_rate_hz).round() as u64;
    let command_period_ns = (NS_PER_S / scenario.command_rate_hz).round() as u64;
    let end_ns = (scenario.duration_s * NS_PER_S).round() as u64;
    let slave_offset_ns = scenario.slave_clock_offset_ns;

    // The programs' own mailboxes (the latest arrival wins); in front of the slave's, its
    // sequence filter: a late older command never overwrites a newer unread one.
    let mut next_slave_ns = 0u64;
    let mut buf = [0u8; 512];
    let mut metrics = RunMetrics::default();
    let mut trace = Vec::new();
    let mut stylus = Vec::new();
    let mut feedback = Vec::new();
    let mut states = Vec::new();
    let mut commands = Vec::new();
    let mut rtt_us = Vec::new();
    let device_to_slave = master_cfg.mapping.rotation() * omni_to_baxter();
    let mut last_force_n = 0.0f64;
    let mut force_sum = 0.0f64;
    let mut force_ticks = 0u64;
    let mut err_sq_sum = 0.0f64;
    let mut prev_mode = SlaveMode::Disabled;
    let k_f = master_cfg.force.k_f_n_per_m;
    let mut port_energy_j = 0.0f64;
    let mut slave_net_j = 0.0f64;
    let mut slave_engaged = false;
    metrics.min_channel_energy_j = f64::INFINITY;
    scenario
        .deadband
        .validate()
        .context("the scenario's deadband")?;
    let mut command_step = CommandStep::new(command_period_ns, scenario.deadband);
    let stamp = SessionStamp {
        session: SESSION.id,
        generation: SESSION.generation,
    };
    let mut state_gate: Deadband<State> = Deadband::new(scenario.deadband);

    let mut hold_from: Option<(Vector3<f64>, Vector3<f64>)> = None;
    let mut last_followed: Option<(Vector3<f64>, Vector3<f64>)> = None;
    let mut last_engaged_force: Option<Vector3<f64>> = None;
    let mut let_go_done = false;

    let mut t = 0u64;
    while t <= end_ns {
        // The slave side runs first at its instants, so a state it sends at t can reach a
        // zero-delay master in the same tick, as on a fast real link.
        while next_slave_ns <= t {
            let ts = next_slave_ns;
            let slave_now_ns = ts + slave_offset_ns;
            while let Some(cmd) = m2s.recv(ts) {
                slave_shared.offer_command(
                    SESSION.generation,
                    Received {
                        msg: cmd,
                        recv_ns: slave_now_ns,
                    },
                );
            }
            let input = TickInput {
                now_ns: slave_now_ns,
                arm_time_ns: slave_now_ns,
                session: SESSION,
                peer_alive: true,
                reset_fault: false,
                stop_requested: false,
                sibling: None,
                network: network_counters(&slave_shared),
            };
            let out = slave.tick(&input, &slave_shared.commands, arm.arm(), || slave_now_ns);
            if out.arm_refused {
                anyhow::bail!("the simulated arm refused a target");
            }
            let state = out.state;
            slave_net_j = slave.controller().port_energy().net_j();
            slave_engaged = state.mode == SlaveMode::Engaged;
            if state_gate.admit(&state, slave_now_ns) {
                let size = teleop_protocol::encode(&state, &mut buf)
                    .context("encoding a state")?
                    .len();
                s2m.send(ts, state, size);
                states.push((ts, state));
                metrics.states_sent += 1;
            }
            if state.mode == SlaveMode::Engaged {
                let e = Vector3::from(state.position_error_m.map(f64::from));
                let x_s = Vector3::from(state.ee_pose.position_m);
                let x_d = x_s - e;
                let f = e * k_f;
                let f = if f.norm() > max_force_n {
                    f * (max_force_n / f.norm())
                } else {
                    f
                };
                trace.push(TraceSample {
                    t_s: ts as f64 / NS_PER_S,
                    desired_m: x_d.into(),
                    slave_m: x_s.into(),
                    force_n: f.into(),
                    device_force_n: last_force_n,
                });
                metrics.max_error_m = metrics.max_error_m.max(e.norm());
                err_sq_sum += e.norm_squared();
                metrics.engaged_s += slave_period_ns as f64 / NS_PER_S;
            }
            if state.mode == SlaveMode::Engaged {
                // The command the slave follows, in its base frame, and the direction the arm
                // heads to reach it (none when it is there already).
                let e = Vector3::from(state.position_error_m.map(f64::from));
                let x_s = Vector3::from(state.ee_pose.position_m);
                let toward = if e.norm() > 5e-4 {
                    -e / e.norm()
                } else {
                    Vector3::zeros()
                };
                last_followed = Some((x_s - e, toward));
            }
            if prev_mode == SlaveMode::Engaged && state.mode == SlaveMode::Holding {
                metrics.disengagements += 1;
                hold_from = last_followed;
            }
            if state.mode == SlaveMode::Fault && prev_mode != SlaveMode::Fault {
                metrics.faults += 1;
            }
            match (state.mode, hold_from) {
                (SlaveMode::Holding, Some((x_cmd, toward))) => {
                    // Past the command: beyond it along the way the arm was going, or any
                    // distance from it when the arm had reached it.
                    let beyond = Vector3::from(state.ee_pose.position_m) - x_cmd;
                    let past = if toward == Vector3::zeros() {
                        beyond.norm()
                    } else {
                        beyond.dot(&toward)
                    };
                    metrics.max_hold_overshoot_m = metrics.max_hold_overshoot_m.max(past);
                }
                (SlaveMode::Holding, None) => {}
                _ => hold_from = None,
            }
            prev_mode = state.mode;
            next_slave_ns += slave_period_ns;
        }

        // Master tick: the states the link delivered into the servo's mailbox.
        while let Some(state) = s2m.recv(t) {
            if state.echo_sent_ns > 0 && state.echo_sent_ns <= t {
                rtt_us.push((t - state.echo_sent_ns) as f64 * 1e-3);
            }
            master_shared.state.store(Received {
                msg: state,
                recv_ns: t,
            });
        }
        if let Some(t_go) = scenario.let_go_s {
            if !let_go_done && t as f64 / NS_PER_S >= t_go {
                let_go_done = true;
                device.set_hand(teleop_master::device::sim::hand::HandParams {
                    stiffness_n_per_m: 0.0,
                    damping_n_s_per_m: 0.0,
                    ..device.config().hand
                });
            }
        }
        let before_m = device.stylus_position_m();
        device.advance_to(t);
        // The force written last tick acted, unchanged, during the motion just integrated.
        port_energy_j -= device
            .applied_force_n()
            .dot(&(device.stylus_position_m() - before_m));
        let force = master.servo(&device.sample(), t);
        let out = master
            .observer()
            .1
             .0
            .context("the servo handed no tick to its observer")?;
        device.apply_force(&force.force_n);
        let force_norm = device.applied_force_n().norm();
        last_force_n = force_norm;
        metrics.max_force_n = metrics.max_force_n.max(force_norm);
        let engaged = out.telemetry.engagement == Engagement::Engaged;
        if let (true, Some(Received { msg: st, .. })) =
            (out.telemetry.state_usable, master_shared.state.load())
        {
            feedback.push(FeedbackSample {
                t_s: t as f64 / NS_PER_S,
                error_m: st.position_error_m.map(f64::from),
                force_slave_n: (device_to_slave * device.applied_force_n()).into(),
                gain: out.telemetry.gain,
            });
        }
        if engaged {
            force_sum += force_norm;
            force_ticks += 1;
            let f = device.applied_force_n();
            if let Some(prev) = last_engaged_force {
                let step = (f - prev).norm();
                metrics.max_force_step_n = metrics.max_force_step_n.max(step);
                if step > FORCE_JUMP_N {
                    metrics.force_jumps += 1;
                }
            }
            last_engaged_force = Some(f);
        } else {
            last_engaged_force = None;
        }
        if !engaged {
            // Same reset rule as the master's observer: energy counts from the engagement.
            port_energy_j = 0.0;
        }
        let channel_engaged = engaged && slave_engaged;
        let channel_energy_j = port_energy_j + slave_net_j;
        if channel_engaged {
            metrics.min_channel_energy_j = metrics.min_channel_energy_j.min(channel_energy_j);
        }
        stylus.push(StylusSample {
            channel_energy_j,
            channel_engaged,
            master_port_j: [
                out.telemetry.port_energy.input_j,
                out.telemetry.port_energy.output_j,
            ],
            master_peer_input_j: out.telemetry.peer_input_j,
            master_pool_j: out.telemetry.pool_j,
            in_contact: out.telemetry.in_contact,
            t_s: t as f64 / NS_PER_S,
            position_m: device.stylus_position_m().coords.into(),
            velocity_m_s: device.stylus_velocity_m_s().into(),
            speed_m_s: device.stylus_velocity_m_s().norm(),
            force_vec_n: device.applied_force_n().into(),
            force_n: force_norm,
            engaged,
            gain: out.telemetry.gain,
            damping_n_s_per_m: out.telemetry.damping_n_s_per_m,
            rtt_estimate_s: out.telemetry.rtt_estimate_s,
            state_age_s: out.telemetry.state_age_s,
            observed_energy_j: out.telemetry.observed_energy_j,
            injected_damping_n_s_per_m: out.telemetry.injected_damping_n_s_per_m,
            passivity_active: out.telemetry.passivity_active,
            port_energy_j,
        });
        // The command publisher's step, the program's own: the newest command from the
        // servo's mailbox, stamped with the session, at the command rate, through the
        // deadband.
        if let Publish::Send(cmd) = command_step.next(&master_shared.command, Some(stamp), t) {
            let size = teleop_protocol::encode(&cmd, &mut buf)
                .context("encoding a command")?
                .len();
            m2s.send(t, cmd, size);
            command_step.sent(t);
            commands.push((t, cmd));
            metrics.commands_sent += 1;
        }
        metrics.final_rtt_estimate_s = out.telemetry.rtt_estimate_s;
        t += master_period_ns;
    }

    let c = slave.controller().counters();
    metrics.commands_dropped = u64::from(c.stale)
        + u64::from(c.reordered)
        + u64::from(c.invalid)
        + slave_shared.command_filter.filtered();
    metrics.commands_delivered = m2s.counters().delivered;
    metrics.states_delivered = s2m.counters().delivered;
    metrics.duration_s = scenario.duration_s;
    if !metrics.min_channel_energy_j.is_finite() {
        metrics.min_channel_energy_j = 0.0;
    }
    metrics.final_drift_m = slave.controller().drift_m().norm();
    metrics.slave_passivity_steps = slave.controller().passivity_active_steps();
    metrics.mean_force_n = if force_ticks > 0 {
        force_sum / force_ticks as f64
    } else {
        0.0
    };
    metrics.rms_error_m = if trace.is_empty() {
        0.0
    } else {
        (err_sq_sum / trace.len() as f64).sqrt()
    };
    Ok(RunResult {
        metrics,
        trace,
        stylus,
        feedback,
        states,
        commands,
        rtt_us,
    })
}

#[cfg(test)]
mod tests;
