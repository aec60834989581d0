//! The master's events as the log reads them: one event per change, with its tick time, and
//! for a condition one begin and one end.
//!
//! Why a layer above the controller's bits: the pure controller reports what held in each
//! tick as a bit set ([`ControlEvents`]: the tick must not allocate), and many of its events
//! are conditions raised on every tick while they last (a clamped force, an uncalibrated
//! device, a press that must be repeated). A bit per tick says neither when a condition
//! began nor how long it lasted, and OR-ed into one word for the status thread it loses the
//! times and the counts too. [`EventTracker`] turns each tick's bits into [`Event`]s: a
//! change with no duration ([`Change`]) as it comes, and a [`Condition`] as
//! [`Event::Began`] at the first tick it holds and [`Event::Ended`] at the first tick it no
//! longer does, with how long it held, on how many ticks, and its peak where one says
//! something (the largest force before the clamp, the oldest state while stale).
//!
//! The tracker is pure (time is passed in, the events go to a callback) and allocates
//! nothing. In the program it runs on the servo's thread inside the status observer
//! ([`crate::status::StatusObserver`]), which pushes each event with its tick time into the
//! drop-counting queue of the shared block ([`crate::shared::Shared::events`]): the slave's
//! shape, `(t_ns, event)` through a [`teleop_protocol::queue::DropQueue`]. The status thread
//! drains, logs and counts what the queue dropped ([`crate::status`]).

use crate::control::{ControlEvent, ControlEvents, Telemetry};

/// A change that has no duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Change {
    /// The operator engaged (new engage epoch).
    Engaged,
    /// The operator released the deadman, or engagement was lost.
    Disengaged,
    /// Clutch pressed: the slave holds, the force fades.
    ClutchPressed,
    /// Clutch released: the offset was re-captured (new engage epoch).
    ClutchReleased,
    /// The slave left Engaged while the master was engaged.
    SlaveNotEngaged,
    /// The deadman was pressed while the link to the slave was not ready (one per press).
    PeerNotReady,
    /// The operator asked for the next target (the clutch held alone while disengaged).
    NextTarget,
    /// The slave's states became fresh without having been stale: the first state.
    StateFresh,
}

/// The controller's events that are changes, and what each is.
const CHANGES: [(ControlEvent, Change); 7] = [
    (ControlEvent::Engaged, Change::Engaged),
    (ControlEvent::Disengaged, Change::Disengaged),
    (ControlEvent::ClutchPressed, Change::ClutchPressed),
    (ControlEvent::ClutchReleased, Change::ClutchReleased),
    (ControlEvent::SlaveNotEngaged, Change::SlaveNotEngaged),
    (ControlEvent::PeerNotReady, Change::PeerNotReady),
    (ControlEvent::NextTarget, Change::NextTarget),
];

/// Something that holds over a stretch of ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Condition {
    /// The slave state is older than the timeout (from `StateStale` to `StateFresh`).
    StateStale,
    /// The slave reports a fault while the master is engaged (raised every such tick).
    SlaveFault,
    /// The force is clamped to the device's maximum (every such tick).
    ForceClamped,
    /// The damping passivity needs exceeds its maximum; the stiffness is lowered (every such
    /// tick while engaged).
    DampingSaturated,
    /// The device sample has non-finite angles: no command, zero force (every such tick).
    InvalidSample,
    /// The device is not calibrated: no engagement (every such tick).
    NotCalibrated,
    /// The target the slave answered is no longer in the history (every such tick).
    HistoryMiss,
    /// The deadman is held since before the master could engage: release and press again
    /// (every such tick).
    PressAgain,
    /// The echoed variant is suspended for the round trip (from `EchoedSuspended` to
    /// `EchoedResumed`).
    EchoedSuspended,
    /// The slave's clearance guard holds the arm (from `ClearanceHolding` to `ClearanceFree`).
    ClearanceHolding,
}

/// How the controller says a condition holds.
#[derive(Debug, Clone, Copy)]
enum Raised {
    /// Its bit is set on every tick it holds.
    EveryTick(ControlEvent),
    /// One bit when it begins, another when it ends.
    Between(ControlEvent, ControlEvent),
}

/// Every condition, in the order a tick's begins and ends are reported.
pub const CONDITIONS: [Condition; 10] = [
    Condition::StateStale,
    Condition::SlaveFault,
    Condition::ForceClamped,
    Condition::DampingSaturated,
    Condition::InvalidSample,
    Condition::NotCalibrated,
    Condition::HistoryMiss,
    Condition::PressAgain,
    Condition::EchoedSuspended,
    Condition::ClearanceHolding,
];

impl Condition {
    fn raised(self) -> Raised {
        use ControlEvent as E;
        match self {
            Condition::StateStale => Raised::Between(E::StateStale, E::StateFresh),
            Condition::SlaveFault => Raised::EveryTick(E::SlaveFault),
            Condition::ForceClamped => Raised::EveryTick(E::ForceClamped),
            Condition::DampingSaturated => Raised::EveryTick(E::DampingSaturated),
            Condition::InvalidSample => Raised::EveryTick(E::InvalidSample),
            Condition::NotCalibrated => Raised::EveryTick(E::NotCalibrated),
            Condition::HistoryMiss => Raised::EveryTick(E::HistoryMiss),
            Condition::PressAgain => Raised::EveryTick(E::PressAgain),
            Condition::EchoedSuspended => Raised::Between(E::EchoedSuspended, E::EchoedResumed),
            Condition::ClearanceHolding => Raised::Between(E::ClearanceHolding, E::ClearanceFree),
        }
    }

    /// The change an end bit is when the condition did not hold (the first state is
    /// `StateFresh` without a `StateStale` before it).
    fn unpaired_end(self) -> Option<Change> {
        match self {
            Condition::StateStale => Some(Change::StateFresh),
            _ => None,
        }
    }

    /// The condition's peak in this tick's measures, where one says something.
    fn peak_of(self, m: &Measures) -> Option<Peak> {
        match self {
            Condition::ForceClamped => Some(Peak::ForceN(m.unclamped_force_n)),
            Condition::DampingSaturated | Condition::EchoedSuspended => {
                Some(Peak::RoundTripS(m.rtt_estimate_s))
            }
            Condition::StateStale => Some(Peak::StateAgeS(m.state_age_s)),
            _ => None,
        }
    }
}

/// The largest value of a measure while a condition held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Peak {
    /// The force before the clamp, N.
    ForceN(f64),
    /// The round-trip estimate, s.
    RoundTripS(f64),
    /// The age of the slave state, s.
    StateAgeS(f64),
}

impl Peak {
    fn value(self) -> f64 {
        match self {
            Peak::ForceN(v) | Peak::RoundTripS(v) | Peak::StateAgeS(v) => v,
        }
    }

    /// The larger of two of the same kind (a non-finite value never wins).
    fn max(self, other: Peak) -> Peak {
        if other.value() > self.value() && other.value().is_finite() {
            other
        } else {
            self
        }
    }
}

/// One event, as the status thread logs it (its tick time travels beside it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// A change with no duration.
    Changed(Change),
    /// A condition holds from this tick on.
    Began(Condition),
    /// A condition held until the tick before this one.
    Ended {
        /// Which.
        condition: Condition,
        /// From the tick it began to this one, ns.
        duration_ns: u64,
        /// Ticks it held on.
        ticks: u64,
        /// Its peak over those ticks, where it has one.
        peak: Option<Peak>,
    },
}

/// The measures of one tick a condition's peak is taken from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measures {
    /// The force before the clamp, N: `|(spring + damping) · gain|`, as the renderer
    /// computes it before clamping.
    pub unclamped_force_n: f64,
    /// The round-trip estimate, s.
    pub rtt_estimate_s: f64,
    /// The age of the slave state, s.
    pub state_age_s: f64,
}

impl Measures {
    /// The measures in a tick's telemetry.
    pub fn of(t: &Telemetry) -> Measures {
        Measures {
            unclamped_force_n: ((t.spring_force_n + t.damping_force_n) * t.gain).norm(),
            rtt_estimate_s: t.rtt_estimate_s,
            state_age_s: t.state_age_s,
        }
    }
}

/// A condition that holds: since when, on how many ticks, and its peak.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stretch {
    began_ns: u64,
    ticks: u64,
    peak: Option<Peak>,
}

/// Turns each tick's bits into events (see the module docs). One per servo.
#[derive(Debug, Clone, Default)]
pub struct EventTracker {
    open: [Option<Stretch>; CONDITIONS.len()],
}

impl EventTracker {
    /// A tracker with no condition holding.
    pub fn new() -> EventTracker {
        EventTracker::default()
    }

    /// Whether `condition` holds (after the last tick tracked).
    pub fn holds(&self, condition: Condition) -> bool {
        self.open[condition as usize].is_some()
    }

    /// Takes one tick: calls `emit` with the tick time and each event, the conditions that
    /// ended first, then the changes, then the conditions that began.
    pub fn track(
        &mut self,
        now_ns: u64,
        events: ControlEvents,
        measures: &Measures,
        mut emit: impl FnMut(u64, Event),
    ) {
        let mut began = [false; CONDITIONS.len()];
        let mut unpaired = [None; CONDITIONS.len()];
        for (i, c) in CONDITIONS.into_iter().enumerate() {
            let was = self.open[i].is_some();
            let holds = match c.raised() {
                Raised::EveryTick(e) => events.contains(e),
                Raised::Between(begin, end) => {
                    if events.contains(end) && !was {
                        unpaired[i] = c.unpaired_end();
                    }
                    !events.contains(end) && (was || events.contains(begin))
                }
            };
            match (was, holds) {
                (true, false) => {
                    if let Some(s) = self.open[i].take() {
                        emit(
                            now_ns,
                            Event::Ended {
                                condition: c,
                                duration_ns: now_ns.saturating_sub(s.began_ns),
                                ticks: s.ticks,
                                peak: s.peak,
                            },
                        );
                    }
                }
                (false, true) => began[i] = true,
                _ => {}
            }
            if holds {
                let peak = c.peak_of(measures);
                let s = self.open[i].get_or_insert(Stretch {
                    began_ns: now_ns,
                    ticks: 0,
                    peak,
                });
                s.ticks += 1;
                if let (Some(a), Some(b)) = (s.peak, peak) {
                    s.peak = Some(a.max(b));
                }
            }
        }
        for change in unpaired.into_iter().flatten() {
            emit(now_ns, Event::Changed(change));
        }
        for (e, change) in CHANGES {
            if events.contains(e) {
                emit(now_ns, Event::Changed(change));
            }
        }
        for (i, c) in CONDITIONS.into_iter().enumerate() {
            if began[i] {
                emit(now_ns, Event::Began(c));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn measures(force_n: f64) -> Measures {
        Measures {
            unclamped_force_n: force_n,
            rtt_estimate_s: 0.0,
            state_age_s: 0.0,
        }
    }

    fn with(events: &[ControlEvent]) -> ControlEvents {
        let mut e = ControlEvents::NONE;
        for x in events {
            e.insert(*x);
        }
        e
    }

    /// Runs `ticks` (one a millisecond from 1 ms) and returns what was emitted.
    fn run(ticks: &[(ControlEvents, f64)]) -> Vec<(u64, Event)> {
        let mut tracker = EventTracker::new();
        let mut out = Vec::new();
        for (i, (e, f)) in ticks.iter().enumerate() {
            tracker.track((i as u64 + 1) * MS, *e, &measures(*f), |t, e| {
                out.push((t, e))
            });
        }
        out
    }

    #[test]
    fn a_condition_held_for_n_ticks_is_one_begin_and_one_end_of_n_ticks() {
        let n = 37u64;
        let clamped = with(&[ControlEvent::ForceClamped]);
        let mut ticks = vec![(ControlEvents::NONE, 0.0); 5];
        // The force before the clamp rises to 9 N in the middle of the stretch.
        ticks.extend((0..n).map(|i| (clamped, 4.0 + 5.0 * (i == n / 2) as u8 as f64)));
        ticks.extend([(ControlEvents::NONE, 0.0); 5]);
        let events = run(&ticks);
        assert_eq!(
            events,
            vec![
                (6 * MS, Event::Began(Condition::ForceClamped)),
                (
                    (6 + n) * MS,
                    Event::Ended {
                        condition: Condition::ForceClamped,
                        duration_ns: n * MS,
                        ticks: n,
                        peak: Some(Peak::ForceN(9.0)),
                    }
                ),
            ]
        );
    }

    #[test]
    fn a_condition_raised_by_two_edges_holds_between_them() {
        let stale = with(&[ControlEvent::StateStale]);
        let fresh = with(&[ControlEvent::StateFresh, ControlEvent::Engaged]);
        let none = ControlEvents::NONE;
        let first = with(&[ControlEvent::StateFresh]);
        let events = run(&[
            (first, 0.0),
            (stale, 0.0),
            (none, 0.0),
            (none, 0.0),
            (fresh, 0.0),
        ]);
        assert_eq!(events.len(), 4, "{events:?}");
        assert_eq!(
            events[0],
            (MS, Event::Changed(Change::StateFresh)),
            "the first"
        );
        assert_eq!(events[1], (2 * MS, Event::Began(Condition::StateStale)));
        let Event::Ended {
            condition,
            duration_ns,
            ticks,
            ..
        } = events[2].1
        else {
            panic!("{events:?}")
        };
        assert_eq!(
            (condition, duration_ns, ticks),
            (Condition::StateStale, 3 * MS, 3)
        );
        assert_eq!(
            events[3],
            (5 * MS, Event::Changed(Change::Engaged)),
            "end, then change"
        );
    }

    #[test]
    fn conditions_are_listed_in_their_declaration_order() {
        // The tracker and the log index their per-condition arrays by `condition as usize`.
        for (i, c) in CONDITIONS.into_iter().enumerate() {
            assert_eq!(c as usize, i, "{c:?}");
        }
    }

    #[test]
    fn changes_are_one_event_each_and_state_arrivals_none() {
        let e = with(&[ControlEvent::Disengaged, ControlEvent::StateReceived]);
        let events = run(&[(e, 0.0), (with(&[ControlEvent::StateReceived]), 0.0)]);
        assert_eq!(events, vec![(MS, Event::Changed(Change::Disengaged))]);
    }
}
