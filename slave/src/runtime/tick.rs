//! One control tick of the slave, from the command mailbox to the complete `State`.
//!
//! Why a tick of its own: the program's control thread and the lab's harness must run the
//! same code between the mailbox and the outgoing state, or what the lab measures is not
//! what the program does. [`SlaveTick::tick`] reads the newest command the network side
//! stored, keeps it only when it belongs to the session the tick sees, forgets the sequence
//! and every operator action at a new session, advances and reads the arm, steps the
//! controller, sends the targets to the arm and has the controller build the state message,
//! complete, with what only the network side knows (the session's tag and the messages it
//! dropped before the mailbox) coming in as input ([`TickInput`]). The shells keep the rest:
//! the control thread its timing, sleep and stop ([`super::run_control_loop`]), the harness
//! its virtual clock and metrics.
//!
//! Nothing here allocates, locks, logs or reads a clock: the send stamp comes from the
//! caller's clock, read once after the targets have gone to the arm.

use std::sync::atomic::Ordering;

use teleop_protocol::link::Received;
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::{Command, SessionId, SessionTag, State};

use crate::arm::{Arm, JOINTS};
use crate::control::keep_clear::SiblingView;
use crate::control::{
    Controller, Events, LinkStatus, NetworkCounters, Outbound, ReceivedCommand, StepInput,
};
use crate::session::CurrentSession;
use crate::shared::Shared;

/// The session as one tick sees it (the id, tag and generation of a [`CurrentSession`],
/// without its keys).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickSession {
    /// The capability commands must carry ([`SessionId::NONE`]: nobody holds the slave).
    pub id: SessionId,
    /// Its public tag, carried by every state.
    pub tag: SessionTag,
    /// Bumped at every grant and every end.
    pub generation: u64,
}

impl TickSession {
    /// Whether a master holds the slave.
    pub fn is_held(&self) -> bool {
        !self.id.is_none()
    }
}

impl From<&CurrentSession> for TickSession {
    fn from(s: &CurrentSession) -> Self {
        TickSession {
            id: s.id,
            tag: s.tag,
            generation: s.generation,
        }
    }
}

/// Everything one tick reads besides the command mailbox and the arm.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickInput {
    /// The slave's clock now, ns.
    pub now_ns: u64,
    /// The time the arm advances to, ns (the program counts it from the loop's start).
    pub arm_time_ns: u64,
    /// The current session.
    pub session: TickSession,
    /// The holder's liveliness token is present.
    pub peer_alive: bool,
    /// A request to clear a fault.
    pub reset_fault: bool,
    /// The shell is stopping: hold, never engage.
    pub stop_requested: bool,
    /// What the network side counted before the mailbox.
    pub network: NetworkCounters,
    /// The robot's other arm as its slave last published it (`None` before its first
    /// state, or with no sibling configured).
    pub sibling: Option<SiblingView>,
}

impl TickInput {
    /// The program's inputs at `now_ns`, read from the block it shares with the network
    /// side; takes a pending fault reset.
    pub fn read(shared: &Shared, now_ns: u64, arm_time_ns: u64) -> TickInput {
        TickInput {
            now_ns,
            arm_time_ns,
            session: TickSession::from(&shared.sessions.current()),
            peer_alive: shared.peer_alive.load(Ordering::Acquire),
            reset_fault: shared.reset.swap(false, Ordering::AcqRel),
            stop_requested: shared.stop.load(Ordering::Acquire),
            network: network_counters(shared),
            sibling: sibling_view(shared, now_ns),
        }
    }
}

/// The sibling arm's newest state from the shared block, aged at `now_ns`.
pub fn sibling_view(shared: &Shared, now_ns: u64) -> Option<SiblingView> {
    shared.sibling.load().map(|r| SiblingView {
        q_rad: r.msg.q_rad_f64(),
        qd_rad_s: r.msg.qd_rad_s_f64(),
        age_ns: now_ns.saturating_sub(r.recv_ns),
    })
}

/// What the network side of the program counted so far.
pub fn network_counters(shared: &Shared) -> NetworkCounters {
    NetworkCounters {
        undecodable: shared.decode_errors.load(Ordering::Relaxed),
        filtered: shared.command_filter.filtered(),
        foreign: shared.sessions.foreign(),
        unauthenticated: shared.sessions.unauthenticated(),
    }
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// The complete state message for the master.
    pub state: State,
    /// The targets sent to the arm (`None` while disabled).
    pub targets_rad: Option<[f64; JOINTS]>,
    /// The command read from the mailbox this tick, if a new one of the current session was
    /// there.
    pub command: Option<ReceivedCommand>,
    /// Whether the arm refused the targets.
    pub arm_refused: bool,
    /// What happened in the controller.
    pub events: Events,
}

/// The slave's control tick: the controller and what the tick remembers between ticks.
#[derive(Debug)]
pub struct SlaveTick {
    controller: Controller,
    /// The mailbox version last read.
    seen_version: u64,
    /// The session generation last seen.
    seen_generation: u64,
}

impl SlaveTick {
    /// A tick around `controller`.
    pub fn new(controller: Controller) -> SlaveTick {
        SlaveTick {
            controller,
            seen_version: 0,
            seen_generation: 0,
        }
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// One tick: the newest command of the current session from `commands`, the arm advanced
    /// to `input.arm_time_ns` and read, the controller's step, the targets to the arm, and the
    /// complete state, stamped with `clock()` read after the targets went out.
    pub fn tick<A: Arm + ?Sized>(
        &mut self,
        input: &TickInput,
        commands: &Mailbox<Received<Command>>,
        arm: &mut A,
        clock: impl Fn() -> u64,
    ) -> TickOutput {
        // A new or ended session: the controller forgets the sequence and needs a fresh
        // release → press; only the current session's commands reach it.
        let session = input.session;
        if session.generation != self.seen_generation {
            self.seen_generation = session.generation;
            self.controller.new_session();
        }
        arm.advance(input.arm_time_ns);
        let command = commands.load_newer(self.seen_version).and_then(|(v, r)| {
            self.seen_version = v;
            // A command stored just before a session change is never applied in the
            // next one.
            (session.is_held() && r.msg.session == session.id).then_some(ReceivedCommand {
                command: r.msg,
                recv_ns: r.recv_ns,
            })
        });
        let stepped = self.controller.step_targets(&StepInput {
            now_ns: input.now_ns,
            command,
            arm: arm.state(),
            arm_status: arm.status(),
            link: LinkStatus {
                handshake_ok: session.is_held(),
                peer_alive: input.peer_alive,
            },
            reset_fault: input.reset_fault,
            stop_requested: input.stop_requested,
            sibling: input.sibling,
        });
        let arm_refused = stepped
            .targets_rad
            .is_some_and(|t| arm.command_positions(&t).is_err());
        let state = self.controller.state_message(
            &stepped.basis,
            &Outbound {
                session_tag: session.tag,
                network: input.network,
                sent_ns: clock(),
            },
        );
        TickOutput {
            state,
            targets_rad: stepped.targets_rad,
            command,
            arm_refused,
            events: stepped.events,
        }
    }

    /// The last step, after the arm was disabled: no command, no link, stopping, so that the
    /// last state says `Disabled`. It carries the network side's counters too (the final
    /// status line reports them) but no session tag.
    pub fn last_tick<A: Arm + ?Sized>(
        &mut self,
        now_ns: u64,
        arm_time_ns: u64,
        network: NetworkCounters,
        arm: &mut A,
        clock: impl Fn() -> u64,
    ) -> TickOutput {
        arm.advance(arm_time_ns);
        let stepped = self.controller.step_targets(&StepInput {
            now_ns,
            command: None,
            arm: arm.state(),
            arm_status: arm.status(),
            link: LinkStatus::default(),
            reset_fault: false,
            stop_requested: true,
            sibling: None,
        });
        let state = self.controller.state_message(
            &stepped.basis,
            &Outbound {
                session_tag: SessionTag::NONE,
                network,
                sent_ns: clock(),
            },
        );
        TickOutput {
            state,
            targets_rad: stepped.targets_rad,
            command: None,
            arm_refused: false,
            events: stepped.events,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::kinematic::{KinematicArm, KinematicConfig};
    use crate::arm::model::ArmModel;
    use crate::control::ControlConfig;
    use teleop_protocol::SlaveMode;

    const HELD: TickSession = TickSession {
        id: SessionId([7; 16]),
        tag: SessionTag(77),
        generation: 1,
    };

    fn arm() -> KinematicArm {
        let mut arm = KinematicArm::new(ArmModel::baxter(), KinematicConfig::default()).unwrap();
        arm.enable().unwrap();
        arm
    }

    fn command(seq: u64, session: SessionId) -> Received<Command> {
        Received {
            msg: Command {
                seq,
                session,
                ..Command::default()
            },
            recv_ns: 0,
        }
    }

    fn input(now_ns: u64, network: NetworkCounters) -> TickInput {
        TickInput {
            now_ns,
            arm_time_ns: now_ns,
            session: HELD,
            peer_alive: true,
            network,
            ..TickInput::default()
        }
    }

    #[test]
    fn the_state_carries_the_session_tag_the_network_counters_and_the_send_stamp() {
        let shared = Shared::new();
        let mut tick = SlaveTick::new(Controller::new(ControlConfig::default()));
        let mut arm = arm();
        // One command in sequence, then a duplicate and an older one: the filter drops two.
        for seq in [5, 5, 4] {
            if shared.command_filter.admit(HELD.generation, seq) {
                shared.commands.store(command(seq, HELD.id));
            }
        }
        shared.decode_errors.store(3, Ordering::Relaxed);
        let out = tick.tick(
            &input(1_000_000, network_counters(&shared)),
            &shared.commands,
            &mut arm,
            || 1_234_567,
        );
        assert_eq!(out.command.map(|c| c.command.seq), Some(5));
        let s = out.state;
        assert_eq!(s.session_tag, HELD.tag);
        assert_eq!(s.slave_sent_ns, 1_234_567);
        assert_eq!(s.counters.reordered, 2, "{:?}", s.counters);
        assert_eq!(s.counters.invalid, 3, "{:?}", s.counters);
        assert_eq!(s.echo_seq, 5);
        assert_eq!(
            tick.controller().counters().reordered,
            0,
            "the controller counts no reordering: the filter does"
        );
    }

    #[test]
    fn a_command_of_another_session_is_never_applied() {
        let shared = Shared::new();
        let mut tick = SlaveTick::new(Controller::new(ControlConfig::default()));
        let mut arm = arm();
        shared.commands.store(command(1, SessionId([9; 16])));
        let out = tick.tick(
            &input(1_000_000, NetworkCounters::default()),
            &shared.commands,
            &mut arm,
            || 1_000_000,
        );
        assert!(out.command.is_none());
        assert_eq!(out.state.echo_seq, 0);
        // Nobody holds the slave: no tag, and the arm is never engaged.
        let out = tick.tick(
            &TickInput {
                session: TickSession::default(),
                ..input(3_000_000, NetworkCounters::default())
            },
            &shared.commands,
            &mut arm,
            || 3_000_000,
        );
        assert_eq!(out.state.session_tag, SessionTag::NONE);
        assert_ne!(out.state.mode, SlaveMode::Engaged);
    }

    #[test]
    fn the_controllers_own_step_builds_the_same_state_without_a_network_side() {
        let mut a = SlaveTick::new(Controller::new(ControlConfig::default()));
        let mut b = Controller::new(ControlConfig::default());
        let (mut arm_a, mut arm_b) = (arm(), arm());
        let mailbox = Mailbox::new();
        let mut stepped = None;
        for i in 1..=20u64 {
            let now_ns = i * 2_000_000;
            let out = a.tick(
                &TickInput {
                    session: TickSession {
                        generation: 0,
                        ..TickSession::default()
                    },
                    ..input(now_ns, NetworkCounters::default())
                },
                &mailbox,
                &mut arm_a,
                || now_ns,
            );
            arm_b.advance(now_ns);
            let reference = b.step(&StepInput {
                now_ns,
                command: None,
                arm: arm_b.state(),
                arm_status: arm_b.status(),
                link: LinkStatus {
                    handshake_ok: false,
                    peer_alive: true,
                },
                reset_fault: false,
                stop_requested: false,
                sibling: None,
            });
            if let Some(t) = reference.targets_rad {
                arm_b.command_positions(&t).unwrap();
            }
            assert_eq!(out.state, reference.state, "tick {i}");
            stepped = Some(out.state);
        }
        assert!(stepped.is_some_and(|s| s.mode == SlaveMode::Holding));
    }
}
