//! The pure control core: one `step` from (latest command, arm state, now) to (joint targets,
//! the `State` message, events).
//!
//! No clock, thread, socket or log inside: time is passed in, so the same code runs in the
//! real-time shell and in a deterministic harness on a virtual clock. The step is a fixed
//! pipeline:
//!
//! 1. **Intake**: a new command (already in sequence: the network side's
//!    [`crate::shared::CommandFilter`] drops duplicates and older ones before the mailbox, so
//!    that a late old command never overwrites a newer unread one) is validated
//!    ([`safety::validate_command`]; rejected ones are counted as invalid) and aged (older
//!    than `cmd_timeout` when read, or queued on the way for longer than
//!    `max_command_queue`, [`queueing::DelayFloor`]: stale).
//! 2. **Mode machine** `Disabled → Holding → Engaged`, and `Fault` (see [`Controller::step`]).
//! 3. **Target**: task space runs one CLIK step toward the engage-relative pose, held back by
//!    the slave's port of the two-port passivity controller ([`passivity`]); joint space maps
//!    the Omni angles (e0 held at 0); Holding and Fault run the controlled stop.
//! 4. **Limits** on every target: joint-limit margin, velocity × speed ratio, per-tick step.
//! 5. **Tracking monitor**: a sustained error of the arm from its own targets faults (the
//!    error from the *commanded* pose is what the operator feels, and never faults).
//! 6. **State** message for the master, built in one place ([`Controller::state_message`])
//!    from the controller's own part and what only the program's network side knows
//!    ([`Outbound`]: the session's tag, the counters of messages dropped before the mailbox,
//!    the send stamp). The program's tick (`crate::runtime::tick`) and the lab's harness hand
//!    it the network side's view; [`Controller::step`] alone builds it with none.
//!
//! Joint-space engage policy: the slave *refuses* to engage while any mapped joint is more
//! than `engage_max_joint_error_rad` (default 0.3 rad) from the arm, and engages by itself as
//! soon as the operator, holding the button, brings the master within it. A ramp toward the
//! master would move the arm on its own, with no motion of the operator's hand to explain it;
//! refusing keeps every slave motion a consequence of a master motion.

mod brake;
mod config;
pub mod events;
mod feedforward;
#[cfg(test)]
mod fk_count;
pub mod keep_clear;
mod measured;
mod mode;
pub mod passivity;
pub mod queueing;
pub mod safety;

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use teleop_kinematics::baxter::baxter_arm;
use teleop_kinematics::clik::{Clik, ClikTask};
use teleop_protocol::{
    Command, CommandCounters, ControlMode, FaultCode, Pose, SessionTag, SlaveMode, State,
};

pub use config::ControlConfig;
pub use events::{Event, Events, Reason, RejectReason};
pub use feedforward::FeedforwardConfig;
use feedforward::{Feedforward, Lead};
pub use measured::MeasuredArm;
use mode::{Next, OperatorActions};
pub use passivity::PassivityConfig;
use passivity::{PortInput, SlavePort};
use safety::{
    clamp_to_margin, limit_step, limit_velocity, validate_command, Stopper, TrackingMonitor,
};

use crate::arm::{ArmState, ArmStatus, JOINTS};
use keep_clear::{ClearanceStatus, KeepClear, SiblingView};
use queueing::DelayFloor;

/// How long the delay floor remembers the link's fastest command (see [`queueing`]): long
/// enough to span a loss burst or a stall, short enough to learn a slower route in seconds.
const DELAY_FLOOR_WINDOW_NS: u64 = 10_000_000_000;

/// A command as the network side stored it: the message and when it arrived (slave clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceivedCommand {
    /// The decoded command.
    pub command: Command,
    /// The slave's monotonic clock when it arrived, nanoseconds.
    pub recv_ns: u64,
}

/// The link as the network side sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// A master completed the handshake with this protocol version.
    pub handshake_ok: bool,
    /// The master's liveliness token is present.
    pub peer_alive: bool,
}

impl LinkStatus {
    /// Handshake done and peer alive.
    pub fn ready(&self) -> bool {
        self.handshake_ok && self.peer_alive
    }
}

/// Everything one step reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInput {
    /// The slave's clock now, nanoseconds.
    pub now_ns: u64,
    /// The newest command since the previous step, if one arrived.
    pub command: Option<ReceivedCommand>,
    /// The arm's latest state (`None` before the first one).
    pub arm: Option<ArmState>,
    /// The arm's enabled flag and faults.
    pub arm_status: ArmStatus,
    /// Handshake and liveliness.
    pub link: LinkStatus,
    /// An explicit request to clear a fault.
    pub reset_fault: bool,
    /// The shell is shutting down: stop and hold, never engage.
    pub stop_requested: bool,
    /// The robot's other arm, when a clearance stage is configured ([`keep_clear`]).
    pub sibling: Option<SiblingView>,
}

impl StepInput {
    /// A step with everything well: a master handshaken and alive, the arm enabled without
    /// a fault and in state `arm`, no reset, no stop, no other arm. What benches and tests
    /// of the controller's work start from.
    pub fn connected(now_ns: u64, command: Option<ReceivedCommand>, arm: ArmState) -> Self {
        Self {
            now_ns,
            command,
            arm: Some(arm),
            arm_status: ArmStatus {
                enabled: true,
                fault: None,
                stale: false,
            },
            link: LinkStatus {
                handshake_ok: true,
                peer_alive: true,
            },
            reset_fault: false,
            stop_requested: false,
            sibling: None,
        }
    }
}

/// Everything one step produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Joint targets for the arm (`None` while disabled: send nothing).
    pub targets_rad: Option<[f64; JOINTS]>,
    /// The state message for the master, with no network side ([`Outbound::standalone`]:
    /// `slave_sent_ns` = `now`, no session tag, the controller's counters only).
    pub state: State,
    /// What happened.
    pub events: Events,
}

/// The first half of a step ([`Controller::step_targets`]): the targets and events, and what
/// the state message will be built from once the targets have gone to the arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stepped {
    /// Joint targets for the arm (`None` while disabled: send nothing).
    pub targets_rad: Option<[f64; JOINTS]>,
    /// What happened.
    pub events: Events,
    /// The controller's part of the state message.
    pub basis: StateBasis,
}

/// The controller's part of one state message: the arm the step measured and the reported
/// error (the rest is the controller's own: mode, fault, counters, echo, energy).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateBasis {
    arm: Option<MeasuredArm>,
    error_m: [f64; 3],
}

/// What the network side counted before the command mailbox: only it sees these messages,
/// so the state's counters take them from here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NetworkCounters {
    /// Command payloads that failed to decode (added to `counters.invalid`).
    pub undecodable: u64,
    /// Commands the sequence filter ([`crate::shared::CommandFilter`]) dropped: a number
    /// not above the session's highest (`counters.reordered`).
    pub filtered: u64,
    /// Commands and probes of another session (`counters.foreign`).
    pub foreign: u64,
    /// Commands, probes and releases whose tag did not verify (`counters.unauthenticated`).
    pub unauthenticated: u64,
}

/// What only the program around the controller knows about a state message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outbound {
    /// The current session's public tag ([`SessionTag::NONE`] while nobody holds the slave).
    pub session_tag: SessionTag,
    /// The network side's counters.
    pub network: NetworkCounters,
    /// The send stamp, slave clock, ns.
    pub sent_ns: u64,
}

impl Outbound {
    /// No network side: no tag, nothing counted before the mailbox, stamped at `now_ns`.
    pub fn standalone(now_ns: u64) -> Self {
        Outbound {
            sent_ns: now_ns,
            ..Outbound::default()
        }
    }
}

fn saturating_u32(v: u64) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

/// Whether a clearance status refuses the arm's steps toward the obstacle.
fn holds(s: ClearanceStatus) -> bool {
    s.code().holds()
}

/// How many targets each limiting stage changed (since start).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LimitCounters {
    /// Ticks the joint-limit margin clamped a target.
    pub margin: u64,
    /// Ticks the velocity limit clamped a target.
    pub velocity: u64,
    /// Ticks the per-tick step cap clamped a target.
    pub step: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Anchor {
    epoch: u32,
    mode: ControlMode,
    slave0: Isometry3<f64>,
    cmd0: Isometry3<f64>,
}

/// The slave controller.
#[derive(Debug, Clone)]
pub struct Controller {
    config: ControlConfig,
    clik: Clik<JOINTS>,
    lower_rad: [f64; JOINTS],
    upper_rad: [f64; JOINTS],
    velocity_rad_s: [f64; JOINTS],
    mode: SlaveMode,
    fault: FaultCode,
    counters: CommandCounters,
    limits: LimitCounters,
    last_cmd: Option<ReceivedCommand>,
    last_now_ns: Option<u64>,
    q_target: [f64; JOINTS],
    target_v: [f64; JOINTS],
    stopper: Stopper,
    anchor: Option<Anchor>,
    operator: OperatorActions,
    tracking: TrackingMonitor,
    /// The arm's distance from its previous targets, last engaged tick (0 otherwise), m.
    last_servo_error_m: f64,
    state_seq: u64,
    feedforward: Feedforward,
    delay_floor: DelayFloor,
    /// Started in `Fault`: hold where the arm is at the first state read (there is no
    /// earlier target).
    hold_from_arm: bool,
    /// A session change not yet acted on: an engaged arm holds at the next step.
    session_changed: bool,
    /// The slave's port of the channel: the passive target and the energy sums.
    port: SlavePort,
    /// The brake for a silent stream is stopping the engaged arm (see [`brake`]).
    braking: bool,
    /// The clearance stage, when configured.
    keep_clear: Option<KeepClear>,
}

impl Controller {
    /// A controller in `Disabled`.
    pub fn new(config: ControlConfig) -> Self {
        let chain = baxter_arm(config.side, config.lengths);
        let lower_rad = chain.lower_limits();
        let upper_rad = chain.upper_limits();
        let velocity_rad_s = chain.velocity_limits();
        Self {
            clik: Clik::new(chain, config.clik),
            config,
            lower_rad,
            upper_rad,
            velocity_rad_s,
            mode: SlaveMode::Disabled,
            fault: FaultCode::None,
            counters: CommandCounters::default(),
            limits: LimitCounters::default(),
            last_cmd: None,
            last_now_ns: None,
            q_target: [0.0; JOINTS],
            target_v: [0.0; JOINTS],
            stopper: Stopper::new([0.0; JOINTS], [0.0; JOINTS]),
            anchor: None,
            operator: OperatorActions::new(),
            tracking: TrackingMonitor::default(),
            last_servo_error_m: 0.0,
            state_seq: 0,
            feedforward: Feedforward::default(),
            delay_floor: DelayFloor::new(DELAY_FLOOR_WINDOW_NS),
            hold_from_arm: false,
            session_changed: false,
            port: SlavePort::default(),
            braking: false,
            keep_clear: config
                .clearance
                .map(|c| KeepClear::new(config.side, config.lengths, c)),
        }
    }

    /// A controller that starts in `Fault` with `code`: a slave stopped in a fault starts in
    /// it again until reset (the program persists the fault in its state directory).
    pub fn new_in_fault(config: ControlConfig, code: FaultCode) -> Self {
        let mut c = Self::new(config);
        c.mode = SlaveMode::Fault;
        c.fault = code;
        c.hold_from_arm = true;
        c
    }

    /// The settings.
    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// The current mode.
    pub fn mode(&self) -> SlaveMode {
        self.mode
    }

    /// How far the arm was from the targets it was sent, at the last engaged tick, metres:
    /// the error the `TrackingErrorLimit` fault watches (see [`Controller::step`]).
    pub fn servo_error_m(&self) -> f64 {
        self.last_servo_error_m
    }

    /// What the clearance stage did at the last step, and the gap it saw, m
    /// ([`ClearanceStatus::Off`] and infinity without a stage).
    pub fn clearance(&self) -> (ClearanceStatus, f64) {
        self.keep_clear
            .as_ref()
            .map_or((ClearanceStatus::Off, f64::INFINITY), |k| {
                (k.status(), k.gap_m())
            })
    }

    /// The current fault code.
    pub fn fault(&self) -> FaultCode {
        self.fault
    }

    /// The controller's own command counters: stale and invalid. `reordered`, `foreign` and
    /// `unauthenticated` stay 0 here: those commands are dropped before the mailbox, and the
    /// state message takes them from the network side ([`NetworkCounters`]).
    pub fn counters(&self) -> CommandCounters {
        self.counters
    }

    /// How often each limiting stage acted.
    pub fn limit_counters(&self) -> LimitCounters {
        self.limits
    }

    /// The energy the slave's port exchanged with the channel in the current engagement.
    pub fn port_energy(&self) -> teleop_protocol::PortEnergy {
        self.port.energy()
    }

    /// How far the passivity controller holds the target back from the command,
    /// `commanded − target`, slave base frame, m.
    pub fn drift_m(&self) -> Vector3<f64> {
        self.port.drift_m()
    }

    /// Steps in which the passivity controller cut the target's motion.
    pub fn passivity_active_steps(&self) -> u64 {
        self.port.active_steps()
    }

    /// The last target sent (meaningful outside `Disabled`).
    pub fn target_rad(&self) -> [f64; JOINTS] {
        self.q_target
    }

    /// A new master session began (or the last one ended): forget the delay floor, the last
    /// command and every operator action seen, so that engaging needs a release → press
    /// observed in the new session. An engaged arm holds at its next step (no fresh command).
    pub fn new_session(&mut self) {
        self.delay_floor.reset();
        self.last_cmd = None;
        self.operator.forget();
        self.session_changed = true;
    }

    fn intake(&mut self, rc: ReceivedCommand, now_ns: u64, events: &mut Events) {
        let cmd = &rc.command;
        if let Err(reason) = validate_command(cmd, &self.config.bounds) {
            self.counters.invalid = self.counters.invalid.saturating_add(1);
            events.push(Event::CommandRejected {
                seq: cmd.seq,
                reason,
            });
            return;
        }
        let age_ns = now_ns.saturating_sub(rc.recv_ns);
        if age_ns > self.config.cmd_timeout_ns {
            self.counters.stale = self.counters.stale.saturating_add(1);
            events.push(Event::CommandStale {
                seq: cmd.seq,
                age_ns,
            });
            return;
        }
        // Only commands in sequence (the network side's filter) shape the delay floor: an old
        // session's command replayed cannot move it.
        let queued_ns = self.delay_floor.excess_ns(rc.recv_ns, cmd.sent_ns);
        if self
            .config
            .max_command_queue_ns
            .is_some_and(|max| queued_ns > max)
        {
            self.counters.stale = self.counters.stale.saturating_add(1);
            events.push(Event::CommandQueued {
                seq: cmd.seq,
                queued_ns,
            });
            return;
        }
        // Operator actions that re-arm engagement after a disengage (see [`mode`]).
        self.operator.observe(cmd);
        if let Some(ff) = &self.config.feedforward {
            self.feedforward.observe(
                ff,
                cmd.sent_ns,
                rc.recv_ns,
                Vector3::from(cmd.pose.position_m),
            );
        }
        self.last_cmd = Some(ReceivedCommand {
            command: *cmd,
            recv_ns: rc.recv_ns.min(now_ns),
        });
    }

    fn fresh(&self, now_ns: u64) -> bool {
        self.last_cmd
            .is_some_and(|c| now_ns.saturating_sub(c.recv_ns) <= self.config.cmd_timeout_ns)
    }

    /// The forward kinematics of the controller's model: every call of the controller goes
    /// through here (a test build counts them: `fk_count`).
    fn fk(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        #[cfg(test)]
        fk_count::record(q);
        self.clik.chain().fk(q)
    }

    /// Goes on with the anchor of a press a link-caused hold interrupted (see `mode`): the
    /// port's books go on too (the master's did not restart; its grants are sums over the
    /// press).
    fn resume(&mut self, anchor: Anchor, cmd: &Command) {
        self.anchor = Some(anchor);
        self.tracking.reset();
        self.feedforward
            .reset(cmd.sent_ns, Vector3::from(cmd.pose.position_m));
    }

    /// Re-captures the offsets of a press a link-caused hold interrupted where the arm is
    /// held; the port's books go on, its target starts at the new anchor.
    fn recapture_after_loss(&mut self, cmd: &Command, events: &mut Events) {
        self.anchor_at(cmd, events);
        self.port
            .reanchor(self.fk(&self.q_target).translation.vector);
    }

    fn capture(&mut self, cmd: &Command, events: &mut Events) {
        self.anchor_at(cmd, events);
        self.port.reset();
    }

    /// The anchor at `cmd` and the arm's current target; tracking and feedforward restart.
    fn anchor_at(&mut self, cmd: &Command, events: &mut Events) {
        self.anchor = Some(Anchor {
            epoch: cmd.engage_epoch,
            mode: cmd.mode,
            slave0: self.fk(&self.q_target),
            cmd0: cmd.pose.to_isometry(),
        });
        self.tracking.reset();
        self.braking = false;
        self.feedforward
            .reset(cmd.sent_ns, Vector3::from(cmd.pose.position_m));
        events.push(Event::Captured {
            epoch: cmd.engage_epoch,
        });
    }

    /// The desired pose of a task-space command relative to the engage anchor:
    /// position `p_slave0 + (p_cmd − p_cmd0)`, orientation `R_slave0 · R_cmd0⁻¹ · R_cmd`.
    fn task_target(anchor: &Anchor, cmd: &Command) -> Isometry3<f64> {
        let c = cmd.pose.to_isometry();
        let p = anchor.slave0.translation.vector
            + (c.translation.vector - anchor.cmd0.translation.vector);
        let r = anchor.slave0.rotation * (anchor.cmd0.rotation.inverse() * c.rotation);
        Isometry3::from_parts(Translation3::from(p), r)
    }

    /// The joint-limit margin, counted when it acts.
    fn keep_in_margin(&mut self, q: &mut [f64; JOINTS]) {
        if clamp_to_margin(
            q,
            &self.lower_rad,
            &self.upper_rad,
            self.config.joint_limit_margin_rad,
        ) {
            self.limits.margin += 1;
        }
    }

    fn limit(&mut self, raw: [f64; JOINTS], dt_s: f64) -> [f64; JOINTS] {
        let mut q = raw;
        self.keep_in_margin(&mut q);
        if limit_velocity(
            &mut q,
            &self.q_target,
            &self.velocity_rad_s,
            self.config.speed_ratio,
            dt_s,
        ) {
            self.limits.velocity += 1;
        }
        if limit_step(&mut q, &self.q_target, self.config.max_step_rad) {
            self.limits.step += 1;
        }
        q
    }

    /// One control step: the command's intake, the mode machine's transitions
    /// ([`mode`]), the current mode's targets, then the limits, the tracking monitor and the
    /// state message.
    ///
    /// Mode rules: `Disabled` while the arm's motors are off (no targets are sent); the arm
    /// enabled → `Holding`. `Holding → Engaged` needs a completed handshake with a live peer,
    /// a fresh command (within `cmd_timeout`), operator present, clutch released, and a new
    /// operator action since the last disengage (a change of engage epoch, a release and
    /// re-press of the operator button, or the clutch released after a clutch hold). `Engaged →
    /// Holding` (controlled stop) on the watchdog, the operator button released, the clutch,
    /// a link loss, a switch of control mode, or shutdown; a new epoch while engaged
    /// re-captures the offsets. Any mode → `Fault` on an arm fault, a non-finite target or a
    /// sustained error of the arm from its targets (see `finish`); only `reset_fault` leaves
    /// it, to `Holding`.
    pub fn step(&mut self, input: &StepInput) -> StepOutput {
        let stepped = self.step_targets(input);
        let state = self.state_message(&stepped.basis, &Outbound::standalone(input.now_ns));
        StepOutput {
            targets_rad: stepped.targets_rad,
            state,
            events: stepped.events,
        }
    }

    /// The step up to the targets (see [`Controller::step`]); the state message follows with
    /// [`Controller::state_message`], once the targets have gone to the arm.
    pub fn step_targets(&mut self, input: &StepInput) -> Stepped {
        let now = input.now_ns;
        let mut events = Events::new();
        let dt_s = match self.last_now_ns {
            Some(t) => (now.saturating_sub(t) as f64 * 1e-9).min(self.config.max_dt_s),
            None => 0.0,
        };
        self.last_now_ns = Some(now);

        if let Some(rc) = input.command {
            self.intake(rc, now, &mut events);
        }

        let Some(arm) = input.arm else {
            self.without_arm(&mut events);
            return Stepped {
                targets_rad: None,
                events,
                basis: StateBasis {
                    arm: None,
                    error_m: [0.0; 3],
                },
            };
        };

        // The one forward kinematics of the arm's angles this step (see [`measured`]).
        let arm = MeasuredArm {
            state: arm,
            ee_pose: self.fk(&arm.q_rad),
        };
        if let Next::Idle = self.transitions(input, &arm, now, &mut events) {
            return Stepped {
                targets_rad: None,
                events,
                basis: StateBasis {
                    arm: Some(arm),
                    error_m: [0.0; 3],
                },
            };
        }

        let previous = self.q_target;
        let desired_position = match self.mode {
            SlaveMode::Engaged => self.run_engaged(&arm, now, dt_s, &mut events),
            SlaveMode::Holding | SlaveMode::Fault => {
                self.run_stop(dt_s);
                None
            }
            SlaveMode::Disabled => None,
        };
        self.keep_clear_of_sibling(&previous, input.sibling.as_ref(), &mut events);
        self.finish(now, &arm, previous, desired_position, dt_s, events)
    }

    /// The engaged target: one CLIK step toward the engage-relative pose (task space, with
    /// the feedforward lead) or the mapped Omni angles (joint space), then the limits; a
    /// non-finite result faults. Returns the desired position (what the reported error is
    /// measured against).
    fn run_engaged(
        &mut self,
        arm: &MeasuredArm,
        now: u64,
        dt_s: f64,
        events: &mut Events,
    ) -> Option<Vector3<f64>> {
        let (Some(rc), Some(anchor)) = (self.last_cmd, self.anchor) else {
            // Unreachable by construction; hold rather than guess.
            self.enter_holding(Reason::Fault, arm, events);
            return None;
        };
        let desired_position;
        let arm_m = arm.ee_m();
        let cmd = &rc.command;
        let raw = match anchor.mode {
            ControlMode::TaskSpace => {
                let commanded = Self::task_target(&anchor, cmd);
                let passive_m = self.port.step(
                    &self.config.passivity,
                    &PortInput {
                        commanded_m: commanded.translation.vector,
                        arm_m,
                        coupling_n_per_m: f64::from(cmd.coupling_n_per_m),
                        master_granted_j: cmd.energy.granted_j(),
                    },
                    dt_s,
                    true,
                );
                let target =
                    Isometry3::from_parts(Translation3::from(passive_m), commanded.rotation);
                // The error is reported against the command, not the passive target: the
                // master renders the arm where it is, whatever the port held back.
                desired_position = Some(commanded.translation.vector);
                let gain_per_s = self.config.clik.gain_position_per_s;
                let lead = match &self.config.feedforward {
                    Some(ff) => self.feedforward.lead_while_fresh(
                        ff,
                        gain_per_s,
                        now.saturating_sub(rc.recv_ns),
                    ),
                    None => Lead {
                        lead_m: Vector3::zeros(),
                        fell_silent: false,
                    },
                };
                let aim = Isometry3::from_parts(
                    Translation3::from(target.translation.vector + lead.lead_m),
                    target.rotation,
                );
                let silent = self.config.feedforward.is_some()
                    && self
                        .feedforward
                        .silent_for_brake(now.saturating_sub(rc.recv_ns));
                if let Some(q) = self.silence_brake(arm, silent, commanded.translation.vector, dt_s)
                {
                    q
                } else if lead.fell_silent && gain_per_s > 0.0 {
                    // The target ran ahead of the last command by the lead, and the
                    // arm's servo follows it there. One full Gauss–Newton step
                    // (`K·Δt = 1`) takes the target back to the last command at once,
                    // not at CLIK's rate; the joint limits below spread it over a few
                    // ticks. (Aiming behind the command to brake the arm bought the
                    // physics arm 0.3 mm: its servo's momentum, not the target, is what
                    // is left.)
                    self.clik
                        .step(&self.q_target, &target, 1.0 / gain_per_s)
                        .q_rad
                } else if dt_s > 0.0 {
                    self.clik.step(&self.q_target, &aim, dt_s).q_rad
                } else {
                    self.q_target
                }
            }
            ControlMode::JointSpace => {
                let mapped = self
                    .config
                    .joint_mapping
                    .map(&rc.command.omni_angles_rad, self.clik.chain());
                // The mapped angles are the target: the port only accounts their motion.
                let mapped_m = self.fk(&mapped).translation.vector;
                self.port.step(
                    &self.config.passivity,
                    &PortInput {
                        commanded_m: mapped_m,
                        arm_m,
                        coupling_n_per_m: f64::from(cmd.coupling_n_per_m),
                        master_granted_j: cmd.energy.granted_j(),
                    },
                    dt_s,
                    false,
                );
                desired_position = Some(mapped_m);
                mapped
            }
        };
        if raw.iter().any(|v| !v.is_finite()) {
            self.raise_fault(FaultCode::IkFailure, &arm.state, events);
        } else {
            self.q_target = self.limit(raw, dt_s);
        }
        desired_position
    }

    /// The clearance stage on this step's target (every mode that sends targets): shortened
    /// or refused when it would close on the other arm or the body; a change between moving
    /// and held is an event (the operator's reason, logged outside the loop).
    fn keep_clear_of_sibling(
        &mut self,
        previous: &[f64; JOINTS],
        sibling: Option<&SiblingView>,
        events: &mut Events,
    ) {
        let Some(k) = self.keep_clear.as_mut() else {
            return;
        };
        if self.mode == SlaveMode::Disabled {
            return;
        }
        let was = k.status();
        self.q_target = k.apply(previous, &self.q_target, sibling);
        let now = k.status();
        if holds(was) != holds(now) {
            events.push(Event::Clearance {
                status: now,
                gap_m: k.gap_m(),
            });
        }
    }

    /// Holding and Fault: the controlled stop, inside the joint-limit margin.
    fn run_stop(&mut self, dt_s: f64) {
        let mut q = self.stopper.step(dt_s, &self.config.stop_decel_rad_s2);
        self.keep_in_margin(&mut q);
        self.q_target = q;
    }

    /// Velocities, the tracking monitor and the state message, after the targets.
    ///
    /// Two errors, for two purposes. The *reported* error (`State.position_error_m`, what the
    /// operator feels) is the arm against the commanded pose: at the edge of the workspace or
    /// of a joint range it grows, and the operator feels the wall. The *monitored* error (the
    /// `TrackingErrorLimit` fault) is the arm against the joint targets it was sent last tick:
    /// it grows only when the arm does not follow its own targets (an obstacle, a failing
    /// servo, a robot that ignores us), which is what needs the arm stopped. Reaching for an
    /// unreachable pose is not a fault; the targets stop at the limits.
    fn finish(
        &mut self,
        now: u64,
        arm: &MeasuredArm,
        previous: [f64; JOINTS],
        desired_position: Option<Vector3<f64>>,
        dt_s: f64,
        mut events: Events,
    ) -> Stepped {
        if dt_s > 0.0 {
            self.target_v = core::array::from_fn(|i| (self.q_target[i] - previous[i]) / dt_s);
        }
        let measured_pose = arm.ee_pose;
        let measured = arm.ee_m();
        let desired =
            desired_position.unwrap_or_else(|| self.fk(&self.q_target).translation.vector);
        let error = measured - desired;
        if self.mode == SlaveMode::Engaged {
            let servo_target = self.fk(&previous);
            let servo_error_m = (measured - servo_target.translation.vector).norm();
            let servo_orientation_error_rad = if self.config.clik.task == ClikTask::Pose {
                measured_pose.rotation.angle_to(&servo_target.rotation)
            } else {
                0.0
            };
            self.last_servo_error_m = servo_error_m;
            if self.tracking.update(
                now,
                servo_error_m,
                servo_orientation_error_rad,
                &self.config.tracking,
            ) {
                self.raise_fault(FaultCode::TrackingErrorLimit, &arm.state, &mut events);
                self.target_v = [0.0; JOINTS];
            }
        } else {
            self.last_servo_error_m = 0.0;
        }
        let targets_rad = match self.mode {
            SlaveMode::Disabled => None,
            _ => Some(self.q_target),
        };
        Stepped {
            targets_rad,
            events,
            basis: StateBasis {
                arm: Some(*arm),
                error_m: error.into(),
            },
        }
    }

    /// The state message of the step that returned `basis`, complete: the one place a
    /// `State` is built. Call it once per step (it numbers the states).
    pub fn state_message(&mut self, basis: &StateBasis, outbound: &Outbound) -> State {
        self.state_seq += 1;
        let network = &outbound.network;
        let counters = CommandCounters {
            invalid: self
                .counters
                .invalid
                .saturating_add(saturating_u32(network.undecodable)),
            reordered: self
                .counters
                .reordered
                .saturating_add(saturating_u32(network.filtered)),
            foreign: saturating_u32(network.foreign),
            unauthenticated: saturating_u32(network.unauthenticated),
            ..self.counters
        };
        let mut s = State {
            seq: self.state_seq,
            slave_sent_ns: outbound.sent_ns,
            session_tag: outbound.session_tag,
            mode: self.mode,
            fault: self.fault,
            counters,
            ..State::default()
        };
        let arm = basis.arm.as_ref();
        let error_m = basis.error_m;
        if let Some(c) = self.last_cmd {
            s.echo_seq = c.command.seq;
            s.echo_sent_ns = c.command.sent_ns;
            s.slave_recv_ns = c.recv_ns;
        }
        s.energy = self.port.report();
        if let Some(k) = &self.keep_clear {
            s.clearance = k.report();
        }
        if let Some(a) = arm {
            s.q_rad = a.state.q_rad.map(|v| v as f32);
            s.qd_rad_s = a.state.qd_rad_s.map(|v| v as f32);
            s.ee_pose = Pose::from_isometry(&a.ee_pose);
        }
        s.set_position_error_m(error_m);
        s
    }

    /// The end-effector position the controller's model gives for `q`.
    pub fn fk_position(&self, q_rad: &[f64; JOINTS]) -> Point3<f64> {
        Point3::from(self.fk(q_rad).translation.vector)
    }
}
