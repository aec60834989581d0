//! What the network side and the control thread share: the contract between them.
//!
//! The network side (zenoh's callbacks, the publisher thread, the event logger) and the
//! real-time control thread meet only here, and only through lock-free fields: mailboxes
//! that keep the newest value, atomics, a bounded event queue and the [`CommandFilter`]
//! that stands in front of the command mailbox. Neither side imports the other.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};

use teleop_protocol::link::Received;
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::queue::DropQueue;
use teleop_protocol::stats::atomic::AtomicHistogram;
use teleop_protocol::stats::SequenceCounter;
use teleop_protocol::{Command, SiblingState, State};

use teleop_record::messages::{CommandRecord, SlaveTickRecord, StateRecord};
use teleop_record::ChannelWriter;

use crate::control::Event;
use crate::session::Sessions;

/// Capacity of the event queue (events beyond it are counted and dropped).
pub const EVENT_QUEUE_LEN: usize = 256;

/// What the control thread and the network side share. Every field is lock-free.
#[derive(Debug)]
pub struct Shared {
    /// Newest command, written by the command subscriber.
    pub commands: Arc<Mailbox<Received<Command>>>,
    /// Newest state, written by the control thread every tick.
    pub states: Mailbox<State>,
    /// Who holds the slave: the current session, read lock-free every tick.
    pub sessions: Arc<Sessions>,
    /// The liveliness token of the master holding the session is present (set by the
    /// network side).
    pub peer_alive: AtomicBool,
    /// Stop: hold, then disable and end the loop (set by signals or `--duration-s`).
    pub stop: Arc<AtomicBool>,
    /// Clear a fault (set by SIGUSR1 in the program).
    pub reset: Arc<AtomicBool>,
    /// Command payloads that failed to decode (added to `State.counters.invalid`).
    pub decode_errors: AtomicU64,
    /// Events of the control step, with the tick time (a full queue drops and counts).
    pub events: DropQueue<(u64, Event)>,
    /// Achieved tick periods, ns (1 µs buckets up to 20 ms; longer ones count as overflow,
    /// the max stays exact).
    pub periods: AtomicHistogram,
    /// Ticks run.
    pub ticks: AtomicU64,
    /// Arm commands the backend refused.
    pub arm_errors: AtomicU64,
    /// The control loop has ended (the arm is disabled).
    pub finished: AtomicBool,
    /// The sequence filter in front of `commands` (its drops are added to
    /// `State.counters.reordered`).
    pub command_filter: CommandFilter,
    /// The recording's producer handles, when one runs.
    pub taps: OnceLock<SlaveTaps>,
    /// The newest state of the robot's other arm, from its own slave (written by the
    /// sibling subscriber when `[clearance]` names one).
    /// Its arrival time is when it was sent, on this process's clock
    /// ([`Shared::offer_sibling`]).
    pub sibling: Mailbox<Received<State>>,
    /// Sibling states whose tag did not verify under the robot's sibling key (ignored).
    pub sibling_refused: AtomicU64,
}

/// The producer handles of a slave recording (`crate::runtime::recording` starts it): the
/// command callback and the control thread push into them, lock-free, and a full queue
/// counts a drop.
#[derive(Debug)]
pub struct SlaveTaps {
    /// Every decoded command, at its arrival.
    pub commands_received: ChannelWriter<CommandRecord>,
    /// Commands the controller applied (the state's echo moved to them).
    pub commands_applied: ChannelWriter<CommandRecord>,
    /// States as sent.
    pub states: ChannelWriter<StateRecord>,
    /// Control ticks.
    pub ticks: ChannelWriter<SlaveTickRecord>,
}

impl Default for Shared {
    fn default() -> Self {
        Self::new()
    }
}

impl Shared {
    /// Everything empty, nothing connected.
    pub fn new() -> Self {
        Self {
            commands: Arc::new(Mailbox::new()),
            states: Mailbox::new(),
            sessions: Arc::new(Sessions::new(100_000_000)),
            peer_alive: AtomicBool::new(false),
            stop: Arc::new(AtomicBool::new(false)),
            reset: Arc::new(AtomicBool::new(false)),
            decode_errors: AtomicU64::new(0),
            events: DropQueue::new(EVENT_QUEUE_LEN),
            periods: AtomicHistogram::for_loop_periods(),
            ticks: AtomicU64::new(0),
            arm_errors: AtomicU64::new(0),
            finished: AtomicBool::new(false),
            command_filter: CommandFilter::default(),
            taps: OnceLock::new(),
            sibling: Mailbox::new(),
            sibling_refused: AtomicU64::new(0),
        }
    }

    /// Offers a command of the session of generation `session` (already admitted by the
    /// session authority) to the control thread: stored in its mailbox when the sequence
    /// filter passes it, counted otherwise. The network side's callback and the lab's harness
    /// both deliver commands through here.
    pub fn offer_command(&self, session: u64, command: Received<Command>) -> bool {
        let admitted = self.command_filter.admit(session, command.msg.seq);
        if admitted {
            self.commands.store(command);
        }
        admitted
    }

    /// Offers an authentic state of the other arm, received at `recv_ns` on this process's
    /// clock and at `now_unix_ns` on the wall clock: stored as if it had arrived when it was
    /// sent (the wall clocks' difference taken off), so the control tick ages it by its
    /// true age, a replayed one included; one sent before the state already held is dropped
    /// (it would make the guard see the arm where it was earlier). Whether it was stored.
    pub fn offer_sibling(&self, msg: &SiblingState, recv_ns: u64, now_unix_ns: u64) -> bool {
        let transit_ns = now_unix_ns.saturating_sub(msg.sent_unix_ns);
        let sent_ns = recv_ns.saturating_sub(transit_ns);
        if self
            .sibling
            .load()
            .is_some_and(|held| held.recv_ns > sent_ns)
        {
            return false;
        }
        self.sibling.store(Received {
            msg: msg.state,
            recv_ns: sent_ns,
        });
        true
    }
}

/// The sequence filter in front of the control thread's command mailbox: the session's
/// [`SequenceCounter`] (the one the master counts its states with) decides, and a command
/// passes when its number advances the sequence. Lock-free: zenoh may call it from several
/// threads at once (one per peer link).
#[derive(Debug, Default)]
pub struct CommandFilter {
    /// The commands' sequence numbers: restarted at each new session, counted over all.
    sequence: SequenceCounter,
    /// The session it belongs to (its generation, [`crate::session::CurrentSession`]).
    session: AtomicU64,
}

impl CommandFilter {
    /// Whether the command numbered `seq` of session generation `session` goes on to the
    /// controller. A change of `session` forgets the sequence.
    pub fn admit(&self, session: u64, seq: u64) -> bool {
        let known = self.session.load(Ordering::Acquire);
        if known != session
            && self
                .session
                .compare_exchange(known, session, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
        {
            self.sequence.restart();
        }
        self.sequence.observe(seq).advances()
    }

    /// Commands passed on so far.
    pub fn accepted(&self) -> u64 {
        self.sequence.advanced()
    }

    /// Commands dropped so far (a sequence number not above the session's highest).
    pub fn filtered(&self) -> u64 {
        self.sequence.not_advanced()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_filter_passes_rising_sequences_per_session_and_counts_the_rest() {
        let f = CommandFilter::default();
        assert!(f.admit(1, 1));
        assert!(f.admit(1, 2));
        assert!(!f.admit(1, 2), "a duplicate");
        assert!(!f.admit(1, 1), "an old one");
        assert!(f.admit(1, 10), "gaps are fine");
        assert!(!f.admit(1, 9));
        // A new handshake: the sequence starts again.
        assert!(f.admit(2, 1));
        assert!(!f.admit(2, 1));
        assert_eq!((f.accepted(), f.filtered()), (4, 4));
    }

    #[test]
    fn concurrent_floods_are_counted_exactly() {
        let f = Arc::new(CommandFilter::default());
        assert!(f.admit(1, 1_000_000));
        let threads: Vec<_> = (0..4)
            .map(|_| {
                let f = Arc::clone(&f);
                std::thread::spawn(move || (0..10_000).filter(|i| f.admit(1, i % 7)).count())
            })
            .collect();
        let passed: usize = threads.into_iter().map(|t| t.join().unwrap()).sum();
        assert_eq!(passed, 0);
        assert_eq!(f.filtered(), 40_000);
        assert_eq!(f.accepted(), 1);
    }

    #[test]
    fn a_sibling_state_is_aged_from_when_it_was_sent_and_an_older_one_is_dropped() {
        const MS: u64 = 1_000_000;
        let shared = Shared::new();
        let at = |sent_unix_ns: u64, seq: u64| {
            let mut msg = SiblingState {
                sent_unix_ns,
                ..SiblingState::default()
            };
            msg.state.seq = seq;
            msg
        };
        let wall_ns = 1_000_000 * MS;
        // Sent 2 ms ago, received now (t = 500 ms on this process's clock).
        assert!(shared.offer_sibling(&at(wall_ns - 2 * MS, 1), 500 * MS, wall_ns));
        let held = shared.sibling.load().unwrap();
        assert_eq!((held.msg.seq, held.recv_ns), (1, 498 * MS));
        // A replay of a state sent 300 ms ago arriving now: older than what is held, dropped.
        assert!(!shared.offer_sibling(&at(wall_ns - 300 * MS, 9), 500 * MS, wall_ns));
        assert_eq!(shared.sibling.load().unwrap().msg.seq, 1);
        // With nothing newer held it is stored, 300 ms old: the tick sees it stale.
        let fresh = Shared::new();
        assert!(fresh.offer_sibling(&at(wall_ns - 300 * MS, 9), 500 * MS, wall_ns));
        assert_eq!(fresh.sibling.load().unwrap().recv_ns, 200 * MS);
    }
}
