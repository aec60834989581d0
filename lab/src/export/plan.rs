//! What both passes of the export share: the items read out of a session's recordings (the
//! master's ticks, the arm's states, the commands, the slave's joint targets, each on the
//! master's clock), the lanes a recording's messages are read into, and the plan the survey
//! makes of a session (what it found of each recording, the clock offset, the episodes).
//!
//! Why a module of its own: the survey ([`super::session`]) makes the plan and reads the
//! merged streams ([`super::stream`]) to cut episodes and check sessions, and the streams
//! are opened from the plan and yield these items; with the vocabulary here, below both,
//! each of them reads only what stands under it.

use std::collections::BTreeMap;
use std::path::PathBuf;

use teleop_record::messages::{
    TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_FORCE, TOPIC_SLAVE_TICK, TOPIC_STATE,
};
use teleop_record::{RawMessage, RecordError};

use super::frames::EpisodeSpan;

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
    pub(crate) fn see(&mut self, newest_log_ns: u64, t_ns: u64) {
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
    pub(crate) fn see(&mut self, t_ns: u64) {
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

/// The kinds of messages a recording is read into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Lane {
    /// The master's device samples (log time: the servo tick's).
    Device = 0,
    /// The master's forces (log time: the servo tick's).
    Force = 1,
    /// States (time: the slave's send time, slave clock).
    State = 2,
    /// Commands (time: the master's send time).
    Command = 3,
    /// The slave's control ticks (log time, slave clock).
    SlaveTick = 4,
}

/// Lanes per recording.
pub(crate) const LANES: usize = 5;

impl Lane {
    /// Whether its times are on the slave's clock.
    pub(crate) fn slave_clock(self) -> bool {
        matches!(self, Lane::State | Lane::SlaveTick)
    }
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
