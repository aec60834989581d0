//! The live view: a session served to Foxglove over its WebSocket protocol, and the same
//! pictures written into recordings.
//!
//! A passive zenoh peer ([`tap`]) overhears the commands and states, as the demo's observer
//! does; its callbacks only push into bounded queues. A publisher thread ([`ViewThread`])
//! drains them at its own rate into a pure model of the session ([`model`]: frames from the
//! joint angles and the kinematics crate, the commanded pose, the force, round trip and ages,
//! mode and faults) and turns the newest state into messages of Foxglove's well-known schemas
//! ([`publish`]; the 3-D drawing is [`teleop_record::foxglove`]'s, the one the programs'
//! own recordings write) for its sinks: the Foxglove server ([`server`]) and a recording
//! ([`RecordingSink`]). Nothing in it reaches back into the
//! session: a view that falls behind drops frames (in its queues and in the server's
//! per-client queue) and never delays a command or a state.

pub mod model;
pub mod publish;
pub mod replay;
pub mod server;
pub mod tap;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use teleop_record::{JsonChannelWriter, RecordError, RecorderBuilder};

pub use model::{ViewModel, ViewSettings};
pub use publish::{Publisher, Topic, ViewSink};
pub use server::{FoxgloveServer, FoxgloveSink};
pub use tap::{SessionTap, TapQueues};

/// Unix time minus the monotonic clock now, ns: the stamp offset of a live view.
pub fn unix_offset_ns() -> i64 {
    let unix_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    unix_ns - teleop_protocol::time::monotonic_ns() as i64
}

/// Writes the view's channels into a recording (JSON, the same bytes the server sends).
#[derive(Debug, Clone)]
pub struct RecordingSink {
    channels: Vec<(Topic, JsonChannelWriter)>,
}

impl RecordingSink {
    /// Declares the view's channels on a recording being set up.
    pub fn declare(builder: &mut RecorderBuilder) -> Result<Self, RecordError> {
        let mut channels = Vec::with_capacity(Topic::ALL.len());
        for topic in Topic::ALL {
            let w = builder.json_channel(topic.name(), topic.schema_name(), topic.schema())?;
            channels.push((topic, w));
        }
        Ok(Self { channels })
    }
}

impl ViewSink for RecordingSink {
    fn log(&mut self, topic: Topic, stamp_ns: u64, json: &[u8]) {
        if let Some((_, w)) = self.channels.iter().find(|(t, _)| *t == topic) {
            w.record(stamp_ns, json.to_vec());
        }
    }
}

/// What a view thread did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViewTotals {
    /// States published (one update each).
    pub updates: u64,
    /// States and commands seen.
    pub states: u64,
    /// Commands seen.
    pub commands: u64,
    /// Samples dropped in the tap's queues.
    pub dropped: u64,
}

/// The publisher thread: every period it drains the tap into the model and publishes the
/// newest state to every sink.
#[derive(Debug)]
pub struct ViewThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<ViewTotals>>,
}

impl ViewThread {
    /// Starts publishing `queues` through `publisher` to `sinks` at `rate_hz`.
    pub fn spawn(
        queues: Arc<TapQueues>,
        mut publisher: Publisher,
        mut sinks: Vec<Box<dyn ViewSink>>,
        rate_hz: f64,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = stop.clone();
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let handle = std::thread::Builder::new()
            .name("view".into())
            .spawn(move || {
                let mut totals = ViewTotals::default();
                let mut scratch = tap::Drained::default();
                let mut next = Instant::now();
                loop {
                    let stopping = stop_thread.load(Ordering::Acquire);
                    queues.drain_into(publisher.model_mut(), &mut scratch);
                    let mut refs: Vec<&mut dyn ViewSink> = sinks
                        .iter_mut()
                        .map(|s| s.as_mut() as &mut dyn ViewSink)
                        .collect();
                    if publisher.publish(teleop_protocol::time::monotonic_ns(), &mut refs) {
                        totals.updates += 1;
                    }
                    if stopping {
                        break;
                    }
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else {
                        // Behind (a slow machine): skip the missed ticks, never burst.
                        next = now;
                    }
                }
                let (states, commands) = publisher.model().seen();
                totals.states = states;
                totals.commands = commands;
                totals.dropped = queues.dropped();
                totals
            })?;
        Ok(Self {
            stop,
            handle: Some(handle),
        })
    }

    /// Publishes what is queued, stops and says what it did.
    pub fn finish(mut self) -> ViewTotals {
        self.stop.store(true, Ordering::Release);
        self.handle
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for ViewThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
