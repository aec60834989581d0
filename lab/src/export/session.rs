//! One session read from its recordings and put on the master's clock.
//!
//! Why the master's clock: it is the operator's, the one the 1 kHz haptic channels are
//! sampled on, and the one every command is stamped with. Each program counts time from its
//! own start, so the slave's timestamps are brought over through the clock offset the master
//! estimates (`teleop_protocol::stats::clock_offset`: NTP-style, the quickest recent
//! exchange), fed here with the four timestamps of every state the master recorded. Without
//! a master recording the offset is the smallest `slave receive − master send` of the states'
//! echoes, which is the offset plus the quickest one-way delay: on loopback a fraction of a
//! millisecond.
//!
//! What each recording gives (the kind is told by its channels, not its name):
//! - the master's (`/teleop/device`): the 1 kHz ticks (device sample and force, one pair per
//!   servo tick), the commands as sent, the states as they arrived, the engagement changes;
//! - the slave's (`/teleop/slave/tick`): the commands as decoded, every state sent, and the
//!   joint targets of each control tick;
//! - the demo's observer: commands and states as a third peer saw them.
//!
//! Merged, the same state or command recorded twice is kept once (states by sequence and
//! send time, commands by sequence and send time); recordings that share neither are of two
//! sessions, and are refused unless each is to be an episode of its own.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use teleop_protocol::stats::{clock_offset::ClockOffset, Exchange};
use teleop_record::messages::{
    CommandRecord, DeviceRecord, EngagementName, EngagementRecord, ForceRecord, SlaveTickRecord,
    StateRecordOwned, TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_ENGAGEMENT, TOPIC_FORCE, TOPIC_SLAVE_TICK,
    TOPIC_STATE,
};
use teleop_record::{scan_recording, RawMessage, RecordError};

use super::ExportError;

/// One tick of the master's haptic loop (device sample and force of the same servo tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Servo time, ns (master clock).
    pub t_ns: u64,
    /// Force written to the stylus, device axes, N.
    pub force_n: [f64; 3],
    /// Raw device angles: the three actuators then the three gimbal joints, rad.
    pub stylus_rad: [f64; 6],
    /// Operator-present and clutch buttons.
    pub buttons: [bool; 2],
    /// The master's round-trip estimate, s.
    pub rtt_s: f64,
}

/// A state of the arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// When the slave sent it, ns (master clock, through the offset).
    pub t_ns: u64,
    /// Slave sequence number.
    pub seq: u64,
    /// Slave send time, ns (slave clock): with `seq`, what identifies it in any recording.
    pub slave_sent_ns: u64,
    /// Master send time of the command it answers, ns (master clock).
    pub echo_sent_ns: u64,
    /// Joint angles s0..w2, rad.
    pub q_rad: [f64; 7],
    /// End-effector position, slave base frame, m.
    pub ee_position_m: [f64; 3],
    /// End-effector orientation `[w, x, y, z]`.
    pub ee_orientation_wxyz: [f64; 4],
    /// The slave's mode was Engaged.
    pub engaged: bool,
}

/// A command of the master.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cmd {
    /// Master send time, ns (master clock).
    pub t_ns: u64,
    /// Sequence number.
    pub seq: u64,
    /// Target position, slave base frame, m.
    pub position_m: [f64; 3],
    /// Target orientation `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
    /// The stylus's DH joint angles as the master computed them, rad.
    pub omni_angles_rad: [f64; 6],
    /// Operator-present and clutch buttons.
    pub buttons: [bool; 2],
}

/// Joint targets the slave sent the arm in one control tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointTargets {
    /// Tick time, ns (master clock, through the offset).
    pub t_ns: u64,
    /// Targets s0..w2, rad.
    pub target_rad: [f64; 7],
}

/// A session on the master's clock, every list sorted by time.
#[derive(Debug, Clone, Default)]
pub struct Session {
    /// The 1 kHz ticks (a master recording only).
    pub ticks: Vec<Tick>,
    /// The arm's states.
    pub states: Vec<ArmState>,
    /// The commands.
    pub commands: Vec<Cmd>,
    /// The slave's joint targets, when a slave recording was given.
    pub joint_targets: Option<Vec<JointTargets>>,
    /// The master's engagement changes (time, engaged), when a master recording was given.
    pub engagement: Option<Vec<(u64, bool)>>,
    /// Slave clock minus master clock, ns.
    pub offset_ns: i64,
    /// Whether the offset comes from full exchanges (a master recording) or one-way echoes.
    pub offset_from_exchanges: bool,
    /// The recordings it was read from.
    pub recordings: Vec<PathBuf>,
    /// Those that ended without their footer (a killed program): read to their last chunk.
    pub truncated: Vec<PathBuf>,
    /// The arm, as LeRobot's `robot_type` (e.g. `baxter_left`).
    pub robot_type: String,
}

/// A state as one recording has it: when it was logged (its program's clock) and when the
/// slave received the command it answers (slave clock), with the state (its `t_ns` not yet
/// on the master's clock).
#[derive(Debug, Clone, Copy)]
struct RecordedState {
    log_ns: u64,
    slave_recv_ns: u64,
    state: ArmState,
}

impl From<(u64, StateRecordOwned)> for RecordedState {
    fn from((log_ns, s): (u64, StateRecordOwned)) -> Self {
        RecordedState {
            log_ns,
            slave_recv_ns: s.slave_recv_ns,
            state: ArmState {
                t_ns: 0,
                seq: s.seq,
                slave_sent_ns: s.slave_sent_ns,
                echo_sent_ns: s.echo_sent_ns,
                q_rad: s.q_rad,
                ee_position_m: s.ee_position_m,
                ee_orientation_wxyz: s.ee_orientation_wxyz,
                engaged: s.mode == "engaged",
            },
        }
    }
}

impl From<CommandRecord> for Cmd {
    fn from(c: CommandRecord) -> Self {
        Cmd {
            t_ns: c.sent_ns,
            seq: c.seq,
            position_m: c.position_m,
            orientation_wxyz: c.orientation_wxyz,
            omni_angles_rad: c.omni_angles_rad,
            buttons: [c.operator_present, c.clutch],
        }
    }
}

/// One recording's content in its own program's clock, decoded into compact samples as it
/// is read (a recording is never held as JSON).
#[derive(Debug, Default)]
struct Source {
    path: PathBuf,
    truncated: bool,
    metadata: BTreeMap<String, String>,
    device: Vec<(u64, DeviceRecord)>,
    forces: Vec<(u64, ForceRecord)>,
    commands: Vec<Cmd>,
    states: Vec<RecordedState>,
    slave_ticks: Vec<(u64, SlaveTickRecord)>,
    engagement: Vec<(u64, EngagementRecord)>,
}

impl Source {
    fn read(path: &Path) -> Result<Source, ExportError> {
        let mut s = Source {
            path: path.to_owned(),
            ..Source::default()
        };
        fn decode<T: serde::de::DeserializeOwned>(m: &RawMessage<'_>) -> Result<T, RecordError> {
            serde_json::from_slice(m.data).map_err(|e| RecordError::Decode {
                topic: m.topic.to_owned(),
                message: e.to_string(),
            })
        }
        let scan = scan_recording(path, |m| {
            let t = m.log_time_ns;
            match m.topic {
                TOPIC_DEVICE => s.device.push((t, decode(&m)?)),
                TOPIC_FORCE => s.forces.push((t, decode(&m)?)),
                TOPIC_COMMAND => s.commands.push(Cmd::from(decode::<CommandRecord>(&m)?)),
                TOPIC_STATE => s
                    .states
                    .push(RecordedState::from((t, decode::<StateRecordOwned>(&m)?))),
                TOPIC_SLAVE_TICK => s.slave_ticks.push((t, decode(&m)?)),
                TOPIC_ENGAGEMENT => s.engagement.push((t, decode(&m)?)),
                _ => {}
            }
            Ok(())
        })
        .map_err(|e| ExportError::from_record(path, e))?;
        s.truncated = scan.truncated;
        s.metadata = scan.metadata;
        if scan.messages == 0 {
            return Err(ExportError::Empty {
                path: path.to_owned(),
            });
        }
        if s.states.is_empty() {
            return Err(ExportError::NoStates {
                path: path.to_owned(),
            });
        }
        s.device.sort_by_key(|(t, _)| *t);
        s.forces.sort_by_key(|(t, _)| *t);
        s.states.sort_by_key(|r| r.log_ns);
        s.slave_ticks.sort_by_key(|(t, _)| *t);
        s.engagement.sort_by_key(|(t, _)| *t);
        // Growth leaves up to half of each list unused: give it back before the next file.
        s.device.shrink_to_fit();
        s.forces.shrink_to_fit();
        s.commands.shrink_to_fit();
        s.states.shrink_to_fit();
        s.slave_ticks.shrink_to_fit();
        Ok(s)
    }

    /// A master's recording: the one with the 1 kHz device channel.
    fn is_master(&self) -> bool {
        !self.device.is_empty()
    }

    fn state_keys(&self) -> HashSet<(u64, u64)> {
        self.states
            .iter()
            .map(|r| (r.state.seq, r.state.slave_sent_ns))
            .collect()
    }

    fn command_keys(&self) -> HashSet<(u64, u64)> {
        self.commands.iter().map(|c| (c.seq, c.t_ns)).collect()
    }

    /// The 1 kHz ticks: each device sample with the force of the same servo tick (both are
    /// stamped with the tick's time). A sample whose pair a full queue dropped is left out.
    fn ticks(&self) -> Vec<Tick> {
        let mut out = Vec::with_capacity(self.device.len());
        let mut f = self.forces.iter().peekable();
        for (t, d) in &self.device {
            while f.peek().is_some_and(|(tf, _)| tf < t) {
                f.next();
            }
            if let Some((tf, force)) = f.peek() {
                if tf == t {
                    out.push(Tick {
                        t_ns: *t,
                        force_n: force.force_n,
                        stylus_rad: [
                            d.joints_rad[0],
                            d.joints_rad[1],
                            d.joints_rad[2],
                            d.gimbal_rad[0],
                            d.gimbal_rad[1],
                            d.gimbal_rad[2],
                        ],
                        buttons: [d.button1, d.button2],
                        rtt_s: force.rtt_s,
                    });
                    f.next();
                }
            }
        }
        out
    }
}

/// Reads `paths` as the recordings of one session (any of a master's, a slave's and the
/// demo's observer's) and merges them on the master's clock.
pub fn read_session(paths: &[PathBuf]) -> Result<Session, ExportError> {
    let sources = paths
        .iter()
        .map(|p| Source::read(p))
        .collect::<Result<Vec<_>, _>>()?;
    merge(sources)
}

fn merge(sources: Vec<Source>) -> Result<Session, ExportError> {
    // One session: every recording shares a state or a command with the first.
    if let Some((first, rest)) = sources.split_first() {
        let (states, commands) = (first.state_keys(), first.command_keys());
        for s in rest {
            let shares = s.state_keys().iter().any(|k| states.contains(k))
                || s.command_keys().iter().any(|k| commands.contains(k));
            if !shares {
                return Err(ExportError::DifferentSessions {
                    first: first.path.clone(),
                    other: s.path.clone(),
                });
            }
        }
    }
    let masters: Vec<&Source> = sources.iter().filter(|s| s.is_master()).collect();
    if masters.len() > 1 {
        return Err(ExportError::TwoMasters {
            first: masters[0].path.clone(),
            other: masters[1].path.clone(),
        });
    }
    let (offset_ns, offset_from_exchanges) = match masters.first() {
        Some(m) => match exchange_offset(m) {
            Some(o) => (o, true),
            None => (one_way_offset(&sources), false),
        },
        None => (one_way_offset(&sources), false),
    };
    let to_master = |slave_ns: u64| (slave_ns as i128 - offset_ns as i128).max(0) as u64;

    let mut session = Session {
        offset_ns,
        offset_from_exchanges,
        recordings: sources.iter().map(|s| s.path.clone()).collect(),
        truncated: sources
            .iter()
            .filter(|s| s.truncated)
            .map(|s| s.path.clone())
            .collect(),
        robot_type: robot_type(&sources),
        ..Session::default()
    };
    if let Some(m) = masters.first() {
        session.ticks = m.ticks();
        session.engagement = Some(
            m.engagement
                .iter()
                .map(|(t, e)| (*t, e.engagement == EngagementName::Engaged))
                .collect(),
        );
    }
    // Each recording's samples move into the session and are freed as they go: the memory
    // an export needs is the session's, not twice it.
    let mut seen_states = HashSet::new();
    let mut seen_commands = HashSet::new();
    for s in sources {
        for r in s.states {
            if seen_states.insert((r.state.seq, r.state.slave_sent_ns)) {
                session.states.push(ArmState {
                    t_ns: to_master(r.state.slave_sent_ns),
                    ..r.state
                });
            }
        }
        for c in s.commands {
            if seen_commands.insert((c.seq, c.t_ns)) {
                session.commands.push(c);
            }
        }
        if !s.slave_ticks.is_empty() {
            let targets = session.joint_targets.get_or_insert_with(Vec::new);
            targets.extend(
                s.slave_ticks
                    .iter()
                    .filter(|(_, k)| k.has_target)
                    .map(|(t, k)| JointTargets {
                        t_ns: to_master(*t),
                        target_rad: k.target_rad,
                    }),
            );
        }
    }
    session.states.sort_by_key(|s| s.t_ns);
    session.commands.sort_by_key(|c| c.t_ns);
    if let Some(t) = &mut session.joint_targets {
        t.sort_by_key(|t| t.t_ns);
    }
    Ok(session)
}

/// The master's estimate over every exchange its states completed (sent, slave received,
/// slave sent, arrived), as the running master computes it.
fn exchange_offset(master: &Source) -> Option<i64> {
    let estimate = ClockOffset::default();
    for r in &master.states {
        estimate.observe(&Exchange {
            sent_ns: r.state.echo_sent_ns,
            peer_recv_ns: r.slave_recv_ns,
            peer_sent_ns: r.state.slave_sent_ns,
            recv_ns: r.log_ns,
        });
    }
    estimate.offset_ns()
}

/// Slave clock minus master clock from one-way echoes: the smallest `slave receive − master
/// send` over every recorded state (the offset plus the quickest forward delay).
fn one_way_offset(sources: &[Source]) -> i64 {
    sources
        .iter()
        .flat_map(|s| s.states.iter())
        .filter(|r| r.state.echo_sent_ns > 0 && r.slave_recv_ns > 0)
        .map(|r| r.slave_recv_ns as i64 - r.state.echo_sent_ns as i64)
        .min()
        .unwrap_or(0)
}

/// `baxter_<arm>` from the recordings' metadata (the observer and the slave name the arm),
/// `baxter` when none does.
fn robot_type(sources: &[Source]) -> String {
    let robot = sources
        .iter()
        .find_map(|s| s.metadata.get("robot").cloned())
        .unwrap_or_else(|| "baxter".into());
    let arm = sources.iter().find_map(|s| {
        ["side", "arm"]
            .iter()
            .filter_map(|k| s.metadata.get(*k))
            .find(|a| matches!(a.as_str(), "left" | "right"))
            .cloned()
    });
    match arm {
        Some(arm) => format!("{robot}_{arm}"),
        None => robot,
    }
}
