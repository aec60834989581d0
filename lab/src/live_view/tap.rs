//! The view's tap on a session: zenoh subscribers to the command and state keys whose
//! callbacks only decode and push into bounded lock-free queues. A full queue drops the sample
//! and counts it, so a view that falls behind loses frames; it never holds up zenoh's
//! delivery to the programs (the view's subscribers are its own, on its own session).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::queue::DropQueue;
use teleop_protocol::{decode, Command, State};

use super::model::{Received, ViewModel};

/// Samples each queue holds: two seconds of states at 1 kHz; the publisher drains them at
/// its rate (tens of Hz).
const QUEUE_CAPACITY: usize = 2048;

/// What the callbacks hand to the publisher.
#[derive(Debug)]
pub struct TapQueues {
    states: DropQueue<Received<State>>,
    commands: DropQueue<Received<Command>>,
    undecodable: AtomicU64,
}

impl Default for TapQueues {
    fn default() -> Self {
        Self {
            states: DropQueue::new(QUEUE_CAPACITY),
            commands: DropQueue::new(QUEUE_CAPACITY),
            undecodable: AtomicU64::new(0),
        }
    }
}

impl TapQueues {
    /// Queues a state received at `recv_ns` (never blocks).
    pub fn push_state(&self, recv_ns: u64, value: State) {
        self.states.push(Received { recv_ns, value });
    }

    /// Queues a command received at `recv_ns` (never blocks).
    pub fn push_command(&self, recv_ns: u64, value: Command) {
        self.commands.push(Received { recv_ns, value });
    }

    /// Samples dropped because the publisher was behind.
    pub fn dropped(&self) -> u64 {
        self.states.dropped() + self.commands.dropped()
    }

    /// Samples that did not decode (another protocol version, a corrupt payload).
    pub fn undecodable(&self) -> u64 {
        self.undecodable.load(Ordering::Relaxed)
    }

    /// Feeds everything queued to `model`, in receipt order across the two queues (so each
    /// echo finds the command it answers). `scratch` is reused between calls.
    pub fn drain_into(&self, model: &mut ViewModel, scratch: &mut Drained) {
        scratch.states.clear();
        scratch.commands.clear();
        while let Some(s) = self.states.pop() {
            scratch.states.push(s);
        }
        while let Some(c) = self.commands.pop() {
            scratch.commands.push(c);
        }
        let (mut i, mut j) = (0, 0);
        while i < scratch.states.len() || j < scratch.commands.len() {
            let take_command = match (scratch.states.get(i), scratch.commands.get(j)) {
                (Some(s), Some(c)) => c.recv_ns <= s.recv_ns,
                (None, Some(_)) => true,
                _ => false,
            };
            if take_command {
                let c = scratch.commands[j];
                model.on_command(c.recv_ns, &c.value);
                j += 1;
            } else {
                let s = scratch.states[i];
                model.on_state(s.recv_ns, &s.value);
                i += 1;
            }
        }
    }
}

/// Buffers of [`TapQueues::drain_into`].
#[derive(Debug, Default)]
pub struct Drained {
    states: Vec<Received<State>>,
    commands: Vec<Received<Command>>,
}

/// The subscribers of a tap.
#[derive(Debug)]
pub struct SessionTap {
    queues: Arc<TapQueues>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl SessionTap {
    /// Subscribes to `keys`' commands and states on `session`.
    pub async fn declare(session: &zenoh::Session, keys: &KeySpace) -> anyhow::Result<Self> {
        let queues = Arc::new(TapQueues::default());
        let q = queues.clone();
        let states = session
            .declare_subscriber(keys.state())
            .callback(move |sample| {
                let now = teleop_protocol::time::monotonic_ns();
                match decode::<State>(&sample.payload().to_bytes()) {
                    Ok(s) => q.push_state(now, s),
                    Err(_) => {
                        q.undecodable.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("view: subscribe to states")?;
        let q = queues.clone();
        let commands = session
            .declare_subscriber(keys.cmd())
            .callback(move |sample| {
                let now = teleop_protocol::time::monotonic_ns();
                match decode::<Command>(&sample.payload().to_bytes()) {
                    Ok(c) => q.push_command(now, c),
                    Err(_) => {
                        q.undecodable.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("view: subscribe to commands")?;
        Ok(Self {
            queues,
            subscribers: vec![states, commands],
        })
    }

    /// The queues the callbacks fill.
    pub fn queues(&self) -> Arc<TapQueues> {
        self.queues.clone()
    }

    /// Unsubscribes.
    pub async fn undeclare(self) {
        for s in self.subscribers {
            let _ = s.undeclare().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::ViewSettings;
    use super::*;

    #[test]
    fn a_full_queue_drops_and_counts_and_the_drain_keeps_receipt_order() {
        let q = TapQueues::default();
        for i in 0..(QUEUE_CAPACITY as u64 + 10) {
            q.push_state(
                2 * i + 1,
                State {
                    seq: i + 1,
                    ..State::default()
                },
            );
        }
        assert_eq!(q.dropped(), 10);
        q.push_command(0, Command::default());
        let mut m = ViewModel::new(ViewSettings::default());
        q.drain_into(&mut m, &mut Drained::default());
        assert_eq!(m.seen(), (QUEUE_CAPACITY as u64, 1));
        assert_eq!(m.update().unwrap().metrics.state_seq, QUEUE_CAPACITY as u64);
    }
}
