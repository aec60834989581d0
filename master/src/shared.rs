//! What the master's servo shares with the network side, the status line and the end of the
//! run: the contract between the real-time tick and everything else.
//!
//! Why a file of its own: the network side (zenoh's callbacks, the command publisher), the
//! status line and the summary import this, never the real-time shell (`crate::servo`), so
//! the arrows inside the master point one way. Every field is lock-free (mailboxes that keep
//! the newest value, atomics, histograms of atomic buckets) and the block is shared as one
//! `Arc<Shared>`, like the slave's (`teleop_slave::shared`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::OnceLock;
use std::thread::Thread;

use teleop_protocol::link::Received;
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::master_to_slave::Command;
use teleop_protocol::queue::DropQueue;
use teleop_protocol::slave_to_master::State;
use teleop_protocol::stats::atomic::{AtomicHistogram, LoopStats};
use teleop_protocol::stats::clock_offset::ClockOffset;

use crate::control::Telemetry;
use crate::device::DeviceSample;
use crate::events::Event;

/// Capacity of the event queue: a second of a condition that begins and ends on alternate
/// ticks, four of the status thread's polls (events beyond it are dropped and counted).
pub const EVENT_QUEUE_LEN: usize = 1024;

/// What the servo shares with the network side and the status line: plain lock-free fields,
/// shared as one `Arc<Shared>`.
#[derive(Debug)]
pub struct Shared {
    /// Newest slave state, written by the network side.
    pub state: Mailbox<Received<State>>,
    /// Newest command, read by the network side.
    pub command: Mailbox<Command>,
    /// The network side's command publisher thread, woken (`unpark`, a futex: no lock, no
    /// allocation) after each command is stored, so that the command leaves within
    /// microseconds of the tick that made it.
    pub command_waker: OnceLock<Thread>,
    /// Handshake done and the slave alive (set by the network side).
    pub peer_ready: AtomicBool,
    /// Which session the network side is in (0 before the first, then 1, 2, … per accepted
    /// handshake): the controller wants a fresh press in each (`ControlInput::peer_session`).
    pub peer_session: AtomicU64,
    /// How many times the servo saw the operator ask for the next target (the clutch held
    /// alone while disengaged, [`crate::pairing`]), and the tick of the latest, ns.
    pub next_target_asks: AtomicU64,
    /// See [`Shared::next_target_asks`].
    pub next_target_at_ns: AtomicU64,
    /// Timing of the servo ticks (the servo's own measurement).
    pub loop_stats: LoopStats,
    /// Telemetry of the latest tick, for the status line (written by the status observer,
    /// [`crate::status::StatusObserver`], as are the next three).
    pub telemetry: Mailbox<TickReport>,
    /// The servo's events with their tick times, ns, for the status thread to log ([`Event`]:
    /// a change, or a condition's begin or end); a full queue drops and counts.
    pub events: DropQueue<(u64, Event)>,
    /// Session totals (maxima and RMS), for the end-of-run summary.
    pub totals: SessionTotals,
    /// The slave's clock offset, estimated by the network side from each state.
    pub clock_offset: ClockOffset,
    /// Age of the slave state each force was rendered from (from the slave's send time,
    /// through the clock offset), per tick with a usable state; 10 µs buckets to 1 s.
    pub state_age: AtomicHistogram,
}

impl Shared {
    /// Fresh shared state for a loop of `nominal_period_ns`.
    pub fn new(nominal_period_ns: u64) -> Shared {
        Shared {
            state: Mailbox::new(),
            command: Mailbox::new(),
            command_waker: OnceLock::new(),
            peer_ready: AtomicBool::new(false),
            peer_session: AtomicU64::new(0),
            next_target_asks: AtomicU64::new(0),
            next_target_at_ns: AtomicU64::new(0),
            loop_stats: LoopStats::new(nominal_period_ns),
            telemetry: Mailbox::new(),
            events: DropQueue::new(EVENT_QUEUE_LEN),
            totals: SessionTotals::default(),
            clock_offset: ClockOffset::default(),
            state_age: AtomicHistogram::new(10_000, 100_000),
        }
    }
}

/// Totals over a session, written by the status observer on the servo's thread (one
/// writer), read by anyone.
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

/// What one servo tick adds to the [`SessionTotals`] (made by the status observer).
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
    /// Adds one tick (one writer: the status observer, on the servo's thread).
    pub fn record(&self, tick: &TickTotals) {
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
