//! What happened during one control step, without allocating.
//!
//! The control thread must not allocate or log per tick, so the pure step reports its
//! transitions as a small fixed-capacity list of `Copy` events; the shell forwards them to
//! the network side, which logs them.

use teleop_protocol::{FaultCode, SlaveMode};

/// Why the mode changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Reason {
    /// The arm's motors were enabled.
    ArmEnabled,
    /// The arm's motors were disabled (by the robot or by the shell).
    ArmDisabled,
    /// All engage conditions held (handshake, fresh command, operator present, re-armed).
    OperatorEngaged,
    /// The operator released the operator-present button.
    OperatorReleased,
    /// The clutch is pressed: the master re-indexes.
    Clutch,
    /// A new engage epoch while engaged: offsets re-captured, still engaged.
    NewEpoch,
    /// No valid command within the command timeout.
    Watchdog,
    /// The commands of the press a link-caused hold interrupted came back: engaged again
    /// from where the arm is held.
    LinkResumed,
    /// The master's handshake or liveliness went away.
    LinkLost,
    /// A fault; see the fault code.
    Fault,
    /// An explicit reset cleared the fault.
    Reset,
    /// The command's control mode changed while engaged.
    ModeSwitch,
    /// The shell asked for a stop (shutdown).
    Shutdown,
    /// The arm's state went stale or its link went down (it holds by itself).
    ArmStale,
    /// The master session ended or another master's began.
    SessionChanged,
}

/// Why a command was rejected before it could be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum RejectReason {
    /// A position or angle is NaN or infinite.
    NonFinite,
    /// The pose's position is outside the configured workspace bound.
    OutOfWorkspace,
    /// The orientation quaternion is not of unit length.
    BadQuaternion,
    /// A joint-space angle is outside ±π.
    AngleOutOfRange,
}

/// One event of a control step.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Event {
    /// The mode changed.
    ModeChanged {
        /// Previous mode.
        from: SlaveMode,
        /// New mode.
        to: SlaveMode,
        /// Why.
        reason: Reason,
    },
    /// A command failed validation and was counted as invalid.
    CommandRejected {
        /// Its sequence number.
        seq: u64,
        /// Why.
        reason: RejectReason,
    },
    /// A command arrived but was already older than the command timeout when read.
    CommandStale {
        /// Its sequence number.
        seq: u64,
        /// How old it was, nanoseconds of the slave clock.
        age_ns: u64,
    },
    /// A command arrived in time after the one before it but had waited on the way: its
    /// one-way delay lay more than `max_command_queue` above the link's recent minimum.
    CommandQueued {
        /// Its sequence number.
        seq: u64,
        /// How far its delay lay above the minimum, ns.
        queued_ns: u64,
    },
    /// The watchdog fired: no valid command for `gap_ns` (≥ the command timeout).
    WatchdogTimeout {
        /// Time since the last valid command arrived.
        gap_ns: u64,
    },
    /// Engaging in joint space was refused because a joint is too far from the master's.
    EngageRefused {
        /// Joint index, 0 = s0.
        joint: usize,
        /// `|q_master_mapped − q_slave|`, radians.
        error_rad: f64,
    },
    /// Offsets were (re-)captured at an engage epoch.
    Captured {
        /// The engage epoch.
        epoch: u32,
    },
    /// A fault was raised.
    FaultRaised {
        /// The fault.
        code: FaultCode,
    },
    /// The clearance stage began or stopped holding the arm's steps toward the other arm or
    /// the body (see `super::keep_clear`).
    Clearance {
        /// What it does now.
        status: super::keep_clear::ClearanceStatus,
        /// The gap it saw, m.
        gap_m: f64,
    },
}

/// Capacity of an [`Events`] list; more events in one step are counted as overflow.
pub const MAX_EVENTS: usize = 8;

/// A fixed-capacity list of the events of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Events {
    items: [Option<Event>; MAX_EVENTS],
    len: usize,
    overflow: u32,
}

impl Events {
    /// An empty list.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends an event (counted as overflow when full).
    pub fn push(&mut self, event: Event) {
        if self.len < MAX_EVENTS {
            self.items[self.len] = Some(event);
            self.len += 1;
        } else {
            self.overflow += 1;
        }
    }

    /// The events in order.
    pub fn iter(&self) -> impl Iterator<Item = &Event> {
        self.items[..self.len].iter().flatten()
    }

    /// Number of events kept.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No events.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Events that did not fit.
    pub fn overflow(&self) -> u32 {
        self.overflow
    }

    /// True if any event matches.
    pub fn any(&self, f: impl Fn(&Event) -> bool) -> bool {
        self.iter().any(f)
    }
}
