//! One session's recordings surveyed, and put on the master's clock.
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
//! Why a survey before the frames: that offset is the estimate over the whole session, and
//! the session's end (the master's last tick) and its episodes are known only at the end of
//! the recordings, so the export reads them twice and never holds them. The survey
//! ([`survey`], one recording at a time) keeps a few numbers per channel: how many messages,
//! the first and last time, and how far behind the file's newest log time a message can
//! come (its *lag*: a state is logged when it arrives, a drained queue lands in the file a
//! few milliseconds late). With the lag the second read ([`super::stream`]) merges the
//! recordings in time order exactly, holding only what the lag spans.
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

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, VecDeque};
use std::path::{Path, PathBuf};

use teleop_protocol::stats::{clock_offset::ClockOffset, Exchange};
use teleop_record::messages::{
    EngagementName, EngagementRecord, TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_ENGAGEMENT, TOPIC_FORCE,
    TOPIC_SLAVE_TICK, TOPIC_STATE,
};
use teleop_record::{RawMessage, RecordError, RecordingStream};

use super::frames::{EpisodeSpan, SpanCutter, SLOT_NS};
use super::stream::{Lane, SessionStreams, LANES};
use super::{EpisodeRule, ExportError};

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

/// What the survey keeps of one channel of one recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct LaneSurvey {
    /// Messages.
    pub count: u64,
    /// The largest `newest log time read so far − this message's time` over its messages,
    /// ns (both in the recording's raw clocks): once the file is read up to log time `L`,
    /// every message still to come has a time of at least `L − lag`.
    pub lag_ns: i128,
    /// The smallest and largest time, ns (raw clock).
    pub min_ns: u64,
    pub max_ns: u64,
    /// Whether the times came in order.
    pub sorted: bool,
}

impl Default for LaneSurvey {
    fn default() -> Self {
        LaneSurvey {
            count: 0,
            lag_ns: i128::MIN,
            min_ns: u64::MAX,
            max_ns: 0,
            sorted: true,
        }
    }
}

impl LaneSurvey {
    fn see(&mut self, newest_log_ns: u64, t_ns: u64) {
        if self.count > 0 && t_ns < self.max_ns {
            self.sorted = false;
        }
        self.count += 1;
        self.lag_ns = self
            .lag_ns
            .max(i128::from(newest_log_ns) - i128::from(t_ns));
        self.min_ns = self.min_ns.min(t_ns);
        self.max_ns = self.max_ns.max(t_ns);
    }
}

/// The 1 kHz ticks of a master recording: how many, the first and the last (master clock).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct TickSurvey {
    pub count: u64,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
}

impl TickSurvey {
    fn see(&mut self, t_ns: u64) {
        self.count += 1;
        self.first_ns = Some(self.first_ns.map_or(t_ns, |f| f.min(t_ns)));
        self.last_ns = Some(self.last_ns.map_or(t_ns, |l| l.max(t_ns)));
    }
}

/// One recording as the survey found it.
#[derive(Debug, Clone)]
pub(crate) struct SourceSurvey {
    pub path: PathBuf,
    pub truncated: bool,
    pub metadata: BTreeMap<String, String>,
    pub lanes: [LaneSurvey; LANES],
    pub ticks: TickSurvey,
    /// The master's offset estimate over its states' exchanges (a master recording).
    pub exchange_offset_ns: Option<i64>,
    /// The smallest `slave receive − master send` of its states.
    pub one_way_offset_ns: Option<i64>,
    /// The master's engagement changes (time, engaged), in time order.
    pub engagement: Vec<(u64, bool)>,
}

impl SourceSurvey {
    pub(crate) fn lane(&self, lane: Lane) -> &LaneSurvey {
        &self.lanes[lane as usize]
    }

    /// A master's recording: the one with the 1 kHz device channel.
    pub(crate) fn is_master(&self) -> bool {
        self.lane(Lane::Device).count > 0
    }
}

/// The fields of a state the survey needs.
#[derive(serde::Deserialize)]
struct StateTimes {
    slave_sent_ns: u64,
    echo_sent_ns: u64,
    slave_recv_ns: u64,
}

/// The field of a command the survey needs.
#[derive(serde::Deserialize)]
struct CommandTime {
    sent_ns: u64,
}

pub(crate) fn decode<T: serde::de::DeserializeOwned>(m: &RawMessage<'_>) -> Result<T, RecordError> {
    serde_json::from_slice(m.data).map_err(|e| RecordError::Decode {
        topic: m.topic.to_owned(),
        message: e.to_string(),
    })
}

/// The lane a topic feeds, if any.
pub(crate) fn lane_of(topic: &str) -> Option<Lane> {
    Some(match topic {
        TOPIC_DEVICE => Lane::Device,
        TOPIC_FORCE => Lane::Force,
        TOPIC_STATE => Lane::State,
        TOPIC_COMMAND => Lane::Command,
        TOPIC_SLAVE_TICK => Lane::SlaveTick,
        _ => return None,
    })
}

/// The device samples and forces of one servo tick share its time; both channels are in
/// time order (one producer each), so a join of the two as they come needs only what one
/// runs ahead of the other (a drained queue).
#[derive(Debug, Default)]
struct TickJoin {
    device: VecDeque<u64>,
    force: VecDeque<u64>,
    ticks: TickSurvey,
}

impl TickJoin {
    fn settle(&mut self) {
        while let (Some(&d), Some(&f)) = (self.device.front(), self.force.front()) {
            if d == f {
                self.ticks.see(d);
                self.device.pop_front();
                self.force.pop_front();
            } else if f < d {
                self.force.pop_front();
            } else {
                self.device.pop_front();
            }
        }
    }
}

/// How far apart in log time two of the master's states may come out of order and still be
/// fed to the offset estimate in order (the servo thread records them as they arrive, so in
/// practice they never are).
const EXCHANGE_REORDER_NS: u64 = 1_000_000_000;

/// Reads one recording through once, keeping the survey's numbers.
pub(crate) fn survey(path: &Path) -> Result<SourceSurvey, ExportError> {
    let rec = |e| ExportError::from_record(path, e);
    let mut stream = RecordingStream::open(path).map_err(rec)?;
    let mut lanes = [LaneSurvey::default(); LANES];
    let mut join = TickJoin::default();
    let estimate = ClockOffset::default();
    let mut exchanges: BinaryHeap<Reverse<(u64, u64, [u64; 3])>> = BinaryHeap::new();
    let mut one_way: Option<i64> = None;
    let mut engagement: Vec<(u64, bool)> = Vec::new();
    let mut newest = 0u64;
    let mut n = 0u64;
    let feed = |(recv_ns, _, [sent_ns, peer_recv_ns, peer_sent_ns]): (u64, u64, [u64; 3])| {
        estimate.observe(&Exchange {
            sent_ns,
            peer_recv_ns,
            peer_sent_ns,
            recv_ns,
        });
    };
    while let Some(m) = stream.next_message().map_err(rec)? {
        let log = m.log_time_ns;
        newest = newest.max(log);
        match m.topic {
            TOPIC_DEVICE => {
                lanes[Lane::Device as usize].see(newest, log);
                join.device.push_back(log);
                join.settle();
            }
            TOPIC_FORCE => {
                lanes[Lane::Force as usize].see(newest, log);
                join.force.push_back(log);
                join.settle();
            }
            TOPIC_STATE => {
                let s: StateTimes = decode(&m).map_err(rec)?;
                lanes[Lane::State as usize].see(newest, s.slave_sent_ns);
                if s.echo_sent_ns > 0 && s.slave_recv_ns > 0 {
                    let d = s.slave_recv_ns as i64 - s.echo_sent_ns as i64;
                    one_way = Some(one_way.map_or(d, |o| o.min(d)));
                }
                exchanges.push(Reverse((
                    log,
                    n,
                    [s.echo_sent_ns, s.slave_recv_ns, s.slave_sent_ns],
                )));
                n += 1;
                while let Some(Reverse(top)) = exchanges.peek() {
                    if top.0 + EXCHANGE_REORDER_NS >= newest {
                        break;
                    }
                    let Reverse(e) = exchanges.pop().expect("peeked");
                    feed(e);
                }
            }
            TOPIC_COMMAND => {
                let c: CommandTime = decode(&m).map_err(rec)?;
                lanes[Lane::Command as usize].see(newest, c.sent_ns);
            }
            TOPIC_SLAVE_TICK => lanes[Lane::SlaveTick as usize].see(newest, log),
            TOPIC_ENGAGEMENT => {
                let e: EngagementRecord = decode(&m).map_err(rec)?;
                engagement.push((log, e.engagement == EngagementName::Engaged));
            }
            _ => {}
        }
    }
    if stream.messages() == 0 {
        return Err(ExportError::Empty {
            path: path.to_owned(),
        });
    }
    if lanes[Lane::State as usize].count == 0 {
        return Err(ExportError::NoStates {
            path: path.to_owned(),
        });
    }
    while let Some(Reverse(e)) = exchanges.pop() {
        feed(e);
    }
    engagement.sort_by_key(|c| c.0);
    let mut s = SourceSurvey {
        path: path.to_owned(),
        truncated: stream.truncated(),
        metadata: stream.metadata().clone(),
        lanes,
        ticks: join.ticks,
        exchange_offset_ns: None,
        one_way_offset_ns: one_way,
        engagement,
    };
    if s.is_master() {
        s.exchange_offset_ns = estimate.offset_ns();
        let (d, f) = (s.lane(Lane::Device), s.lane(Lane::Force));
        if !d.sorted || !f.sorted {
            // Out of order (no recorder writes them so): pair them in time order instead.
            s.ticks = SessionStreams::count_ticks(&s)?;
        }
    }
    Ok(s)
}

/// A session: its recordings surveyed, its clock offset, and its episodes.
#[derive(Debug, Clone)]
pub(crate) struct SessionPlan {
    pub sources: Vec<SourceSurvey>,
    /// Which of them is the master's.
    pub master: Option<usize>,
    /// Slave clock minus master clock, ns.
    pub offset_ns: i64,
    /// Whether the offset comes from full exchanges (a master recording) or one-way echoes.
    pub offset_from_exchanges: bool,
    /// The master's engagement changes, when a master recording was given.
    pub engagement: Option<Vec<(u64, bool)>>,
    /// The episodes.
    pub spans: Vec<EpisodeSpan>,
    /// The arm, as LeRobot's `robot_type` (e.g. `baxter_left`).
    pub robot_type: String,
    /// Whether its recordings are known to be of one session.
    pub sessions_checked: bool,
}

impl SessionPlan {
    /// The recordings it was read from.
    pub(crate) fn recordings(&self) -> Vec<PathBuf> {
        self.sources.iter().map(|s| s.path.clone()).collect()
    }

    /// Those that ended without their footer (a killed program): read to their last chunk.
    pub(crate) fn truncated(&self) -> Vec<PathBuf> {
        self.sources
            .iter()
            .filter(|s| s.truncated)
            .map(|s| s.path.clone())
            .collect()
    }

    /// The master's 1 kHz ticks are there.
    pub(crate) fn has_ticks(&self) -> bool {
        self.master.is_some_and(|m| self.sources[m].ticks.count > 0)
    }

    /// The slave's joint targets are there.
    pub(crate) fn has_joint_targets(&self) -> bool {
        self.sources
            .iter()
            .any(|s| s.lane(Lane::SlaveTick).count > 0)
    }

    /// A slave time on the master's clock.
    pub(crate) fn to_master(&self, slave_ns: u64) -> u64 {
        to_master(slave_ns, self.offset_ns)
    }
}

/// A slave time on the master's clock, through `offset_ns` (slave minus master).
pub(crate) fn to_master(slave_ns: u64, offset_ns: i64) -> u64 {
    (i128::from(slave_ns) - i128::from(offset_ns)).clamp(0, i128::from(u64::MAX)) as u64
}

/// Surveys `paths` as the recordings of one session (any of a master's, a slave's and the
/// demo's observer's), checks that they are one, and cuts its episodes.
pub(crate) fn plan(paths: &[PathBuf], rule: EpisodeRule) -> Result<SessionPlan, ExportError> {
    // One thread a recording: the surveys are independent, and each holds little.
    let sources = std::thread::scope(|scope| {
        let surveys: Vec<_> = paths.iter().map(|p| scope.spawn(|| survey(p))).collect();
        surveys
            .into_iter()
            .map(|h| h.join().expect("a survey does not panic"))
            .collect::<Result<Vec<_>, _>>()
    })?;
    let masters: Vec<usize> = (0..sources.len())
        .filter(|&i| sources[i].is_master())
        .collect();
    let master = masters.first().copied();
    let (offset_ns, offset_from_exchanges) =
        match master.and_then(|m| sources[m].exchange_offset_ns) {
            Some(o) => (o, true),
            None => (
                sources
                    .iter()
                    .filter_map(|s| s.one_way_offset_ns)
                    .min()
                    .unwrap_or(0),
                false,
            ),
        };
    let mut plan = SessionPlan {
        sessions_checked: sources.len() <= 1,
        robot_type: robot_type(&sources),
        engagement: master.map(|m| sources[m].engagement.clone()),
        sources,
        master,
        offset_ns,
        offset_from_exchanges,
        spans: Vec::new(),
    };
    let end_ns = end_ns(&plan);
    // Whether the recordings are of one session is seen in their merged states and
    // commands: here, when the slave's mode cuts the episodes (that read is needed anyway)
    // or when the recordings are to be refused anyway; otherwise the frames' own merge
    // sees it as it goes ([`check_sessions`]).
    let by_states = rule == EpisodeRule::Engagement && plan.engagement.is_none();
    let mut cutter = SpanCutter::default();
    if by_states || (plan.sources.len() > 1 && masters.len() > 1) {
        let shared = SessionStreams::merge_states(&plan, |s| {
            if by_states {
                cutter.change(s.t_ns, s.engaged);
            }
        })?;
        refuse_different(&plan, &shared)?;
        plan.sessions_checked = true;
    }
    if masters.len() > 1 {
        return Err(ExportError::TwoMasters {
            first: plan.sources[masters[0]].path.clone(),
            other: plan.sources[masters[1]].path.clone(),
        });
    }
    plan.spans = match (rule, &plan.engagement) {
        (EpisodeRule::Recording, _) => {
            // From the first instant at which there is both a state and a command (a tick too,
            // when there are ticks): every frame has something to observe.
            let first = |lane: Lane| {
                plan.sources
                    .iter()
                    .map(|s| s.lane(lane))
                    .filter(|l| l.count > 0)
                    .map(|l| l.min_ns)
                    .min()
            };
            let start_ns = [
                first(Lane::State).map(|t| plan.to_master(t)),
                first(Lane::Command),
                plan.master.and_then(|m| plan.sources[m].ticks.first_ns),
            ]
            .into_iter()
            .flatten()
            .max()
            .unwrap_or(0);
            vec![EpisodeSpan { start_ns, end_ns }]
                .into_iter()
                .filter(|s| s.end_ns > s.start_ns)
                .collect()
        }
        (EpisodeRule::Engagement, Some(changes)) => {
            let mut cutter = SpanCutter::default();
            changes.iter().for_each(|&(t, e)| cutter.change(t, e));
            cutter.finish(end_ns)
        }
        (EpisodeRule::Engagement, None) => cutter.finish(end_ns),
    };
    Ok(plan)
}

/// Refuses recordings of which one shares no state or command with the first.
fn refuse_different(plan: &SessionPlan, shared: &[bool]) -> Result<(), ExportError> {
    match (1..plan.sources.len()).find(|&i| !shared[i]) {
        Some(other) => Err(ExportError::DifferentSessions {
            first: plan.sources[0].path.clone(),
            other: plan.sources[other].path.clone(),
        }),
        None => Ok(()),
    }
}

/// Checks that the recordings of `plan` are of one session, unless already known: by what
/// a merge saw shared (`shared`, the frames' merge, which may have ended early), else by a
/// merge of all their states and commands.
pub(crate) fn check_sessions(
    plan: &SessionPlan,
    shared: Option<&[bool]>,
) -> Result<(), ExportError> {
    if plan.sessions_checked || shared.is_some_and(|s| s.iter().all(|x| *x)) {
        return Ok(());
    }
    let shared = SessionStreams::merge_states(plan, |_| {})?;
    refuse_different(plan, &shared)
}

/// The session's end on the master's clock. With a master's recording it ends with the
/// master's last tick (states a slave or an observer recorded after the operator left are
/// not part of it); without, with the last state or command.
fn end_ns(plan: &SessionPlan) -> u64 {
    if let Some(last) = plan.master.and_then(|m| plan.sources[m].ticks.last_ns) {
        return last + SLOT_NS;
    }
    let last = |lane: Lane| {
        plan.sources
            .iter()
            .map(|s| s.lane(lane))
            .filter(|l| l.count > 0)
            .map(|l| l.max_ns)
            .max()
    };
    [
        last(Lane::State).map(|t| plan.to_master(t) + 1),
        last(Lane::Command).map(|t| t + 1),
    ]
    .into_iter()
    .flatten()
    .max()
    .unwrap_or(0)
}

/// `baxter_<arm>` from the recordings' metadata (the observer and the slave name the arm),
/// `baxter` when none does.
fn robot_type(sources: &[SourceSurvey]) -> String {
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
