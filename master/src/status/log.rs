//! The event log's lines: each [`Event`] the servo queued, as one line at its level.
//!
//! Why the lines are made apart from the writing: what the log says is tested as text
//! ([`EventLog::drain`] returns the lines; the status thread writes them through `tracing`).
//! A condition's begin has the level its bit-per-tick line had (a warning stays a warning);
//! its end says how long it lasted, on how many ticks and its peak, at `info` for a warning
//! or an error (an ended warning is news, not a fault) and at `debug` for a `debug` begin.
//! A condition that flaps (a noisy device, a force at the clamp's edge) would write a line
//! per tick: past [`LINES_PER_CONDITION`] lines of one condition in one drain, the rest are
//! counted into one line. What the queue dropped is counted and said once per drain.

use teleop_protocol::queue::DropQueue;
use tracing::Level;

use crate::events::{Change, Condition, Event, Peak, CONDITIONS};

/// The most lines one condition writes per drain (begins and ends); the rest are counted.
pub const LINES_PER_CONDITION: usize = 4;

/// One line of the log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    /// Its level.
    pub level: Level,
    /// Its text.
    pub text: String,
}

impl LogLine {
    fn new(level: Level, text: impl Into<String>) -> LogLine {
        LogLine {
            level,
            text: text.into(),
        }
    }

    /// Writes the line through `tracing`.
    pub fn emit(&self) {
        let t = &self.text;
        match self.level {
            Level::ERROR => tracing::error!("{t}"),
            Level::WARN => tracing::warn!("{t}"),
            Level::INFO => tracing::info!("{t}"),
            Level::DEBUG => tracing::debug!("{t}"),
            _ => tracing::trace!("{t}"),
        }
    }
}

/// Lines of one condition counted instead of written in a drain.
#[derive(Debug, Clone, Copy, Default)]
struct Counted {
    lines: u64,
    ticks: u64,
    longest_ns: u64,
    holding: bool,
}

/// The status thread's side of the event queue.
#[derive(Debug, Default)]
pub struct EventLog {
    stopping: bool,
    dropped_logged: u64,
}

impl EventLog {
    /// The program is stopping: what the slave does next follows from that and is `info`.
    pub fn stopping(&mut self) {
        self.stopping = true;
    }

    /// Takes every queued event and returns its lines, then a line for what the queue
    /// dropped since the last drain.
    pub fn drain(&mut self, queue: &DropQueue<(u64, Event)>) -> Vec<LogLine> {
        let mut lines = Vec::new();
        let mut written = [0usize; CONDITIONS.len()];
        let mut counted = [Counted::default(); CONDITIONS.len()];
        while let Some((_, e)) = queue.pop() {
            let condition = match e {
                Event::Changed(_) => None,
                Event::Began(c) | Event::Ended { condition: c, .. } => Some(c as usize),
            };
            match condition {
                Some(i) if written[i] >= LINES_PER_CONDITION => {
                    let c = &mut counted[i];
                    c.lines += 1;
                    c.holding = matches!(e, Event::Began(_));
                    if let Event::Ended {
                        ticks, duration_ns, ..
                    } = e
                    {
                        c.ticks += ticks;
                        c.longest_ns = c.longest_ns.max(duration_ns);
                    }
                }
                _ => {
                    if let Some(i) = condition {
                        written[i] += 1;
                    }
                    lines.push(line(&e, self.stopping));
                }
            }
        }
        for (c, n) in CONDITIONS.into_iter().zip(counted) {
            if n.lines > 0 {
                lines.push(LogLine::new(
                    begin_level(c, self.stopping),
                    format!(
                        "{}: {} more begins and ends not logged one by one ({} ticks, the longest {}){}",
                        name(c),
                        n.lines,
                        n.ticks,
                        duration(n.longest_ns),
                        if n.holding { ", holding now" } else { "" },
                    ),
                ));
            }
        }
        let dropped = queue.dropped();
        if dropped > self.dropped_logged {
            lines.push(LogLine::new(
                Level::WARN,
                format!(
                    "{} master events not logged (the event queue was full), {dropped} in all",
                    dropped - self.dropped_logged
                ),
            ));
            self.dropped_logged = dropped;
        }
        lines
    }
}

/// `12.3 ms` or `4.56 s`.
fn duration(ns: u64) -> String {
    if ns < 1_000_000_000 {
        format!("{:.1} ms", ns as f64 * 1e-6)
    } else {
        format!("{:.2} s", ns as f64 * 1e-9)
    }
}

/// A condition's short name, for the counted lines.
fn name(c: Condition) -> &'static str {
    match c {
        Condition::StateStale => "slave state stale",
        Condition::SlaveFault => "slave fault",
        Condition::ForceClamped => "force clamped",
        Condition::DampingSaturated => "damping at its maximum",
        Condition::InvalidSample => "device sample not finite",
        Condition::NotCalibrated => "device not calibrated",
        Condition::HistoryMiss => "echoed target not in history",
        Condition::PressAgain => "press again",
        Condition::EchoedSuspended => "echoed variant suspended",
        Condition::ClearanceHolding => "clearance guard holding",
    }
}

fn begin_level(c: Condition, stopping: bool) -> Level {
    match c {
        Condition::StateStale if stopping => Level::INFO,
        Condition::SlaveFault | Condition::InvalidSample => Level::ERROR,
        Condition::StateStale
        | Condition::DampingSaturated
        | Condition::NotCalibrated
        | Condition::EchoedSuspended
        | Condition::ClearanceHolding => Level::WARN,
        Condition::PressAgain => Level::INFO,
        Condition::ForceClamped | Condition::HistoryMiss => Level::DEBUG,
    }
}

fn began(c: Condition, stopping: bool) -> String {
    let text = match c {
        Condition::StateStale if stopping => "slave state stale: force fading, as the master stops",
        Condition::StateStale => "slave state stale: force fading",
        Condition::SlaveFault => "slave reports a fault",
        Condition::ForceClamped => "force clamped to the device maximum",
        Condition::DampingSaturated => {
            "damping at its maximum: stiffness lowered for the measured delay"
        }
        Condition::InvalidSample => "device sample not finite: no command",
        Condition::NotCalibrated => "device not calibrated: put the stylus in the inkwell",
        Condition::HistoryMiss => "echoed target not in history",
        Condition::PressAgain => "release and press the deadman again to engage",
        Condition::EchoedSuspended => {
            "round trip above force.echoed_max_rtt_ms: the echoed variant is suspended, the force renders with the current one"
        }
        Condition::ClearanceHolding => {
            "the slave holds the arm off the robot's other arm or its body (or an other arm it cannot see): push the way the stylus is pushed to free it"
        }
    };
    text.to_string()
}

fn ended(c: Condition, duration_ns: u64, ticks: u64, peak: Option<Peak>) -> String {
    let d = duration(duration_ns);
    let peak = match peak {
        Some(Peak::ForceN(f)) => format!(", {f:.2} N at most before the clamp"),
        Some(Peak::RoundTripS(s)) => format!(", round trip up to {:.1} ms", s * 1e3),
        Some(Peak::StateAgeS(s)) => {
            format!(", the state {} old at most", duration((s * 1e9) as u64))
        }
        None => String::new(),
    };
    let what = match c {
        Condition::StateStale => format!("slave state fresh again after {d} stale"),
        Condition::SlaveFault => {
            format!("the slave's fault no longer seen while engaged, after {d}")
        }
        Condition::ForceClamped => {
            format!("force within the device maximum again after {d} clamped")
        }
        Condition::DampingSaturated => format!("damping below its maximum again after {d}"),
        Condition::InvalidSample => format!("device samples finite again after {d}"),
        Condition::NotCalibrated => format!("device calibrated after {d} uncalibrated"),
        Condition::HistoryMiss => format!("echoed targets in the history again after {d}"),
        Condition::PressAgain => format!("no longer waiting for a fresh press, after {d}"),
        Condition::EchoedSuspended => format!(
            "round trip back below the limit: the echoed variant renders again, after {d} suspended"
        ),
        Condition::ClearanceHolding => {
            format!("the slave's clearance guard lets the arm follow again, after {d} holding")
        }
    };
    format!("{what} ({ticks} ticks{peak})")
}

fn changed(c: Change, stopping: bool) -> LogLine {
    match c {
        Change::Engaged => LogLine::new(Level::INFO, "engaged"),
        Change::Disengaged => LogLine::new(Level::INFO, "disengaged"),
        Change::ClutchPressed => LogLine::new(Level::INFO, "clutch pressed: slave holds"),
        Change::ClutchReleased => LogLine::new(Level::INFO, "clutch released: re-indexed"),
        Change::SlaveNotEngaged if stopping => LogLine::new(
            Level::INFO,
            "slave left Engaged: force fading, as the master stops",
        ),
        Change::SlaveNotEngaged => LogLine::new(Level::WARN, "slave left Engaged: force fading"),
        Change::PeerNotReady => LogLine::new(
            Level::WARN,
            "deadman pressed but the slave is not connected",
        ),
        Change::StateFresh => LogLine::new(Level::INFO, "slave state fresh"),
        Change::NextTarget => LogLine::new(
            Level::INFO,
            format!(
                "clutch held {} s while disengaged: switching to the next target",
                crate::pairing::CYCLE_HOLD_S
            ),
        ),
    }
}

/// The line of one event.
fn line(e: &Event, stopping: bool) -> LogLine {
    match *e {
        Event::Changed(c) => changed(c, stopping),
        Event::Began(c) => LogLine::new(begin_level(c, stopping), began(c, stopping)),
        Event::Ended {
            condition,
            duration_ns,
            ticks,
            peak,
        } => {
            let level = match begin_level(condition, false) {
                Level::DEBUG => Level::DEBUG,
                _ => Level::INFO,
            };
            LogLine::new(level, ended(condition, duration_ns, ticks, peak))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{ControlConfig, Controller};
    use crate::device::{DeviceButtons, DeviceSample, ServoCallback};
    use crate::servo::HapticServo;
    use crate::shared::{Shared, EVENT_QUEUE_LEN};
    use std::sync::Arc;

    fn ended(ticks: u64) -> Event {
        Event::Ended {
            condition: Condition::NotCalibrated,
            duration_ns: ticks * 1_000_000,
            ticks,
            peak: None,
        }
    }

    #[test]
    fn a_full_queue_counts_what_it_dropped_and_the_drain_says_so_once() {
        let q = DropQueue::new(4);
        for i in 0..10 {
            q.push((i, Event::Changed(Change::Engaged)));
        }
        assert_eq!(q.dropped(), 6);
        let mut log = EventLog::default();
        let lines = log.drain(&q);
        assert_eq!(lines.len(), 5, "{lines:?}");
        assert_eq!(lines[0], LogLine::new(Level::INFO, "engaged"));
        assert_eq!(
            lines[4],
            LogLine::new(
                Level::WARN,
                "6 master events not logged (the event queue was full), 6 in all"
            )
        );
        assert!(log.drain(&q).is_empty(), "said once");
        for i in 0..6 {
            q.push((i, Event::Changed(Change::Disengaged)));
        }
        let lines = log.drain(&q);
        assert_eq!(
            lines.last().unwrap().text,
            "2 master events not logged (the event queue was full), 8 in all"
        );
    }

    #[test]
    fn a_condition_ends_with_its_duration_ticks_and_peak() {
        let l = line(&ended(2500), false);
        assert_eq!(l.level, Level::INFO, "a warning that ended is news");
        assert_eq!(
            l.text,
            "device calibrated after 2.50 s uncalibrated (2500 ticks)"
        );
        let l = line(
            &Event::Ended {
                condition: Condition::ForceClamped,
                duration_ns: 12_300_000,
                ticks: 12,
                peak: Some(Peak::ForceN(4.256)),
            },
            false,
        );
        assert_eq!(l.level, Level::DEBUG);
        assert_eq!(
            l.text,
            "force within the device maximum again after 12.3 ms clamped (12 ticks, 4.26 N at most before the clamp)"
        );
        let stale = Event::Began(Condition::StateStale);
        assert_eq!(line(&stale, false).level, Level::WARN);
        assert_eq!(
            line(&stale, true),
            LogLine::new(
                Level::INFO,
                "slave state stale: force fading, as the master stops"
            )
        );
    }

    /// The servo with its status observer, the device's calibration flapping on every tick
    /// and nobody draining: one event a tick, the queue full after `EVENT_QUEUE_LEN`.
    #[test]
    fn a_flapping_condition_fills_the_queue_which_counts_and_the_log_stays_short() {
        let shared = Arc::new(Shared::new(1_000_000));
        let controller = Controller::new(ControlConfig::default(), None).unwrap();
        let mut servo = HapticServo::new(controller, Arc::clone(&shared), || 0);
        let ticks = 1500u64;
        for tick in 0..ticks {
            let sample = DeviceSample {
                joints_rad: [0.0, 0.3, 0.6],
                gimbal_rad: [0.0; 3],
                buttons: DeviceButtons::default(),
                calibrated: tick % 2 == 1,
            };
            servo.servo(&sample, 1_000_000 * (tick + 1));
        }
        assert_eq!(shared.events.len(), EVENT_QUEUE_LEN);
        assert_eq!(shared.events.dropped(), ticks - EVENT_QUEUE_LEN as u64);
        let lines = EventLog::default().drain(&shared.events);
        // Four of the condition's lines, one line counting the rest, one for the drops.
        assert_eq!(lines.len(), LINES_PER_CONDITION + 2, "{lines:#?}");
        assert_eq!(
            lines[0],
            LogLine::new(
                Level::WARN,
                "device not calibrated: put the stylus in the inkwell"
            )
        );
        assert_eq!(
            lines[1].text,
            "device calibrated after 1.0 ms uncalibrated (1 ticks)"
        );
        assert_eq!(
            lines[LINES_PER_CONDITION].text,
            format!(
                "device not calibrated: {} more begins and ends not logged one by one (510 ticks, the longest 1.0 ms)",
                EVENT_QUEUE_LEN - LINES_PER_CONDITION
            )
        );
        assert_eq!(
            lines[LINES_PER_CONDITION + 1].text,
            "476 master events not logged (the event queue was full), 476 in all"
        );
    }
}
