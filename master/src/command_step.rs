//! The command publisher's decision, one call per wake: which command (if any) goes out now.
//!
//! The publisher thread ([`crate::net`]) and the lab's deterministic harness both make this
//! decision, so it lives here once, free of threads, sockets and clocks: the newest command
//! from the servo's mailbox, no sooner than the command period after the last one sent,
//! stamped with the session the grant names, through the perceptual deadband. What differs
//! between the two callers is only the edges: the program reads the monotonic clock and puts
//! the sealed bytes on zenoh, the harness passes its virtual time and hands the command to its
//! virtual link. Why that matters: every rate and deadband figure the lab prints is then the
//! program's own gate, not a model of it.

use teleop_protocol::deadband::{Deadband, DeadbandConfig};
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::{Command, SessionId};

/// What the publisher should do on this wake.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Publish {
    /// Nothing to send: too soon after the last command, no newer command, or no session.
    Nothing,
    /// The newest command changed too little to send (the deadband held it).
    Held,
    /// Send this command (already stamped with the session); then call
    /// [`CommandStep::sent`] if it went out.
    Send(Command),
}

/// The session a command is stamped for: its id, and which handshake of this master it is
/// (a new one restarts the deadband, so its first command always goes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionStamp {
    /// Stamped into the command.
    pub session: SessionId,
    /// The handshake's generation (1, 2, ...).
    pub generation: u64,
}

/// The publisher's state between wakes.
#[derive(Debug)]
pub struct CommandStep {
    spacing_ns: u64,
    seen_version: u64,
    last_sent_ns: Option<u64>,
    deadband: DeadbandConfig,
    gate: Deadband<Command>,
    gate_generation: u64,
}

impl CommandStep {
    /// A step that sends at most one command per `period_ns` (less a tenth, so that a servo
    /// tick a little early is not skipped when the command rate equals the servo rate).
    pub fn new(period_ns: u64, deadband: DeadbandConfig) -> CommandStep {
        CommandStep {
            spacing_ns: period_ns - period_ns / 10,
            seen_version: 0,
            last_sent_ns: None,
            deadband,
            gate: Deadband::new(deadband),
            gate_generation: 0,
        }
    }

    /// The decision at `now_ns`, reading the servo's `commands` mailbox; `stamp` is the
    /// session up (none: the newest command is taken and dropped, as no session may carry
    /// it).
    pub fn next(
        &mut self,
        commands: &Mailbox<Command>,
        stamp: Option<SessionStamp>,
        now_ns: u64,
    ) -> Publish {
        if self
            .last_sent_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < self.spacing_ns)
        {
            return Publish::Nothing;
        }
        let Some((version, mut cmd)) = commands.load_newer(self.seen_version) else {
            return Publish::Nothing;
        };
        self.seen_version = version;
        let Some(stamp) = stamp else {
            return Publish::Nothing;
        };
        if stamp.generation != self.gate_generation {
            // A new session's first command always goes (the deadband compares with what the
            // last session was sent).
            self.gate = Deadband::new(self.deadband);
            self.gate_generation = stamp.generation;
        }
        cmd.session = stamp.session;
        if self.gate.admit(&cmd, now_ns) {
            Publish::Send(cmd)
        } else {
            Publish::Held
        }
    }

    /// The command [`CommandStep::next`] returned went out at `at_ns` (the next one waits a
    /// period from here; a failed put does not delay it).
    pub fn sent(&mut self, at_ns: u64) {
        self.last_sent_ns = Some(at_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_protocol::deadband::DeadbandConfig;

    const MS: u64 = 1_000_000;

    fn stamp(generation: u64) -> Option<SessionStamp> {
        Some(SessionStamp {
            session: SessionId([generation as u8; 16]),
            generation,
        })
    }

    fn command(x_m: f64) -> Command {
        let mut c = Command::default();
        c.pose.position_m = [x_m, 0.0, 0.0];
        c
    }

    #[test]
    fn one_command_per_period_stamped_with_the_session() {
        let mailbox = Mailbox::<Command>::default();
        let mut step = CommandStep::new(4 * MS, DeadbandConfig::default());
        let mut sent = Vec::new();
        for tick in 0..12u64 {
            mailbox.store(command(tick as f64 * 1e-3));
            if let Publish::Send(c) = step.next(&mailbox, stamp(1), tick * MS) {
                assert_eq!(c.session, SessionId([1; 16]));
                step.sent(tick * MS);
                sent.push(tick);
            }
        }
        assert_eq!(sent, [0, 4, 8], "a 4 ms period on a 1 ms servo");
    }

    #[test]
    fn a_command_is_taken_once_and_dropped_without_a_session() {
        let mailbox = Mailbox::<Command>::default();
        let mut step = CommandStep::new(MS, DeadbandConfig::default());
        mailbox.store(command(0.1));
        assert_eq!(step.next(&mailbox, None, 0), Publish::Nothing);
        // The same command is not sent later once a session is up: it was taken.
        assert_eq!(step.next(&mailbox, stamp(1), MS), Publish::Nothing);
        mailbox.store(command(0.2));
        assert!(matches!(
            step.next(&mailbox, stamp(1), 2 * MS),
            Publish::Send(_)
        ));
    }

    #[test]
    fn the_deadband_holds_small_changes_and_a_new_session_restarts_it() {
        let deadband = DeadbandConfig::on();
        let mailbox = Mailbox::<Command>::default();
        let mut step = CommandStep::new(MS, deadband);
        mailbox.store(command(0.1));
        assert!(matches!(step.next(&mailbox, stamp(1), 0), Publish::Send(_)));
        step.sent(0);
        mailbox.store(command(0.1));
        assert_eq!(step.next(&mailbox, stamp(1), MS), Publish::Held);
        mailbox.store(command(0.1));
        assert!(
            matches!(step.next(&mailbox, stamp(2), 2 * MS), Publish::Send(c) if c.session == SessionId([2; 16])),
            "a new session's first command goes whatever the deadband says"
        );
    }
}
