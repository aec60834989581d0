//! The haptic servo: the controller wired to the mailboxes, as one [`ServoCallback`].
//!
//! Whichever thread runs the servo — our polled loop or a device's own scheduler — each tick
//! reads the newest slave state from its mailbox, steps the pure controller, publishes the
//! command into the outgoing mailbox, stores a telemetry snapshot for the status line, hands
//! the tick's output to its [`TickObserver`] (the recorder, the force-alignment probe), and
//! records period and compute time. Nothing here allocates, locks or logs: events are OR-ed
//! into an atomic word that the status thread drains and logs, and whatever is only analysis
//! is computed by the observer's consumers on other threads.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use teleop_protocol::link::Received;
use teleop_protocol::slave_to_master::State;

use crate::control::{ControlInput, ControlOutput, Controller, Engagement};
use crate::device::{DeviceSample, ForceCommand, ServoCallback};
use crate::shared::{Shared, TickReport, TickTotals};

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
    shared: Arc<Shared>,
    last_now_ns: Option<u64>,
    clock: fn() -> u64,
    observer: O,
}

impl HapticServo {
    /// A servo around `controller`. `clock` measures compute time only (the tick's own time
    /// is the `now_ns` it is called with).
    pub fn new(controller: Controller, shared: Arc<Shared>, clock: fn() -> u64) -> HapticServo {
        HapticServo::with_observer(controller, shared, clock, ())
    }
}

impl<O: TickObserver> HapticServo<O> {
    /// A servo that hands each tick to `observer`.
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
            peer_session: self.shared.peer_session.load(Ordering::Acquire),
            now_ns,
        });
        if let Some(cmd) = out.command {
            self.shared.command.store(cmd);
            if let Some(publisher) = self.shared.command_waker.get() {
                publisher.unpark();
            }
        }
        if out
            .events
            .contains(crate::control::ControlEvent::NextTarget)
        {
            // The gesture's request, for the network side (an atomic: the servo never
            // waits for another writer).
            self.shared
                .next_target_at_ns
                .store(now_ns, Ordering::Release);
            self.shared.next_target_asks.fetch_add(1, Ordering::AcqRel);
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
