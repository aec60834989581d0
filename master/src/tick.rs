//! What one servo tick hands its observers: the [`Tick`] and the [`TickObserver`] trait.
//!
//! Why a room of its own, below the servo: the observers (the status observer, the recorder,
//! the force-alignment probe) implement the trait and the servo installs the status observer,
//! so with the trait in the servo's file the status observer and the servo would import each
//! other. Here both import it, and the servo stands above its observers.

use teleop_protocol::link::Received;
use teleop_protocol::slave_to_master::State;

use crate::control::ControlOutput;
use crate::device::DeviceSample;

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
