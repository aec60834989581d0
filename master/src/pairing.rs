//! Re-pairing at run time: which arm the master drives, and how the operator moves the
//! device to another one without restarting anything (issue #28, item 4).
//!
//! The master is given a list of **targets** (`[[link.targets]]`, robot and arm each; the
//! single `link.robot`/`link.arm` of earlier files is a list of one) and starts on one of
//! them. The operator asks for another in two ways:
//! - **on the device**: the clutch (button 2) held alone for [`CYCLE_HOLD_S`] while
//!   disengaged goes to the next target of the list (dVRK's console cycles an MTM through
//!   its PSMs on an operator gesture made outside teleoperation in the same way). Not both
//!   buttons: button 1 is the deadman, and its press engages before a second button could
//!   be read as a gesture; the clutch alone means nothing while disengaged;
//! - **by a script**: lines on the master's standard input, `select <robot>/<arm>`, `next`
//!   or `release` (unpair); each outcome is one `pairing …` line on standard output
//!   ([`PairingEvent`]). Standard input rather than a zenoh key: it is local by
//!   construction, where a key would let anyone who may put on the network move an
//!   operator's device.
//!
//! A switch: the master stops commanding (the publisher is paused and has acknowledged it),
//! sends `Release` on the old session (the slave holds and is free for the next hello at
//! once), withdraws its token, handshakes on the new arm's keys, and only after an accepted,
//! authentic Welcome commands the new arm. The controller sees a new session
//! ([`crate::control::ControlInput::peer_session`]): a deadman held across it is not a press,
//! so the new arm engages only on a fresh press — the slave asks the same of every session
//! (PROTOCOL.md 6.3) and stays the authority on who holds it; the master only never asks
//! for two.
//!
//! The choices, and why:
//! - **Never while engaged**: a request while the operator is engaged (or clutched) is
//!   refused with a log line and a `pairing refused` event, and nothing changes. Releasing
//!   first would stop a motion the operator is making because of a gesture or a script line;
//!   a switch is an act of a disengaged operator.
//! - **A busy arm**: the old session is released before the new hello (the order:
//!   release, then handshake; no protocol message asks whether an arm is free without taking
//!   it), so a `Busy` answer leaves the master **unpaired**: it reports the holder and does
//!   not retry. Taking the arm later, when its holder lets go, would surprise both
//!   operators; the operator selects again (the same arm, or another). The first handshake
//!   of the program still waits for a busy slave, as it always did: that is the arm the
//!   program was started for.
//! - **A handshake that fails** for a reason retrying will not fix (another version, another
//!   arm's joints, an untrusted robot key, an unauthorised operator) ends the program at
//!   start, as before, but only the switch at run time: the master reports it and stays
//!   unpaired.
//! - **Ready** is the time from the request (the line read, the gesture's tick) to the
//!   accepted Welcome of the new session, in the `pairing ready` event, the log line and the
//!   summary ([`crate::net::NetStats::ready_time`]).
//!
//! This module is the pure decision ([`Pairing`]): what a request does in each phase, and
//! what an answer does to the phase. The network side (`crate::net`) carries it out.

use std::fmt;

use teleop_kinematics::baxter::Side;

/// How long the clutch must be held alone while disengaged to go to the next target, s.
pub const CYCLE_HOLD_S: f64 = 1.0;

/// An arm the master may drive: a robot and one of its arms.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Target {
    /// Robot name in the key space (`baxter`).
    pub robot: String,
    /// The arm.
    pub arm: Side,
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.robot, self.arm.as_str())
    }
}

/// What the operator (or a script) asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Drive this target (an index into the list).
    Select(usize),
    /// The next target of the list after the current one (or the last one driven).
    Next,
    /// Give the current arm back and drive none.
    Release,
}

/// A request and when it was made (the master's clock), ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedRequest {
    /// What is asked.
    pub request: Request,
    /// When, ns.
    pub at_ns: u64,
}

/// Parses one line of standard input against the targets: `select <robot>/<arm>`, `next`,
/// `release` (blank lines and `#` comments are `Ok(None)`).
pub fn parse_line(line: &str, targets: &[Target]) -> Result<Option<Request>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    let mut words = line.split_whitespace();
    match (words.next(), words.next(), words.next()) {
        (Some("next"), None, _) => Ok(Some(Request::Next)),
        (Some("release"), None, _) => Ok(Some(Request::Release)),
        (Some("select"), Some(name), None) => targets
            .iter()
            .position(|t| t.to_string() == name)
            .map(|i| Some(Request::Select(i)))
            .ok_or_else(|| {
                let known: Vec<String> = targets.iter().map(Target::to_string).collect();
                format!(
                    "`{name}` is not among the targets ({}; [[link.targets]] lists them)",
                    known.join(", ")
                )
            }),
        _ => Err(format!(
            "`{line}`: expected `select <robot>/<arm>`, `next` or `release`"
        )),
    }
}

/// Where the master is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Driving no arm (after a `release`, a busy arm or a failed switch).
    Unpaired,
    /// Handshaking with `target`. `requested_at_ns` is the operator's request that led here
    /// (`None`: the program's start, or a session lost under it, which wait for a busy
    /// slave as the first handshake always did).
    Connecting {
        /// The target.
        target: usize,
        /// The request, ns.
        requested_at_ns: Option<u64>,
    },
    /// A session with `target` is up.
    Paired {
        /// The target.
        target: usize,
    },
}

/// What the network side must do for a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Nothing changes: already on (or connecting to) that target, or nothing to release.
    Stay,
    /// Refused: the operator is engaged; nothing changes.
    RefusedEngaged,
    /// Stop commanding and release `from` (when paired), then handshake with `to`.
    Switch {
        /// The session to give back, if any.
        from: Option<usize>,
        /// The target to handshake with.
        to: usize,
    },
    /// Stop commanding and release `from` (when paired; otherwise stop connecting); drive
    /// nothing.
    Unpair {
        /// The session to give back, if any.
        from: Option<usize>,
    },
}

/// What a `Busy` answer does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnBusy {
    /// Ask again (the start, a lost session).
    Wait,
    /// Report and stay unpaired (an operator's switch).
    Unpair,
}

/// The pairing state machine: the targets, the phase, and the last target driven (where
/// `next` counts from while unpaired).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pairing {
    targets: usize,
    phase: Phase,
    last: usize,
}

impl Pairing {
    /// Connecting to `start` of `targets` targets, as the program starts.
    pub fn new(targets: usize, start: usize) -> Pairing {
        assert!(start < targets, "start {start} of {targets} targets");
        Pairing {
            targets,
            phase: Phase::Connecting {
                target: start,
                requested_at_ns: None,
            },
            last: start,
        }
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The target being driven or connected to, if any.
    pub fn target(&self) -> Option<usize> {
        match self.phase {
            Phase::Unpaired => None,
            Phase::Connecting { target, .. } | Phase::Paired { target } => Some(target),
        }
    }

    /// The target of a request, as the list says (`None` for `release`).
    fn wanted(&self, request: Request) -> Option<usize> {
        match request {
            Request::Select(i) => Some(i.min(self.targets - 1)),
            Request::Next => Some((self.target().unwrap_or(self.last) + 1) % self.targets),
            Request::Release => None,
        }
    }

    /// Decides a request; `engaged` is the operator's engagement now (engaged or clutched).
    /// A decision other than `Stay` and `RefusedEngaged` has already moved the phase.
    pub fn request(&mut self, r: TimedRequest, engaged: bool) -> Decision {
        let wanted = self.wanted(r.request);
        let paired = match self.phase {
            Phase::Paired { target } => Some(target),
            _ => None,
        };
        match wanted {
            // Already there (`next` with one target too), or nothing to release.
            Some(to) if Some(to) == self.target() => Decision::Stay,
            None if self.target().is_none() => Decision::Stay,
            _ if engaged => Decision::RefusedEngaged,
            Some(to) => {
                self.phase = Phase::Connecting {
                    target: to,
                    requested_at_ns: Some(r.at_ns),
                };
                self.last = to;
                Decision::Switch { from: paired, to }
            }
            None => {
                self.phase = Phase::Unpaired;
                Decision::Unpair { from: paired }
            }
        }
    }

    /// What a `Busy` answer to the current handshake does (an operator's switch unpairs).
    pub fn on_busy(&mut self) -> OnBusy {
        match self.phase {
            Phase::Connecting {
                requested_at_ns: Some(_),
                ..
            } => {
                self.phase = Phase::Unpaired;
                OnBusy::Unpair
            }
            _ => OnBusy::Wait,
        }
    }

    /// The handshake failed for good (on a switch): unpaired.
    pub fn on_failed(&mut self) {
        self.phase = Phase::Unpaired;
    }

    /// The accepted Welcome arrived at `now_ns`: paired; returns the ready time of an
    /// operator's request (request → Welcome), ns.
    pub fn on_accepted(&mut self, now_ns: u64) -> Option<u64> {
        let Phase::Connecting {
            target,
            requested_at_ns,
        } = self.phase
        else {
            return None;
        };
        self.phase = Phase::Paired { target };
        self.last = target;
        requested_at_ns.map(|t| now_ns.saturating_sub(t))
    }

    /// The session ended under the master (taken over, or the slave lost): connecting to the
    /// same target again, waiting for it as at the start.
    pub fn on_lost(&mut self) {
        if let Phase::Paired { target } = self.phase {
            self.phase = Phase::Connecting {
                target,
                requested_at_ns: None,
            };
        }
    }
}

/// One outcome of pairing, as the `pairing …` line on standard output says it (one line
/// each, for scripts; the log says the same for people).
#[derive(Debug, Clone, PartialEq)]
pub enum PairingEvent {
    /// A session with `target` was accepted; `ready_ms` after the request (none at the
    /// start or after a lost session).
    Ready {
        /// The target.
        target: String,
        /// Request → accepted Welcome, ms.
        ready_ms: Option<f64>,
    },
    /// The request was refused: the operator is engaged.
    RefusedEngaged {
        /// What was asked for (`release` for a release).
        wanted: String,
    },
    /// `target` is held by another master: unpaired.
    Busy {
        /// The target.
        target: String,
        /// The holder's zenoh id.
        holder_zid: String,
    },
    /// The master gave its arm back and drives none.
    Released {
        /// The arm given back.
        target: String,
    },
    /// The handshake with `target` failed: unpaired.
    Failed {
        /// The target.
        target: String,
        /// Why.
        reason: String,
    },
    /// A line of standard input that is not a request.
    Invalid {
        /// Why.
        reason: String,
    },
}

impl fmt::Display for PairingEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PairingEvent::Ready {
                target,
                ready_ms: Some(ms),
            } => write!(f, "pairing ready target={target} ready_ms={ms:.3}"),
            PairingEvent::Ready {
                target,
                ready_ms: None,
            } => write!(f, "pairing ready target={target}"),
            PairingEvent::RefusedEngaged { wanted } => {
                write!(f, "pairing refused reason=engaged wanted={wanted}")
            }
            PairingEvent::Busy { target, holder_zid } => {
                write!(f, "pairing busy target={target} holder_zid={holder_zid}")
            }
            PairingEvent::Released { target } => write!(f, "pairing released target={target}"),
            PairingEvent::Failed { target, reason } => {
                write!(f, "pairing failed target={target} reason={reason:?}")
            }
            PairingEvent::Invalid { reason } => write!(f, "pairing invalid reason={reason:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(request: Request, at_ns: u64) -> TimedRequest {
        TimedRequest { request, at_ns }
    }

    fn targets() -> Vec<Target> {
        ["r0", "r1", "r2"]
            .iter()
            .map(|r| Target {
                robot: (*r).into(),
                arm: Side::Left,
            })
            .collect()
    }

    #[test]
    fn a_switch_releases_the_old_arm_and_times_the_new_one() {
        let mut p = Pairing::new(3, 0);
        assert_eq!(p.on_accepted(5), None, "the start is not a request");
        assert_eq!(p.phase(), Phase::Paired { target: 0 });
        let d = p.request(at(Request::Select(2), 1_000), false);
        assert_eq!(
            d,
            Decision::Switch {
                from: Some(0),
                to: 2
            }
        );
        assert_eq!(p.target(), Some(2));
        assert_eq!(p.on_accepted(9_000), Some(8_000));
        assert_eq!(p.phase(), Phase::Paired { target: 2 });
    }

    #[test]
    fn nothing_changes_while_engaged() {
        let mut p = Pairing::new(3, 0);
        p.on_accepted(0);
        for r in [Request::Select(1), Request::Next, Request::Release] {
            assert_eq!(p.request(at(r, 1), true), Decision::RefusedEngaged, "{r:?}");
            assert_eq!(p.phase(), Phase::Paired { target: 0 });
        }
        // The same target is no switch, engaged or not.
        assert_eq!(p.request(at(Request::Select(0), 1), true), Decision::Stay);
    }

    #[test]
    fn a_busy_arm_leaves_the_master_unpaired_but_the_start_waits() {
        let mut p = Pairing::new(3, 0);
        assert_eq!(
            p.on_busy(),
            OnBusy::Wait,
            "the program's own arm is waited for"
        );
        assert_eq!(p.target(), Some(0));
        p.on_accepted(0);
        p.request(at(Request::Select(1), 10), false);
        assert_eq!(p.on_busy(), OnBusy::Unpair);
        assert_eq!(p.phase(), Phase::Unpaired);
        assert_eq!(p.on_accepted(20), None, "no late pairing");
        assert_eq!(p.phase(), Phase::Unpaired);
        // Unpaired: `next` counts from the last arm asked for, `release` does nothing.
        assert_eq!(p.request(at(Request::Release, 30), false), Decision::Stay);
        assert_eq!(
            p.request(at(Request::Next, 40), false),
            Decision::Switch { from: None, to: 2 }
        );
    }

    #[test]
    fn a_lost_session_reconnects_to_the_same_arm_and_waits() {
        let mut p = Pairing::new(2, 1);
        p.on_accepted(0);
        p.on_lost();
        assert_eq!(
            p.phase(),
            Phase::Connecting {
                target: 1,
                requested_at_ns: None
            }
        );
        assert_eq!(p.on_busy(), OnBusy::Wait);
    }

    #[test]
    fn next_cycles_and_release_unpairs() {
        let mut p = Pairing::new(3, 2);
        p.on_accepted(0);
        assert_eq!(
            p.request(at(Request::Next, 1), false),
            Decision::Switch {
                from: Some(2),
                to: 0
            }
        );
        p.on_accepted(2);
        assert_eq!(
            p.request(at(Request::Release, 3), false),
            Decision::Unpair { from: Some(0) }
        );
        assert_eq!(p.phase(), Phase::Unpaired);
        let mut one = Pairing::new(1, 0);
        one.on_accepted(0);
        assert_eq!(one.request(at(Request::Next, 1), false), Decision::Stay);
    }

    #[test]
    fn a_request_while_connecting_switches_without_a_release() {
        let mut p = Pairing::new(3, 0);
        // The start's slave does not answer; the operator asks for another arm.
        assert_eq!(
            p.request(at(Request::Select(1), 5), false),
            Decision::Switch { from: None, to: 1 }
        );
        assert_eq!(
            p.request(at(Request::Release, 6), false),
            Decision::Unpair { from: None }
        );
        assert_eq!(p.phase(), Phase::Unpaired);
    }

    #[test]
    fn lines_name_targets_by_robot_and_arm() {
        let t = targets();
        assert_eq!(
            parse_line("select r1/left", &t),
            Ok(Some(Request::Select(1)))
        );
        assert_eq!(parse_line("  next ", &t), Ok(Some(Request::Next)));
        assert_eq!(parse_line("release", &t), Ok(Some(Request::Release)));
        assert_eq!(parse_line("# comment", &t), Ok(None));
        assert_eq!(parse_line("", &t), Ok(None));
        let e = parse_line("select r9/left", &t).unwrap_err();
        assert!(e.contains("r0/left, r1/left, r2/left"), "{e}");
        assert!(parse_line("select", &t).is_err());
        assert!(parse_line("jump r1/left", &t).is_err());
    }

    #[test]
    fn events_are_one_line_of_key_values() {
        let e = PairingEvent::Ready {
            target: "r1/left".into(),
            ready_ms: Some(8.25),
        };
        assert_eq!(e.to_string(), "pairing ready target=r1/left ready_ms=8.250");
        let e = PairingEvent::Busy {
            target: "r0/left".into(),
            holder_zid: "a1b2".into(),
        };
        assert_eq!(e.to_string(), "pairing busy target=r0/left holder_zid=a1b2");
    }
}
