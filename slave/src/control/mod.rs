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
//! 3. **Target**: task space runs one CLIK step toward the engage-relative pose; joint space
//!    maps the Omni angles (e0 held at 0); Holding and Fault run the controlled stop.
//! 4. **Limits** on every target: joint-limit margin, velocity × speed ratio, per-tick step.
//! 5. **Tracking monitor**: a sustained error of the arm from its own targets faults (the
//!    error from the *commanded* pose is what the operator feels, and never faults).
//! 6. **State** message for the master.
//!
//! Joint-space engage policy: the slave *refuses* to engage while any mapped joint is more
//! than `engage_max_joint_error_rad` (default 0.3 rad) from the arm, and engages by itself as
//! soon as the operator, holding the button, brings the master within it. A ramp toward the
//! master would move the arm on its own, with no motion of the operator's hand to explain it;
//! refusing keeps every slave motion a consequence of a master motion.

pub mod events;
pub mod queueing;
pub mod safety;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::clik::{Clik, ClikConfig, ClikTask};
use teleop_kinematics::joint_map::JointMapping;
use teleop_protocol::{Command, CommandCounters, ControlMode, FaultCode, Pose, SlaveMode, State};

pub use events::{Event, Events, Reason, RejectReason};
use safety::{
    clamp_to_margin, limit_step, limit_velocity, validate_command, CommandBounds, Stopper,
    TrackingLimits, TrackingMonitor,
};

use crate::arm::{ArmFault, ArmState, ArmStatus, JOINTS};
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
}

/// Everything one step produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Joint targets for the arm (`None` while disabled: send nothing).
    pub targets_rad: Option<[f64; JOINTS]>,
    /// The state message for the master (`slave_sent_ns` = `now`; the shell may restamp it).
    pub state: State,
    /// What happened.
    pub events: Events,
}

/// Settings of the controller (validated; see `crate::config` for the file form).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// Which arm.
    pub side: Side,
    /// DH lengths of the model the controller inverts.
    pub lengths: BaxterLengths,
    /// CLIK law, task (position only or full pose), gains.
    pub clik: ClikConfig,
    /// Direct angle mapping for joint-space mode.
    pub joint_mapping: JointMapping,
    /// Watchdog: no valid command for this long → Holding.
    pub cmd_timeout_ns: u64,
    /// A command whose one-way delay lies more than this above the link's recent minimum
    /// waited in a queue on the way and is stale (see [`queueing`]); `None` turns the check
    /// off.
    pub max_command_queue_ns: Option<u64>,
    /// Fraction of the velocity limits the targets may use, (0, 1].
    pub speed_ratio: f64,
    /// Distance kept from every joint limit, radians.
    pub joint_limit_margin_rad: f64,
    /// Largest target change of one joint in one tick, radians.
    pub max_step_rad: f64,
    /// Deceleration of the controlled stop, per joint, rad/s².
    pub stop_decel_rad_s2: [f64; JOINTS],
    /// Joint-space engage threshold, radians.
    pub engage_max_joint_error_rad: f64,
    /// Tracking-error fault limits: how far, and how long, the arm may be from the joint
    /// targets it was sent.
    pub tracking: TrackingLimits,
    /// Command validation bounds.
    pub bounds: CommandBounds,
    /// Longest `dt` one step integrates (a late tick does not make a big step), seconds.
    pub max_dt_s: f64,
    /// Task-space velocity feedforward: how far ahead of the commanded position, in seconds
    /// of the commanded velocity, CLIK aims (see [`Feedforward`]). `None` turns it off.
    pub feedforward: Option<FeedforwardConfig>,
}

/// Velocity feedforward of the task-space target.
///
/// CLIK as the paper writes it (`q̇ = K J⁺ e`) is a first-order loop: following a target that
/// moves at `v`, it lags by `v / K`. The classic remedy (Sciavicco & Siciliano) adds the
/// target's velocity, `q̇ = J⁺ (ẋ_d + K e)`, which is the same as aiming at `x_d + ẋ_d / K`.
/// The commanded velocity is estimated from consecutive commands on the master's clock (their
/// `sent_ns`), low-pass filtered; the arm's own position servo adds a lag of its own, which
/// `servo_lag_s` compensates the same way. The reported tracking error is always against
/// `x_d` itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedforwardConfig {
    /// Extra lead for the arm's position servo, seconds (0 for an ideal servo).
    pub servo_lag_s: f64,
    /// Cut-off of the velocity estimate's low-pass filter, Hz.
    pub cutoff_hz: f64,
    /// Largest lead, metres (a bad estimate never aims far off).
    pub max_lead_m: f64,
}

impl Default for FeedforwardConfig {
    fn default() -> Self {
        Self {
            servo_lag_s: 0.03,
            cutoff_hz: 8.0,
            max_lead_m: 0.03,
        }
    }
}

/// The commanded velocity, estimated from consecutive commands.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Feedforward {
    last: Option<(u64, Vector3<f64>)>,
    velocity_m_s: Vector3<f64>,
    /// The interval between the last two commands (master clock), ns; 0 before two.
    period_ns: u64,
    /// When the last command arrived (slave clock), ns.
    last_recv_ns: Option<u64>,
    /// The longest recent gap between arrivals, ns, forgotten with a 1 s time constant: a
    /// jittery link bunches commands, and a gap it usually shows is not the master stopping.
    recent_gap_ns: f64,
    /// Whether the last target had a lead in it.
    leading: bool,
}

/// The lead of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Lead {
    lead_m: Vector3<f64>,
    /// The commands fell silent since the last tick: the lead the target still carries is
    /// to be taken out at once.
    fell_silent: bool,
}

/// Arrival gaps this long or longer are outages, not jitter; they do not widen the silence
/// threshold.
const OUTAGE_GAP_NS: u64 = 100_000_000;

impl Feedforward {
    /// Forgets the history (at every capture: a new anchor starts at rest).
    fn reset(&mut self, sent_ns: u64, position_m: Vector3<f64>) {
        self.last = Some((sent_ns, position_m));
        self.velocity_m_s = Vector3::zeros();
        self.leading = false;
    }

    fn observe(
        &mut self,
        cfg: &FeedforwardConfig,
        sent_ns: u64,
        recv_ns: u64,
        position_m: Vector3<f64>,
    ) {
        if let Some(r0) = self.last_recv_ns {
            let gap_ns = recv_ns.saturating_sub(r0);
            if gap_ns < OUTAGE_GAP_NS {
                let forget = (-(gap_ns as f64) * 1e-9).exp();
                self.recent_gap_ns = (self.recent_gap_ns * forget).max(gap_ns as f64);
            }
        }
        self.last_recv_ns = Some(recv_ns);
        if let Some((t0, p0)) = self.last {
            let dt_s = sent_ns.saturating_sub(t0) as f64 * 1e-9;
            if dt_s <= 0.0 {
                return;
            }
            if dt_s < 0.1 {
                self.period_ns = sent_ns - t0;
                let raw = (position_m - p0) / dt_s;
                let alpha = 1.0 - (-dt_s * core::f64::consts::TAU * cfg.cutoff_hz).exp();
                self.velocity_m_s += (raw - self.velocity_m_s) * alpha;
            } else {
                // A gap: the old velocity says nothing about now.
                self.velocity_m_s = Vector3::zeros();
            }
        }
        self.last = Some((sent_ns, position_m));
    }

    /// The lead while commands keep coming; none once no new command arrived for two command
    /// periods, or twice the longest recent arrival gap if the link bunches them (`silent_ns`
    /// since the last one): the velocity it extrapolates is the master's, and a master that
    /// fell silent is not moving the target any more.
    fn lead_while_fresh(
        &mut self,
        cfg: &FeedforwardConfig,
        gain_per_s: f64,
        silent_ns: u64,
    ) -> Lead {
        let threshold_ns = (2 * self.period_ns).max((2.0 * self.recent_gap_ns) as u64);
        let lead_m = if self.period_ns == 0 || silent_ns > threshold_ns {
            Vector3::zeros()
        } else {
            self.lead_m(cfg, gain_per_s)
        };
        let leading = lead_m != Vector3::zeros();
        let fell_silent = self.leading && !leading;
        self.leading = leading;
        Lead {
            lead_m,
            fell_silent,
        }
    }

    fn lead_s(&self, cfg: &FeedforwardConfig, gain_per_s: f64) -> f64 {
        (if gain_per_s > 0.0 {
            1.0 / gain_per_s
        } else {
            0.0
        }) + cfg.servo_lag_s
    }

    fn lead_m(&self, cfg: &FeedforwardConfig, gain_per_s: f64) -> Vector3<f64> {
        let lead_s = self.lead_s(cfg, gain_per_s);
        let lead = self.velocity_m_s * lead_s;
        let n = lead.norm();
        if n > cfg.max_lead_m && n > 0.0 {
            lead * (cfg.max_lead_m / n)
        } else {
            lead
        }
    }
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            side: Side::Left,
            lengths: BaxterLengths::Urdf,
            clik: ClikConfig::default(),
            joint_mapping: JointMapping::default(),
            cmd_timeout_ns: 100_000_000,
            max_command_queue_ns: Some(100_000_000),
            speed_ratio: 0.5,
            joint_limit_margin_rad: 0.05,
            max_step_rad: 0.02,
            stop_decel_rad_s2: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0],
            engage_max_joint_error_rad: 0.3,
            tracking: TrackingLimits {
                max_position_error_m: 0.1,
                max_orientation_error_rad: 0.5,
                sustain_ns: 200_000_000,
            },
            bounds: CommandBounds::default(),
            max_dt_s: 0.02,
            feedforward: Some(FeedforwardConfig::default()),
        }
    }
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

/// Converts a wire pose to an isometry (the quaternion is normalised).
pub fn pose_to_isometry(p: &Pose) -> Isometry3<f64> {
    let [w, x, y, z] = p.orientation_wxyz;
    Isometry3::from_parts(
        Translation3::new(p.position_m[0], p.position_m[1], p.position_m[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// Converts an isometry to a wire pose.
pub fn isometry_to_pose(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.quaternion();
    Pose {
        position_m: [p.translation.x, p.translation.y, p.translation.z],
        orientation_wxyz: [q.w, q.i, q.j, q.k],
    }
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
    consumed_epoch: Option<u32>,
    last_seen_epoch: Option<u32>,
    rearmed: bool,
    clutch_pending: bool,
    refused_reported: bool,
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
            consumed_epoch: None,
            last_seen_epoch: None,
            // A freshly started slave never engages on the first command: it needs an
            // operator action it observed (release → press) in the current session.
            rearmed: false,
            clutch_pending: false,
            refused_reported: false,
            tracking: TrackingMonitor::default(),
            last_servo_error_m: 0.0,
            state_seq: 0,
            feedforward: Feedforward::default(),
            delay_floor: DelayFloor::new(DELAY_FLOOR_WINDOW_NS),
            hold_from_arm: false,
            session_changed: false,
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

    /// The current fault code.
    pub fn fault(&self) -> FaultCode {
        self.fault
    }

    /// Command counters (stale, reordered, invalid).
    pub fn counters(&self) -> CommandCounters {
        self.counters
    }

    /// How often each limiting stage acted.
    pub fn limit_counters(&self) -> LimitCounters {
        self.limits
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
        self.last_seen_epoch = None;
        self.rearmed = false;
        self.clutch_pending = false;
        self.session_changed = true;
    }

    fn set_mode(&mut self, to: SlaveMode, reason: Reason, events: &mut Events) {
        if self.mode != to {
            events.push(Event::ModeChanged {
                from: self.mode,
                to,
                reason,
            });
            self.mode = to;
        }
    }

    /// Faults hold where the arm *is*, not where it was told to go (it may be pushing on an
    /// obstacle), decelerating from its measured velocity. The target therefore moves back by
    /// the tracking lag at the fault: toward the arm, never away from it.
    fn raise_fault(&mut self, code: FaultCode, arm: &ArmState, events: &mut Events) {
        if self.mode == SlaveMode::Fault {
            return;
        }
        self.fault = code;
        events.push(Event::FaultRaised { code });
        let v = core::array::from_fn(|i| {
            let vmax = self.velocity_rad_s[i] * self.config.speed_ratio;
            arm.qd_rad_s[i].clamp(-vmax, vmax)
        });
        self.stopper = Stopper::new(arm.q_rad, v);
        self.q_target = arm.q_rad;
        self.anchor = None;
        self.rearmed = false;
        self.set_mode(SlaveMode::Fault, Reason::Fault, events);
    }

    fn enter_holding(&mut self, reason: Reason, events: &mut Events) {
        self.stopper = Stopper::new(self.q_target, self.target_v);
        if let Some(a) = self.anchor.take() {
            self.consumed_epoch = Some(a.epoch);
        }
        // Releasing the operator button is itself the start of a new operator action: the
        // next press engages. Every other cause needs a new action after it.
        self.rearmed = reason == Reason::OperatorReleased;
        self.refused_reported = false;
        self.set_mode(SlaveMode::Holding, reason, events);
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
        // Operator actions that re-arm engagement after a disengage: the operator button seen
        // released, or a change of engage epoch after the session's first command (the master
        // changes it only at a new press). The first command of a session sets the epoch and
        // re-arms nothing.
        if !cmd.buttons.operator_present
            || self
                .last_seen_epoch
                .is_some_and(|seen| seen != cmd.engage_epoch)
        {
            self.rearmed = true;
        }
        self.last_seen_epoch = Some(cmd.engage_epoch);
        if self.clutch_pending && !cmd.buttons.clutch {
            self.clutch_pending = false;
            self.rearmed = true;
        }
        if !cmd.buttons.operator_present {
            self.refused_reported = false;
        }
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

    fn fk(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        self.clik.chain().fk(q)
    }

    fn capture(&mut self, cmd: &Command, events: &mut Events) {
        self.anchor = Some(Anchor {
            epoch: cmd.engage_epoch,
            mode: cmd.mode,
            slave0: self.fk(&self.q_target),
            cmd0: pose_to_isometry(&cmd.pose),
        });
        self.consumed_epoch = Some(cmd.engage_epoch);
        self.tracking.reset();
        self.feedforward
            .reset(cmd.sent_ns, Vector3::from(cmd.pose.position_m));
        events.push(Event::Captured {
            epoch: cmd.engage_epoch,
        });
    }

    fn try_engage(&mut self, arm: &ArmState, events: &mut Events) {
        let Some(rc) = self.last_cmd else { return };
        let cmd = rc.command;
        if cmd.mode == ControlMode::JointSpace {
            let mapped = self
                .config
                .joint_mapping
                .map(&cmd.omni_angles_rad, self.clik.chain());
            let worst = (0..JOINTS)
                .map(|i| (i, (mapped[i] - arm.q_rad[i]).abs()))
                .fold((0, 0.0_f64), |a, b| if b.1 > a.1 { b } else { a });
            if worst.1 > self.config.engage_max_joint_error_rad {
                if !self.refused_reported {
                    self.refused_reported = true;
                    events.push(Event::EngageRefused {
                        joint: worst.0,
                        error_rad: worst.1,
                    });
                }
                return;
            }
        }
        // Bumpless: continue from the hold target, at rest.
        self.q_target = self.stopper.target();
        self.target_v = [0.0; JOINTS];
        self.capture(&cmd, events);
        self.rearmed = false;
        self.set_mode(SlaveMode::Engaged, Reason::OperatorEngaged, events);
    }

    /// The desired pose of a task-space command relative to the engage anchor:
    /// position `p_slave0 + (p_cmd − p_cmd0)`, orientation `R_slave0 · R_cmd0⁻¹ · R_cmd`.
    fn task_target(anchor: &Anchor, cmd: &Command) -> Isometry3<f64> {
        let c = pose_to_isometry(&cmd.pose);
        let p = anchor.slave0.translation.vector
            + (c.translation.vector - anchor.cmd0.translation.vector);
        let r = anchor.slave0.rotation * (anchor.cmd0.rotation.inverse() * c.rotation);
        Isometry3::from_parts(Translation3::from(p), r)
    }

    fn limit(&mut self, raw: [f64; JOINTS], dt_s: f64) -> [f64; JOINTS] {
        let mut q = raw;
        if clamp_to_margin(
            &mut q,
            &self.lower_rad,
            &self.upper_rad,
            self.config.joint_limit_margin_rad,
        ) {
            self.limits.margin += 1;
        }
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

    /// One control step.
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
            if self.mode != SlaveMode::Fault {
                self.set_mode(SlaveMode::Disabled, Reason::ArmDisabled, &mut events);
            }
            let state = self.state_message(now, None, [0.0; 3]);
            return StepOutput {
                targets_rad: None,
                state,
                events,
            };
        };

        if self.hold_from_arm {
            self.hold_from_arm = false;
            self.q_target = arm.q_rad;
            self.target_v = [0.0; JOINTS];
            self.stopper = Stopper::new(arm.q_rad, [0.0; JOINTS]);
        }

        // Faults the arm reports.
        if let Some(f) = input.arm_status.fault {
            let code = match f {
                ArmFault::EStop => FaultCode::EmergencyStop,
                _ => FaultCode::ArmFault,
            };
            self.raise_fault(code, &arm, &mut events);
        }

        // Enable / disable.
        if !input.arm_status.enabled {
            if self.mode != SlaveMode::Fault {
                self.anchor = None;
                self.set_mode(SlaveMode::Disabled, Reason::ArmDisabled, &mut events);
            }
            self.q_target = arm.q_rad;
            self.target_v = [0.0; JOINTS];
            self.stopper = Stopper::new(arm.q_rad, [0.0; JOINTS]);
            let error =
                self.fk(&arm.q_rad).translation.vector - self.fk(&self.q_target).translation.vector;
            let state = self.state_message(now, Some(&arm), error.into());
            return StepOutput {
                targets_rad: None,
                state,
                events,
            };
        }
        if self.mode == SlaveMode::Disabled {
            self.q_target = arm.q_rad;
            self.target_v = [0.0; JOINTS];
            self.stopper = Stopper::new(arm.q_rad, [0.0; JOINTS]);
            self.rearmed = false;
            self.set_mode(SlaveMode::Holding, Reason::ArmEnabled, &mut events);
        }

        if std::mem::take(&mut self.session_changed) && self.mode == SlaveMode::Engaged {
            self.enter_holding(Reason::SessionChanged, &mut events);
            self.rearmed = false;
        }

        if input.reset_fault && self.mode == SlaveMode::Fault && input.arm_status.fault.is_none() {
            self.fault = FaultCode::None;
            self.q_target = self.stopper.target();
            self.target_v = [0.0; JOINTS];
            self.tracking.reset();
            self.set_mode(SlaveMode::Holding, Reason::Reset, &mut events);
            self.rearmed = false;
        }

        // An arm behind a network whose state is stale (or whose link is down) holds by
        // itself: no targets, Holding, and a new operator action once it is back.
        if input.arm_status.stale {
            if self.mode == SlaveMode::Engaged {
                self.enter_holding(Reason::ArmStale, &mut events);
            }
            if self.mode != SlaveMode::Fault {
                self.rearmed = false;
                self.q_target = arm.q_rad;
                self.target_v = [0.0; JOINTS];
                self.stopper = Stopper::new(arm.q_rad, [0.0; JOINTS]);
            }
            let state = self.state_message(now, Some(&arm), [0.0; 3]);
            return StepOutput {
                targets_rad: None,
                state,
                events,
            };
        }

        // Leaving Engaged.
        if self.mode == SlaveMode::Engaged {
            let cmd = self.last_cmd.map(|c| c.command);
            let anchor = self.anchor;
            if input.stop_requested {
                self.enter_holding(Reason::Shutdown, &mut events);
            } else if !input.link.ready() {
                self.enter_holding(Reason::LinkLost, &mut events);
            } else if !self.fresh(now) {
                let gap_ns = self.last_cmd.map_or(0, |c| now.saturating_sub(c.recv_ns));
                events.push(Event::WatchdogTimeout { gap_ns });
                self.enter_holding(Reason::Watchdog, &mut events);
            } else if let (Some(cmd), Some(anchor)) = (cmd, anchor) {
                if !cmd.buttons.operator_present {
                    self.enter_holding(Reason::OperatorReleased, &mut events);
                } else if cmd.buttons.clutch {
                    self.clutch_pending = true;
                    self.enter_holding(Reason::Clutch, &mut events);
                } else if cmd.mode != anchor.mode {
                    self.enter_holding(Reason::ModeSwitch, &mut events);
                } else if cmd.engage_epoch != anchor.epoch {
                    self.capture(&cmd, &mut events);
                }
            }
        }

        // Entering Engaged.
        if self.mode == SlaveMode::Holding
            && !input.stop_requested
            && input.link.ready()
            && self.fresh(now)
            && self.rearmed
        {
            if let Some(c) = self.last_cmd {
                if c.command.buttons.operator_present && !c.command.buttons.clutch {
                    self.try_engage(&arm, &mut events);
                }
            }
        }

        // Targets.
        let previous = self.q_target;
        let mut desired_position = None;
        match self.mode {
            SlaveMode::Engaged => {
                let (Some(rc), Some(anchor)) = (self.last_cmd, self.anchor) else {
                    // Unreachable by construction; hold rather than guess.
                    self.enter_holding(Reason::Fault, &mut events);
                    return self.finish(now, &arm, previous, None, dt_s, events);
                };
                let raw = match anchor.mode {
                    ControlMode::TaskSpace => {
                        let target = Self::task_target(&anchor, &rc.command);
                        desired_position = Some(target.translation.vector);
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
                        if lead.fell_silent && gain_per_s > 0.0 {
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
                        desired_position = Some(self.fk(&mapped).translation.vector);
                        mapped
                    }
                };
                if raw.iter().any(|v| !v.is_finite()) {
                    self.raise_fault(FaultCode::IkFailure, &arm, &mut events);
                } else {
                    self.q_target = self.limit(raw, dt_s);
                }
            }
            SlaveMode::Holding | SlaveMode::Fault => {
                let mut q = self.stopper.step(dt_s, &self.config.stop_decel_rad_s2);
                if clamp_to_margin(
                    &mut q,
                    &self.lower_rad,
                    &self.upper_rad,
                    self.config.joint_limit_margin_rad,
                ) {
                    self.limits.margin += 1;
                }
                self.q_target = q;
            }
            SlaveMode::Disabled => {}
        }
        self.finish(now, &arm, previous, desired_position, dt_s, events)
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
        arm: &ArmState,
        previous: [f64; JOINTS],
        desired_position: Option<Vector3<f64>>,
        dt_s: f64,
        mut events: Events,
    ) -> StepOutput {
        if dt_s > 0.0 {
            self.target_v = core::array::from_fn(|i| (self.q_target[i] - previous[i]) / dt_s);
        }
        let measured_pose = self.fk(&arm.q_rad);
        let measured = measured_pose.translation.vector;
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
                self.raise_fault(FaultCode::TrackingErrorLimit, arm, &mut events);
                self.target_v = [0.0; JOINTS];
            }
        } else {
            self.last_servo_error_m = 0.0;
        }
        let targets_rad = match self.mode {
            SlaveMode::Disabled => None,
            _ => Some(self.q_target),
        };
        let state = self.state_message(now, Some(arm), error.into());
        StepOutput {
            targets_rad,
            state,
            events,
        }
    }

    fn state_message(&mut self, now: u64, arm: Option<&ArmState>, error_m: [f64; 3]) -> State {
        self.state_seq += 1;
        let mut s = State {
            seq: self.state_seq,
            slave_sent_ns: now,
            mode: self.mode,
            fault: self.fault,
            counters: self.counters,
            ..State::default()
        };
        if let Some(c) = self.last_cmd {
            s.echo_seq = c.command.seq;
            s.echo_sent_ns = c.command.sent_ns;
            s.slave_recv_ns = c.recv_ns;
        }
        if let Some(a) = arm {
            s.q_rad = a.q_rad.map(|v| v as f32);
            s.qd_rad_s = a.qd_rad_s.map(|v| v as f32);
            s.ee_pose = isometry_to_pose(&self.fk(&a.q_rad));
        }
        s.set_position_error_m(error_m);
        s
    }

    /// The end-effector position the controller's model gives for `q`.
    pub fn fk_position(&self, q_rad: &[f64; JOINTS]) -> Point3<f64> {
        Point3::from(self.fk(q_rad).translation.vector)
    }
}

#[cfg(test)]
mod feedforward_tests {
    use super::*;

    #[test]
    fn a_steady_command_velocity_gives_the_lead_that_cancels_the_clik_lag() {
        let cfg = FeedforwardConfig::default();
        let mut ff = Feedforward::default();
        let v = Vector3::new(0.1, -0.05, 0.02);
        ff.reset(0, Vector3::zeros());
        for i in 1..=2000u64 {
            ff.observe(&cfg, i * 1_000_000, i * 1_000_000, v * (i as f64 * 1e-3));
        }
        assert!((ff.velocity_m_s - v).norm() < 1e-9, "{:?}", ff.velocity_m_s);
        let lead = ff.lead_m(&cfg, 20.0);
        let expected = v * (1.0 / 20.0 + cfg.servo_lag_s);
        assert!((lead - expected).norm() < 1e-9);
    }

    /// Commands every 1 ms: the lead holds through 2 ms of silence and is gone after 3 ms,
    /// once (the step that takes it out of the target happens at one tick only). A link that
    /// bunches commands into 8 ms gaps widens the threshold to 16 ms, and a second of
    /// regular arrivals narrows it again.
    #[test]
    fn silence_drops_the_lead_once_after_the_usual_gap() {
        let cfg = FeedforwardConfig::default();
        let mut ff = Feedforward::default();
        ff.reset(0, Vector3::zeros());
        let ms = 1_000_000u64;
        let mut t_ns = 0;
        let arrive = |ff: &mut Feedforward, t_ns: u64| {
            ff.observe(
                &cfg,
                t_ns,
                t_ns,
                Vector3::new(t_ns as f64 * 1e-10, 0.0, 0.0),
            );
        };
        for _ in 0..200 {
            t_ns += ms;
            arrive(&mut ff, t_ns);
        }
        let held = ff.lead_while_fresh(&cfg, 20.0, 2 * ms);
        assert!(held.lead_m.norm() > 0.0 && !held.fell_silent);
        let dropped = ff.lead_while_fresh(&cfg, 20.0, 3 * ms);
        assert_eq!(dropped.lead_m, Vector3::zeros());
        assert!(dropped.fell_silent);
        assert!(!ff.lead_while_fresh(&cfg, 20.0, 4 * ms).fell_silent);

        // Bunched: every 8th millisecond eight commands at once.
        for _ in 0..20 {
            t_ns += 8 * ms;
            for _ in 0..8 {
                arrive(&mut ff, t_ns);
            }
        }
        assert!(ff.lead_while_fresh(&cfg, 20.0, 12 * ms).lead_m.norm() > 0.0);
        assert_eq!(
            ff.lead_while_fresh(&cfg, 20.0, 17 * ms).lead_m,
            Vector3::zeros()
        );
        for _ in 0..3000 {
            t_ns += ms;
            arrive(&mut ff, t_ns);
        }
        assert_eq!(
            ff.lead_while_fresh(&cfg, 20.0, 3 * ms).lead_m,
            Vector3::zeros()
        );
    }

    #[test]
    fn the_lead_is_bounded_and_a_gap_forgets_the_velocity() {
        let cfg = FeedforwardConfig::default();
        let mut ff = Feedforward::default();
        ff.reset(0, Vector3::zeros());
        for i in 1..=500u64 {
            let t_ns = i * 1_000_000;
            ff.observe(&cfg, t_ns, t_ns, Vector3::new(i as f64 * 0.01, 0.0, 0.0));
        }
        assert!((ff.lead_m(&cfg, 20.0).norm() - cfg.max_lead_m).abs() < 1e-12);
        // Half a second without commands, then one: the old velocity is dropped.
        ff.observe(
            &cfg,
            1_000_000_000,
            1_000_000_000,
            Vector3::new(5.0, 0.0, 0.0),
        );
        assert_eq!(ff.velocity_m_s, Vector3::zeros());
    }
}
