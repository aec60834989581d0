//! The haptic servo: the controller wired to the mailboxes, as one [`ServoCallback`].
//!
//! Whichever thread runs the servo — our polled loop or a device's own scheduler — each tick
//! reads the newest slave state from its mailbox, steps the pure controller, publishes the
//! command into the outgoing mailbox, stores a telemetry snapshot for the status line, hands
//! the tick's output to its [`TickObserver`] (the recorder, the force-alignment probe), and
//! records period and compute time. Nothing here allocates, locks or logs: events are OR-ed
//! into an atomic word that the status thread drains and logs, and whatever is only analysis
//! is computed by the observer's consumers on other threads.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::Thread;

use teleop_protocol::link::Received;
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::master_to_slave::Command;
use teleop_protocol::slave_to_master::State;
use teleop_protocol::stats::atomic::{AtomicHistogram, LoopStats};
use teleop_protocol::stats::clock_offset::ClockOffset;

use crate::control::{ControlInput, ControlOutput, Controller, Engagement, Telemetry};
use crate::device::{DeviceSample, ForceCommand, ServoCallback};

/// What the servo shares with the network side and the status line.
#[derive(Debug)]
pub struct ServoShared {
    /// Newest slave state, written by the network side.
    pub state: Arc<Mailbox<Received<State>>>,
    /// Newest command, read by the network side.
    pub command: Arc<Mailbox<Command>>,
    /// The network side's command publisher thread, woken (`unpark`, a futex: no lock, no
    /// allocation) after each command is stored, so that the command leaves within
    /// microseconds of the tick that made it.
    pub command_waker: Arc<OnceLock<Thread>>,
    /// Handshake done and the slave alive (set by the network side).
    pub peer_ready: Arc<AtomicBool>,
    /// Timing of the servo ticks.
    pub loop_stats: Arc<LoopStats>,
    /// Telemetry of the latest tick, for status lines and recordings.
    pub telemetry: Arc<Mailbox<TickReport>>,
    /// Events since the status thread last drained them (bits of `ControlEvents`).
    pub pending_events: Arc<AtomicU32>,
    /// Session totals (maxima and RMS), for the end-of-run summary.
    pub totals: Arc<SessionTotals>,
    /// The slave's clock offset, estimated by the network side from each state.
    pub clock_offset: Arc<ClockOffset>,
    /// Age of the slave state each force was rendered from (from the slave's send time,
    /// through the clock offset), per tick with a usable state; 10 µs buckets to 1 s.
    pub state_age: Arc<AtomicHistogram>,
}

/// Totals over a session, written by the servo (one writer), read by anyone.
#[derive(Debug)]
pub struct SessionTotals {
    max_force_bits: AtomicU64,
    max_error_bits: AtomicU64,
    sum_sq_error_bits: AtomicU64,
    engaged_ticks: AtomicU64,
    contact_force_sum_bits: AtomicU64,
    contact_ticks: AtomicU64,
    min_channel_energy_bits: AtomicU64,
}

impl Default for SessionTotals {
    fn default() -> Self {
        SessionTotals {
            max_force_bits: AtomicU64::new(0),
            max_error_bits: AtomicU64::new(0),
            sum_sq_error_bits: AtomicU64::new(0),
            engaged_ticks: AtomicU64::new(0),
            contact_force_sum_bits: AtomicU64::new(0),
            contact_ticks: AtomicU64::new(0),
            min_channel_energy_bits: AtomicU64::new(f64::INFINITY.to_bits()),
        }
    }
}

/// What one servo tick adds to the [`SessionTotals`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickTotals {
    /// The force written, N.
    pub force_n: f64,
    /// The slave's tracking error in the state rendered from, m (a usable state only).
    pub tracking_error_m: Option<f64>,
    /// The contact model held a surface.
    pub in_contact: bool,
    /// The energy stored in the channel by both programs' own sums — this port's net input
    /// plus the slave's, as its state reports them — while both ends are engaged, J.
    pub channel_energy_j: Option<f64>,
}

/// The force–error alignment (measured off the servo by [`crate::alignment`]): the worst
/// angle so far.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct AlignmentSummary {
    /// Worst angle between the rendered spring force and the slave's error seen in the
    /// device axes, over ticks with more than 0.05 N, degrees (equation 10 says 0 for the
    /// echoed variant: the force points toward the slave).
    pub worst_force_error_angle_deg: f64,
    /// Ticks that angle was measured on.
    pub aligned_ticks: u64,
}

/// A snapshot of [`SessionTotals`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct TotalsSummary {
    /// Largest force rendered, N.
    pub max_force_n: f64,
    /// Largest slave tracking error seen while engaged, m.
    pub max_tracking_error_m: f64,
    /// RMS of the slave tracking error over engaged ticks with a usable state, m.
    pub rms_tracking_error_m: f64,
    /// Those ticks.
    pub engaged_ticks: u64,
    /// Mean force rendered while the contact model held a surface, N (0 without a contact).
    pub contact_force_mean_n: f64,
    /// Those ticks.
    pub contact_ticks: u64,
    /// Lowest energy stored in the channel by both programs' sums (this port's net input
    /// plus the slave's reported one) while both ends were engaged, J; `None` before both
    /// were. Negative would mean the channel gave out more than it was given.
    pub min_channel_energy_j: Option<f64>,
    /// The force–error alignment, measured off the servo's thread ([`crate::alignment`]);
    /// the default until filled in.
    #[serde(flatten)]
    pub alignment: AlignmentSummary,
}

impl SessionTotals {
    fn record(&self, tick: &TickTotals) {
        let r = Ordering::Relaxed;
        let force_n = tick.force_n;
        if force_n > f64::from_bits(self.max_force_bits.load(r)) {
            self.max_force_bits.store(force_n.to_bits(), r);
        }
        if let Some(e) = tick.tracking_error_m {
            if e > f64::from_bits(self.max_error_bits.load(r)) {
                self.max_error_bits.store(e.to_bits(), r);
            }
            let sum = f64::from_bits(self.sum_sq_error_bits.load(r)) + e * e;
            self.sum_sq_error_bits.store(sum.to_bits(), r);
            self.engaged_ticks.fetch_add(1, r);
        }
        if tick.in_contact {
            let sum = f64::from_bits(self.contact_force_sum_bits.load(r)) + force_n;
            self.contact_force_sum_bits.store(sum.to_bits(), r);
            self.contact_ticks.fetch_add(1, r);
        }
        if let Some(e) = tick.channel_energy_j.filter(|e| e.is_finite()) {
            if e < f64::from_bits(self.min_channel_energy_bits.load(r)) {
                self.min_channel_energy_bits.store(e.to_bits(), r);
            }
        }
    }

    /// Snapshot, with the alignment measured elsewhere.
    pub fn summary(&self, alignment: AlignmentSummary) -> TotalsSummary {
        let r = Ordering::Relaxed;
        let n = self.engaged_ticks.load(r);
        TotalsSummary {
            max_force_n: f64::from_bits(self.max_force_bits.load(r)),
            max_tracking_error_m: f64::from_bits(self.max_error_bits.load(r)),
            rms_tracking_error_m: if n == 0 {
                0.0
            } else {
                (f64::from_bits(self.sum_sq_error_bits.load(r)) / n as f64).sqrt()
            },
            engaged_ticks: n,
            contact_force_mean_n: match self.contact_ticks.load(r) {
                0 => 0.0,
                c => f64::from_bits(self.contact_force_sum_bits.load(r)) / c as f64,
            },
            contact_ticks: self.contact_ticks.load(r),
            min_channel_energy_j: Some(f64::from_bits(self.min_channel_energy_bits.load(r)))
                .filter(|e| e.is_finite()),
            alignment,
        }
    }
}

impl ServoShared {
    /// Fresh shared state for a loop of `nominal_period_ns`.
    pub fn new(nominal_period_ns: u64) -> ServoShared {
        ServoShared {
            state: Arc::new(Mailbox::new()),
            command: Arc::new(Mailbox::new()),
            command_waker: Arc::new(OnceLock::new()),
            peer_ready: Arc::new(AtomicBool::new(false)),
            loop_stats: Arc::new(LoopStats::new(nominal_period_ns)),
            telemetry: Arc::new(Mailbox::new()),
            pending_events: Arc::new(AtomicU32::new(0)),
            totals: Arc::new(SessionTotals::default()),
            clock_offset: Arc::new(ClockOffset::default()),
            state_age: Arc::new(AtomicHistogram::new(10_000, 100_000)),
        }
    }

    /// Handles for a second user (same mailboxes).
    pub fn handles(&self) -> ServoShared {
        ServoShared {
            state: Arc::clone(&self.state),
            command: Arc::clone(&self.command),
            command_waker: Arc::clone(&self.command_waker),
            peer_ready: Arc::clone(&self.peer_ready),
            loop_stats: Arc::clone(&self.loop_stats),
            telemetry: Arc::clone(&self.telemetry),
            pending_events: Arc::clone(&self.pending_events),
            totals: Arc::clone(&self.totals),
            clock_offset: Arc::clone(&self.clock_offset),
            state_age: Arc::clone(&self.state_age),
        }
    }
}

/// One tick's report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickReport {
    /// Tick time, ns.
    pub now_ns: u64,
    /// Force written, N.
    pub force_n: [f64; 3],
    /// Controller telemetry.
    pub telemetry: Telemetry,
    /// The device sample.
    pub sample: DeviceSample,
}

/// What one tick did, as the servo hands it to its [`TickObserver`].
#[derive(Debug, Clone, Copy)]
pub struct Tick<'a> {
    /// Tick time, ns.
    pub now_ns: u64,
    /// The device sample the tick read.
    pub sample: &'a DeviceSample,
    /// The controller's output: the force written, the command issued (if any), events and
    /// telemetry.
    pub output: &'a ControlOutput,
    /// The slave state the tick read from its mailbox, with its mailbox version (a state
    /// seen on several ticks keeps its version).
    pub state: Option<(u64, &'a Received<State>)>,
}

/// Sees every tick right after the controller stepped, on the servo's own thread.
///
/// Why an observer rather than a second reader of the mailboxes: the servo already holds the
/// tick's output and the state it read, so an observer (the recorder, the force-alignment
/// probe) gets them for free and cannot see a newer state or a command of another tick. It
/// runs inside the 1 kHz path: it must not allocate, lock, log or block; it hands values on
/// through lock-free queues and leaves the analysis to another thread.
pub trait TickObserver: Send {
    /// Called once per tick, after the command was stored.
    fn observe(&mut self, tick: &Tick<'_>);
}

/// No observer.
impl TickObserver for () {
    fn observe(&mut self, _: &Tick<'_>) {}
}

/// Two observers, in order.
impl<A: TickObserver, B: TickObserver> TickObserver for (A, B) {
    fn observe(&mut self, tick: &Tick<'_>) {
        self.0.observe(tick);
        self.1.observe(tick);
    }
}

impl<O: TickObserver> TickObserver for Option<O> {
    fn observe(&mut self, tick: &Tick<'_>) {
        if let Some(o) = self {
            o.observe(tick);
        }
    }
}

/// The controller as a servo callback, handing each tick to an observer `O`.
#[derive(Debug)]
pub struct HapticServo<O = ()> {
    controller: Controller,
    shared: ServoShared,
    last_now_ns: Option<u64>,
    clock: fn() -> u64,
    observer: O,
}

impl HapticServo {
    /// A servo around `controller`. `clock` measures compute time only (the tick's own time
    /// is the `now_ns` it is called with).
    pub fn new(controller: Controller, shared: ServoShared, clock: fn() -> u64) -> HapticServo {
        HapticServo::with_observer(controller, shared, clock, ())
    }
}

impl<O: TickObserver> HapticServo<O> {
    /// A servo that hands each tick to `observer`.
    pub fn with_observer(
        controller: Controller,
        shared: ServoShared,
        clock: fn() -> u64,
        observer: O,
    ) -> HapticServo<O> {
        HapticServo {
            controller,
            shared,
            last_now_ns: None,
            clock,
            observer,
        }
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The observer.
    pub fn observer(&self) -> &O {
        &self.observer
    }
}

impl<O: TickObserver> ServoCallback for HapticServo<O> {
    fn servo(&mut self, sample: &DeviceSample, now_ns: u64) -> ForceCommand {
        let t0 = (self.clock)();
        let received = self.shared.state.load_versioned();
        let state = received.map(|(version, r)| (version, r.msg));
        let out = self.controller.step(&ControlInput {
            sample: *sample,
            state,
            peer_ready: self.shared.peer_ready.load(Ordering::Acquire),
            now_ns,
        });
        if let Some(cmd) = out.command {
            self.shared.command.store(cmd);
            if let Some(publisher) = self.shared.command_waker.get() {
                publisher.unpark();
            }
        }
        if !out.events.is_empty() {
            self.shared
                .pending_events
                .fetch_or(out.events.bits(), Ordering::Relaxed);
        }
        self.shared.telemetry.store(TickReport {
            now_ns,
            force_n: [
                out.force.force_n.x,
                out.force.force_n.y,
                out.force.force_n.z,
            ],
            telemetry: out.telemetry,
            sample: *sample,
        });
        // Aged only once the clock offset is known (before that the slave's stamp means
        // nothing on our clock).
        if let (Some((_, r)), true, Some(offset_ns)) = (
            &received,
            out.telemetry.state_usable,
            self.shared.clock_offset.offset_ns(),
        ) {
            let sent_ns = (r.msg.slave_sent_ns as i128 - offset_ns as i128).max(0) as u64;
            self.shared.state_age.record(now_ns.saturating_sub(sent_ns));
        }
        let usable = state.filter(|_| out.telemetry.state_usable).map(|(_, s)| s);
        self.shared.totals.record(&TickTotals {
            force_n: out.force.force_n.norm(),
            tracking_error_m: usable.map(|s| f64::from(s.tracking_error_m)),
            in_contact: out.telemetry.in_contact && out.telemetry.engagement == Engagement::Engaged,
            channel_energy_j: usable.map(|s| {
                out.telemetry.port_energy.net_j() + s.energy.input_j() - s.energy.output_j()
            }),
        });
        self.observer.observe(&Tick {
            now_ns,
            sample,
            output: &out,
            state: received.as_ref().map(|(v, r)| (*v, r)),
        });
        let period = self.last_now_ns.map(|t| now_ns.saturating_sub(t));
        self.last_now_ns = Some(now_ns);
        let t1 = (self.clock)();
        self.shared.loop_stats.record(period, t1.saturating_sub(t0));
        out.force
    }
}
