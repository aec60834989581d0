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
use std::collections::{BinaryHeap, VecDeque};
use std::path::{Path, PathBuf};

use teleop_protocol::stats::{clock_offset::ClockOffset, Exchange};
use teleop_record::messages::{
    EngagementName, EngagementRecord, TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_ENGAGEMENT, TOPIC_FORCE,
    TOPIC_SLAVE_TICK, TOPIC_STATE,
};
use teleop_record::RecordingStream;

use super::frames::{EpisodeSpan, SpanCutter, SLOT_NS};
use super::plan::{decode, Lane, LaneSurvey, SessionPlan, SourceSurvey, TickSurvey, LANES};
use super::stream::SessionStreams;

pub use super::plan::{ArmState, Cmd, JointTargets, Tick};
use super::{EpisodeRule, ExportError};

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
