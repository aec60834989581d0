//! The haptic servo: the controller wired to the mailboxes, as one [`ServoCallback`].
//!
//! Whichever thread runs the servo — our polled loop or a device's own scheduler — each tick
//! reads the newest slave state from its mailbox, steps the pure controller, stores the
//! command into the outgoing mailbox and wakes the publisher, bumps the next-target request
//! when the operator made the gesture (the network side acts on it: control, not analysis),
//! and hands the tick to its [`TickObserver`]s. Everything else a tick feeds is an observer's:
//! the status observer ([`crate::status::StatusObserver`], installed by [`HapticServo::new`]
//! and [`HapticServo::observed`], so in every program and in the lab's harness) keeps the
//! status line's snapshot, the session totals, the state-age histogram and the event queue;
//! the recorder and the force-alignment probe are the others. Nothing here or in an observer
//! allocates, locks, logs or blocks.
//!
//! Why the period and compute time stay here: they are the servo's measurement of itself.
//! The compute time runs from before the mailbox read to after the last observer returned,
//! so it includes the observers; an observer could measure only the part before it, and the
//! period is the servo's own call times.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use crate::control::{ControlEvent, ControlInput, Controller};
use crate::device::{DeviceSample, ForceCommand, ServoCallback};
use crate::shared::Shared;
use crate::status::StatusObserver;
pub use crate::tick::{Tick, TickObserver};

/// The controller as a servo callback, handing each tick to an observer `O` (by default the
/// programs' own, [`StatusObserver`]).
#[derive(Debug)]
pub struct HapticServo<O = StatusObserver> {
    controller: Controller,
    shared: Arc<Shared>,
    last_now_ns: Option<u64>,
    clock: fn() -> u64,
    observer: O,
}

impl HapticServo {
    /// A servo around `controller` with the programs' observer, [`StatusObserver`], on
    /// `shared`. `clock` measures compute time only (the tick's own time is the `now_ns` it
    /// is called with).
    pub fn new(controller: Controller, shared: Arc<Shared>, clock: fn() -> u64) -> HapticServo {
        let status = StatusObserver::new(Arc::clone(&shared));
        HapticServo::with_observer(controller, shared, clock, status)
    }
}

impl<O: TickObserver> HapticServo<(StatusObserver, O)> {
    /// A servo with the programs' observer and then `observer` (the recorder, the probe, the
    /// harness's reader): what the programs and the lab's harness run.
    pub fn observed(
        controller: Controller,
        shared: Arc<Shared>,
        clock: fn() -> u64,
        observer: O,
    ) -> HapticServo<(StatusObserver, O)> {
        let status = StatusObserver::new(Arc::clone(&shared));
        HapticServo::with_observer(controller, shared, clock, (status, observer))
    }
}

impl<O: TickObserver> HapticServo<O> {
    /// A servo that hands each tick to `observer` alone: without a [`StatusObserver`] the
    /// status line, the totals, the state ages and the event log see nothing of it.
    pub fn with_observer(
        controller: Controller,
        shared: Arc<Shared>,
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

    /// The observer, to take what it kept.
    pub fn observer_mut(&mut self) -> &mut O {
        &mut self.observer
    }
}

impl<O: TickObserver> ServoCallback for HapticServo<O> {
    fn servo(&mut self, sample: &DeviceSample, now_ns: u64) -> ForceCommand {
        let t0 = (self.clock)();
        let received = self.shared.state.load_versioned();
        let out = self.controller.step(&ControlInput {
            sample: *sample,
            state: received.map(|(version, r)| (version, r.msg)),
            peer_ready: self.shared.peer_ready.load(Ordering::Acquire),
            peer_session: self.shared.peer_session.load(Ordering::Acquire),
            now_ns,
        });
        if let Some(cmd) = out.command {
            self.shared.command.store(cmd);
            if let Some(publisher) = self.shared.command_waker.get() {
                publisher.unpark();
            }
        }
        if out.events.contains(ControlEvent::NextTarget) {
            // The gesture's request, for the network side (an atomic: the servo never
            // waits for another writer). Control, not analysis: the pairing acts on it.
            self.shared
                .next_target_at_ns
                .store(now_ns, Ordering::Release);
            self.shared.next_target_asks.fetch_add(1, Ordering::AcqRel);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControlConfig;
    use crate::device::DeviceButtons;
    use crate::events::{Change, Condition, Event};

    fn sample(calibrated: bool, clutch: bool) -> DeviceSample {
        DeviceSample {
            joints_rad: [0.0, 0.3, 0.6],
            gimbal_rad: [0.0; 3],
            buttons: DeviceButtons {
                button1: false,
                button2: clutch,
            },
            calibrated,
        }
    }

    fn servo() -> (Arc<Shared>, HapticServo) {
        let shared = Arc::new(Shared::new(1_000_000));
        let controller = Controller::new(ControlConfig::default(), None).unwrap();
        (
            Arc::clone(&shared),
            HapticServo::new(controller, shared, || 0),
        )
    }

    #[test]
    fn an_uncalibrated_device_for_n_ticks_is_one_begin_and_one_end_of_n_ticks() {
        let (shared, mut servo) = servo();
        let n = 250u64;
        for tick in 0..n + 10 {
            servo.servo(&sample(tick >= n, false), 1_000_000 * (tick + 1));
        }
        let events: Vec<_> = std::iter::from_fn(|| shared.events.pop()).collect();
        assert_eq!(
            events,
            vec![
                (1_000_000, Event::Began(Condition::NotCalibrated)),
                (
                    1_000_000 * (n + 1),
                    Event::Ended {
                        condition: Condition::NotCalibrated,
                        duration_ns: 1_000_000 * n,
                        ticks: n,
                        peak: None,
                    }
                ),
            ]
        );
    }

    #[test]
    fn the_next_target_gesture_reaches_the_network_side_and_the_log() {
        let (shared, mut servo) = servo();
        let hold_ticks = (crate::pairing::CYCLE_HOLD_S * 1e3) as u64 + 5;
        for tick in 0..hold_ticks {
            servo.servo(&sample(true, true), 1_000_000 * (tick + 1));
        }
        assert_eq!(shared.next_target_asks.load(Ordering::Acquire), 1);
        let at_ns = shared.next_target_at_ns.load(Ordering::Acquire);
        assert!(at_ns > 0);
        let events: Vec<_> = std::iter::from_fn(|| shared.events.pop()).collect();
        assert_eq!(events, vec![(at_ns, Event::Changed(Change::NextTarget))]);
    }
}
