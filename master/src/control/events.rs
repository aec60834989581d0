//! What happened during a tick, as a bit set: the tick must not allocate. Some bits are
//! changes (engaged), some the two edges of a condition (stale, fresh) and some a condition
//! raised on every tick it holds (a clamped force); the shell turns each tick's bits into
//! one event per change, a condition's as its begin and its end (`crate::events`).

/// One thing that happened in a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
#[non_exhaustive]
pub enum ControlEvent {
    /// The operator engaged (new engage epoch).
    Engaged = 0,
    /// The operator released the deadman, or engagement was lost.
    Disengaged = 1,
    /// Clutch pressed: the slave holds, the force fades.
    ClutchPressed = 2,
    /// Clutch released: the offset was re-captured (new engage epoch).
    ClutchReleased = 3,
    /// A new slave state arrived.
    StateReceived = 4,
    /// The slave state became older than the timeout.
    StateStale = 5,
    /// The slave state is fresh again.
    StateFresh = 6,
    /// The slave reports a mode other than Engaged while the master is engaged.
    SlaveNotEngaged = 7,
    /// The slave reports a fault.
    SlaveFault = 8,
    /// The force was clamped to the device's maximum.
    ForceClamped = 9,
    /// The damping needed for passivity exceeded its maximum; the stiffness was lowered.
    DampingSaturated = 10,
    /// The device sample had non-finite angles: no command, zero force.
    InvalidSample = 11,
    /// The device is not calibrated: no engagement.
    NotCalibrated = 12,
    /// The target the slave answered is no longer in the history ("current" rendering fell
    /// back to "echoed" for this tick).
    HistoryMiss = 13,
    /// Engagement refused: the link to the slave is not ready (no handshake).
    PeerNotReady = 14,
    /// Engagement refused: the deadman was held before the master was ready; release it
    /// and press again.
    PressAgain = 15,
    /// The round trip exceeds `force.echoed_max_rtt_s`: the echoed variant is suspended and
    /// the force is rendered with the current one.
    EchoedSuspended = 16,
    /// The round trip is back below the limit: the echoed variant renders again.
    EchoedResumed = 17,
    /// The clutch was held alone for [`crate::pairing::CYCLE_HOLD_S`] while disengaged: the
    /// operator asks for the next target ([`crate::pairing`]).
    NextTarget = 18,
    /// The slave's clearance guard began refusing the arm's steps toward the other arm or
    /// the body (or toward an other arm it cannot see): the arm no longer follows the hand
    /// that way, and the stylus is pushed the way that opens the gap.
    ClearanceHolding = 19,
    /// The guard lets the arm follow again.
    ClearanceFree = 20,
}

const ALL: [ControlEvent; 21] = [
    ControlEvent::Engaged,
    ControlEvent::Disengaged,
    ControlEvent::ClutchPressed,
    ControlEvent::ClutchReleased,
    ControlEvent::StateReceived,
    ControlEvent::StateStale,
    ControlEvent::StateFresh,
    ControlEvent::SlaveNotEngaged,
    ControlEvent::SlaveFault,
    ControlEvent::ForceClamped,
    ControlEvent::DampingSaturated,
    ControlEvent::InvalidSample,
    ControlEvent::NotCalibrated,
    ControlEvent::HistoryMiss,
    ControlEvent::PeerNotReady,
    ControlEvent::PressAgain,
    ControlEvent::EchoedSuspended,
    ControlEvent::EchoedResumed,
    ControlEvent::NextTarget,
    ControlEvent::ClearanceHolding,
    ControlEvent::ClearanceFree,
];

/// The events of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControlEvents(u32);

impl ControlEvents {
    /// No events.
    pub const NONE: ControlEvents = ControlEvents(0);

    /// Adds `event`.
    pub fn insert(&mut self, event: ControlEvent) {
        self.0 |= 1 << event as u32;
    }

    /// Whether `event` happened.
    pub fn contains(&self, event: ControlEvent) -> bool {
        self.0 & (1 << event as u32) != 0
    }

    /// True when nothing happened.
    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }

    /// The raw bits (for atomics and recordings).
    pub fn bits(&self) -> u32 {
        self.0
    }

    /// Events from raw bits (unknown bits ignored).
    pub fn from_bits(bits: u32) -> ControlEvents {
        ControlEvents(bits & ((1 << ALL.len()) - 1))
    }

    /// The events, in declaration order.
    pub fn iter(&self) -> impl Iterator<Item = ControlEvent> + '_ {
        ALL.into_iter().filter(|e| self.contains(*e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_operations() {
        let mut e = ControlEvents::NONE;
        assert!(e.is_empty());
        e.insert(ControlEvent::Engaged);
        e.insert(ControlEvent::PressAgain);
        assert!(e.contains(ControlEvent::Engaged) && !e.contains(ControlEvent::Disengaged));
        let v: Vec<_> = e.iter().collect();
        assert_eq!(v, vec![ControlEvent::Engaged, ControlEvent::PressAgain]);
        assert_eq!(ControlEvents::from_bits(e.bits() | 1 << 31), e);
    }
}
