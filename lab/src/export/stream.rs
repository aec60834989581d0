//! The recordings of a session read as streams and merged in time order on the master's
//! clock, so that the export holds what the next frames need and nothing of the rest.
//!
//! Why this is exact without sorting whole recordings: each recording is read on demand
//! ([`teleop_record::RecordingStream`]), its messages go into one *lane* per kind (ticks'
//! device samples and forces, states, commands, the slave's ticks), and a lane hands its
//! messages out in time order through a small heap. The survey measured each lane's lag
//! (how far behind the file's newest log time a message can come: a state logged on
//! arrival, a queue drained a few milliseconds late), so once the file is read to log time
//! `L`, every message still to come has a time of at least `L − lag`: what the heap holds
//! below that is final. A lane whose messages are all read needs no more reading, so a
//! channel that ends early never makes the reader run to the end of the file. What is held
//! at once is what the lags and the readers' distance from each other span (a few hundred
//! milliseconds of messages on a slow link), whatever the session's length.
//!
//! Several recordings of one session are merged lane by lane (the smallest time first); a
//! state or command recorded by two of them comes out once, and which recordings shared one
//! is noted, so recordings of two sessions are told apart. The frames read the merged
//! streams through [`Fan`] cursors: each asks for "the latest item at or before `t`" with `t`
//! rising, and two cursors can read one stream at their own pace (the frame's command at
//! its instant, and the command of every tick for its stylus position).

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::path::PathBuf;

use teleop_record::messages::{
    CommandRecord, DeviceRecord, ForceRecord, SlaveTickRecord, StateRecordOwned,
};
use teleop_record::RecordingStream;

use super::plan::{
    decode, lane_of, to_master, ArmState, Cmd, JointTargets, Lane, LaneSurvey, SessionPlan,
    SourceSurvey, Tick, TickSurvey, LANES,
};
use super::ExportError;

/// An item in a lane's heap: ordered by time, then by the order it was read.
#[derive(Debug)]
struct Keyed<T> {
    t_ns: u64,
    order: u64,
    item: T,
}

impl<T> PartialEq for Keyed<T> {
    fn eq(&self, other: &Self) -> bool {
        (self.t_ns, self.order) == (other.t_ns, other.order)
    }
}
impl<T> Eq for Keyed<T> {}
impl<T> PartialOrd for Keyed<T> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<T> Ord for Keyed<T> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.t_ns, self.order).cmp(&(other.t_ns, other.order))
    }
}

type Heap<T> = BinaryHeap<Reverse<Keyed<T>>>;

/// A device sample: the raw angles and the buttons.
type DeviceSample = ([f64; 6], [bool; 2]);
/// A force and the round trip the master estimated at that tick.
type ForceSample = ([f64; 3], f64);

/// One recording read on demand into its lanes.
struct SourceReader {
    path: PathBuf,
    stream: RecordingStream,
    offset_ns: i64,
    survey: [LaneSurvey; LANES],
    enabled: [bool; LANES],
    /// Messages of each lane read so far (enabled or not).
    read: [u64; LANES],
    /// The newest log time read (raw clock of the recording).
    newest_log_ns: Option<u64>,
    eof: bool,
    order: u64,
    device: Heap<DeviceSample>,
    force: Heap<ForceSample>,
    states: Heap<ArmState>,
    commands: Heap<Cmd>,
    targets: Heap<Option<[f64; 7]>>,
}

impl std::fmt::Debug for SourceReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SourceReader")
            .field("path", &self.path)
            .field("read", &self.read)
            .finish_non_exhaustive()
    }
}

impl SourceReader {
    fn open(
        survey: &SourceSurvey,
        offset_ns: i64,
        enabled: [bool; LANES],
    ) -> Result<SourceReader, ExportError> {
        let stream = RecordingStream::open(&survey.path)
            .map_err(|e| ExportError::from_record(&survey.path, e))?;
        Ok(SourceReader {
            path: survey.path.clone(),
            stream,
            offset_ns,
            survey: survey.lanes,
            enabled,
            read: [0; LANES],
            newest_log_ns: None,
            eof: false,
            order: 0,
            device: BinaryHeap::new(),
            force: BinaryHeap::new(),
            states: BinaryHeap::new(),
            commands: BinaryHeap::new(),
            targets: BinaryHeap::new(),
        })
    }

    fn master_ns(&self, lane: Lane, raw_ns: u64) -> u64 {
        if lane.slave_clock() {
            to_master(raw_ns, self.offset_ns)
        } else {
            raw_ns
        }
    }

    /// Every message of `lane` still to come has at least this time (master clock).
    fn watermark_ns(&self, lane: Lane) -> u64 {
        let l = lane as usize;
        let s = &self.survey[l];
        if self.eof || self.read[l] >= s.count {
            return u64::MAX;
        }
        let mut raw = i128::from(s.min_ns);
        if let Some(newest) = self.newest_log_ns {
            raw = raw.max(i128::from(newest) - s.lag_ns);
        }
        let raw = raw.clamp(0, i128::from(u64::MAX)) as u64;
        self.master_ns(lane, raw)
    }

    fn top_ns(&self, lane: Lane) -> Option<u64> {
        fn top<T>(h: &Heap<T>) -> Option<u64> {
            h.peek().map(|Reverse(k)| k.t_ns)
        }
        match lane {
            Lane::Device => top(&self.device),
            Lane::Force => top(&self.force),
            Lane::State => top(&self.states),
            Lane::Command => top(&self.commands),
            Lane::SlaveTick => top(&self.targets),
        }
    }

    /// Reads one message into its lane; false at the end of the file.
    fn pull(&mut self) -> Result<bool, ExportError> {
        let rec = |path: &PathBuf, e| ExportError::from_record(path, e);
        let Some(m) = self.stream.next_message().map_err(|e| rec(&self.path, e))? else {
            self.eof = true;
            return Ok(false);
        };
        let log = m.log_time_ns;
        self.newest_log_ns = Some(self.newest_log_ns.map_or(log, |n| n.max(log)));
        let Some(lane) = lane_of(m.topic) else {
            return Ok(true);
        };
        self.read[lane as usize] += 1;
        if !self.enabled[lane as usize] {
            return Ok(true);
        }
        let order = self.order;
        self.order += 1;
        let offset = self.offset_ns;
        match lane {
            Lane::Device => {
                let d: DeviceRecord = decode(&m).map_err(|e| rec(&self.path, e))?;
                let item = (
                    [
                        d.joints_rad[0],
                        d.joints_rad[1],
                        d.joints_rad[2],
                        d.gimbal_rad[0],
                        d.gimbal_rad[1],
                        d.gimbal_rad[2],
                    ],
                    [d.button1, d.button2],
                );
                self.device.push(Reverse(Keyed {
                    t_ns: log,
                    order,
                    item,
                }));
            }
            Lane::Force => {
                let f: ForceRecord = decode(&m).map_err(|e| rec(&self.path, e))?;
                self.force.push(Reverse(Keyed {
                    t_ns: log,
                    order,
                    item: (f.force_n, f.rtt_s),
                }));
            }
            Lane::State => {
                let s: StateRecordOwned = decode(&m).map_err(|e| rec(&self.path, e))?;
                let t_ns = to_master(s.slave_sent_ns, offset);
                let item = ArmState {
                    t_ns,
                    seq: s.seq,
                    slave_sent_ns: s.slave_sent_ns,
                    echo_sent_ns: s.echo_sent_ns,
                    q_rad: s.q_rad,
                    ee_position_m: s.ee_position_m,
                    ee_orientation_wxyz: s.ee_orientation_wxyz,
                    engaged: s.mode == "engaged",
                };
                self.states.push(Reverse(Keyed { t_ns, order, item }));
            }
            Lane::Command => {
                let c: CommandRecord = decode(&m).map_err(|e| rec(&self.path, e))?;
                let item = Cmd {
                    t_ns: c.sent_ns,
                    seq: c.seq,
                    position_m: c.position_m,
                    orientation_wxyz: c.orientation_wxyz,
                    omni_angles_rad: c.omni_angles_rad,
                    buttons: [c.operator_present, c.clutch],
                };
                self.commands.push(Reverse(Keyed {
                    t_ns: c.sent_ns,
                    order,
                    item,
                }));
            }
            Lane::SlaveTick => {
                let k: SlaveTickRecord = decode(&m).map_err(|e| rec(&self.path, e))?;
                self.targets.push(Reverse(Keyed {
                    t_ns: to_master(log, offset),
                    order,
                    item: k.has_target.then_some(k.target_rad),
                }));
            }
        }
        Ok(true)
    }

    /// The time of the lane's next item in time order, reading the file as far as it takes
    /// to know it; `None` when the lane has no more.
    fn ready(&mut self, lane: Lane) -> Result<Option<u64>, ExportError> {
        loop {
            let top = self.top_ns(lane);
            match top {
                Some(t) if t <= self.watermark_ns(lane) => return Ok(Some(t)),
                _ if self.watermark_ns(lane) == u64::MAX => return Ok(top),
                _ => {
                    self.pull()?;
                }
            }
        }
    }
}

/// Pops the top of a heap (the caller made it ready).
fn pop<T>(h: &mut Heap<T>) -> T {
    h.pop().expect("a ready lane has an item").0.item
}

fn peek<T>(h: &Heap<T>) -> &T {
    &h.peek().expect("a ready lane has an item").0.item
}

/// The recordings of one session, merged.
#[derive(Debug)]
pub(crate) struct SessionStreams {
    sources: Vec<SourceReader>,
    master: Option<usize>,
    /// The last state and command handed out (time, sequence, slave send time) and the
    /// recordings that had it.
    last_state: Option<((u64, u64, u64), Vec<usize>)>,
    last_command: Option<((u64, u64), Vec<usize>)>,
    /// Whether each recording shared a state or a command with the first.
    pub(crate) shared: Vec<bool>,
}

impl SessionStreams {
    fn open(plan: &SessionPlan, lanes: [bool; LANES]) -> Result<SessionStreams, ExportError> {
        let sources = plan
            .sources
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let mut enabled = lanes;
                // Ticks from the master only.
                if Some(i) != plan.master {
                    enabled[Lane::Device as usize] = false;
                    enabled[Lane::Force as usize] = false;
                }
                SourceReader::open(s, plan.offset_ns, enabled)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut shared = vec![false; sources.len()];
        if let Some(first) = shared.first_mut() {
            *first = true;
        }
        Ok(SessionStreams {
            sources,
            master: plan.master,
            last_state: None,
            last_command: None,
            shared,
        })
    }

    /// The streams the frames read: ticks when `haptics`, states, commands, and the joint
    /// targets when `joint_targets`.
    pub(crate) fn for_frames(
        plan: &SessionPlan,
        haptics: bool,
        joint_targets: bool,
    ) -> Result<SessionStreams, ExportError> {
        SessionStreams::open(plan, [haptics, haptics, true, true, joint_targets])
    }

    /// Reads the merged states and commands of the whole session, handing each state to
    /// `visit` in time order; returns, per recording, whether it shared a state or a command
    /// with the first.
    pub(crate) fn merge_states(
        plan: &SessionPlan,
        mut visit: impl FnMut(&ArmState),
    ) -> Result<Vec<bool>, ExportError> {
        let mut s = SessionStreams::open(plan, [false, false, true, true, false])?;
        // States and commands in step, so neither lane waits long for the other.
        let (mut state, mut command) = (s.next_state()?, s.next_command()?);
        while state.is_some() || command.is_some() {
            match (state, command) {
                (Some(st), Some(c)) if c.t_ns < st.t_ns => command = s.next_command()?,
                (Some(st), _) => {
                    visit(&st);
                    state = s.next_state()?;
                }
                (None, Some(_)) => command = s.next_command()?,
                (None, None) => unreachable!(),
            }
        }
        Ok(s.shared)
    }

    /// Counts the master's ticks by pairing its device samples and forces in time order.
    pub(crate) fn count_ticks(master: &SourceSurvey) -> Result<TickSurvey, ExportError> {
        let plan = SessionPlan {
            sources: vec![master.clone()],
            master: Some(0),
            offset_ns: 0,
            offset_from_exchanges: false,
            engagement: None,
            spans: Vec::new(),
            robot_type: String::new(),
            sessions_checked: true,
        };
        let mut s = SessionStreams::open(&plan, [true, true, false, false, false])?;
        let mut ticks = TickSurvey::default();
        while let Some(t) = s.next_tick()? {
            ticks.count += 1;
            ticks.first_ns.get_or_insert(t.t_ns);
            ticks.last_ns = Some(t.t_ns);
        }
        Ok(ticks)
    }

    /// Notes that the recordings in `group` had one state or command.
    fn note_shared(shared: &mut [bool], group: &[usize]) {
        if group.contains(&0) {
            group.iter().for_each(|&i| shared[i] = true);
        }
    }

    /// The next state of the session, in time order, each once.
    pub(crate) fn next_state(&mut self) -> Result<Option<ArmState>, ExportError> {
        loop {
            let mut best: Option<((u64, u64, u64), usize)> = None;
            for (i, src) in self.sources.iter_mut().enumerate() {
                if src.ready(Lane::State)?.is_some() {
                    let s = peek(&src.states);
                    let key = (s.t_ns, s.seq, s.slave_sent_ns);
                    if best.is_none_or(|(b, _)| key < b) {
                        best = Some((key, i));
                    }
                }
            }
            let Some((key, i)) = best else {
                return Ok(None);
            };
            let state = pop(&mut self.sources[i].states);
            match &mut self.last_state {
                Some((last, group)) if *last == key => {
                    group.push(i);
                    Self::note_shared(&mut self.shared, group);
                }
                _ => {
                    self.last_state = Some((key, vec![i]));
                    return Ok(Some(state));
                }
            }
        }
    }

    /// The next command of the session, in time order, each once.
    pub(crate) fn next_command(&mut self) -> Result<Option<Cmd>, ExportError> {
        loop {
            let mut best: Option<((u64, u64), usize)> = None;
            for (i, src) in self.sources.iter_mut().enumerate() {
                if src.ready(Lane::Command)?.is_some() {
                    let c = peek(&src.commands);
                    let key = (c.t_ns, c.seq);
                    if best.is_none_or(|(b, _)| key < b) {
                        best = Some((key, i));
                    }
                }
            }
            let Some((key, i)) = best else {
                return Ok(None);
            };
            let command = pop(&mut self.sources[i].commands);
            match &mut self.last_command {
                Some((last, group)) if *last == key => {
                    group.push(i);
                    Self::note_shared(&mut self.shared, group);
                }
                _ => {
                    self.last_command = Some((key, vec![i]));
                    return Ok(Some(command));
                }
            }
        }
    }

    /// The next joint targets of the session's slave ticks, in time order.
    pub(crate) fn next_targets(&mut self) -> Result<Option<JointTargets>, ExportError> {
        loop {
            let mut best: Option<(u64, usize)> = None;
            for (i, src) in self.sources.iter_mut().enumerate() {
                if let Some(t) = src.ready(Lane::SlaveTick)? {
                    if best.is_none_or(|(b, _)| t < b) {
                        best = Some((t, i));
                    }
                }
            }
            let Some((t_ns, i)) = best else {
                return Ok(None);
            };
            if let Some(target_rad) = pop(&mut self.sources[i].targets) {
                return Ok(Some(JointTargets { t_ns, target_rad }));
            }
        }
    }

    /// The next tick of the master: each device sample with the force of the same servo
    /// tick (both are stamped with the tick's time). A sample whose pair a full queue
    /// dropped is left out.
    pub(crate) fn next_tick(&mut self) -> Result<Option<Tick>, ExportError> {
        let Some(m) = self.master else {
            return Ok(None);
        };
        let src = &mut self.sources[m];
        loop {
            let Some(t_ns) = src.ready(Lane::Device)? else {
                return Ok(None);
            };
            while src.ready(Lane::Force)?.is_some_and(|tf| tf < t_ns) {
                pop(&mut src.force);
            }
            let (stylus_rad, buttons) = pop(&mut src.device);
            if src.ready(Lane::Force)? == Some(t_ns) {
                let (force_n, rtt_s) = pop(&mut src.force);
                return Ok(Some(Tick {
                    t_ns,
                    force_n,
                    stylus_rad,
                    buttons,
                    rtt_s,
                }));
            }
        }
    }
}

/// An item with a time on the master's clock.
pub(crate) trait Timed: Clone {
    /// Its time, ns.
    fn t_ns(&self) -> u64;
}

impl Timed for ArmState {
    fn t_ns(&self) -> u64 {
        self.t_ns
    }
}
impl Timed for Cmd {
    fn t_ns(&self) -> u64 {
        self.t_ns
    }
}
impl Timed for JointTargets {
    fn t_ns(&self) -> u64 {
        self.t_ns
    }
}

/// Cursors over one time-ordered stream, each asking for the latest item at or before a
/// time that rises (or goes back no further than the floor: a new episode may start a few
/// milliseconds before the last frame of the one before ended). The stream's items are
/// held from the latest at or before the floor, and from the slowest cursor's, to the
/// fastest cursor's.
#[derive(Debug)]
pub(crate) struct Fan<T> {
    buf: VecDeque<T>,
    /// Index in the stream of `buf[0]`.
    base: u64,
    /// Per cursor: the index of the item after its latest.
    next: Vec<u64>,
    floor_ns: u64,
    done: bool,
}

impl<T: Timed> Fan<T> {
    /// `cursors` cursors at the stream's start.
    pub(crate) fn new(cursors: usize) -> Fan<T> {
        Fan {
            buf: VecDeque::new(),
            base: 0,
            next: vec![0; cursors],
            floor_ns: 0,
            done: false,
        }
    }

    /// No cursor asks for a time before `t_ns` from now on.
    pub(crate) fn set_floor(&mut self, t_ns: u64) {
        self.floor_ns = self.floor_ns.max(t_ns);
        self.trim();
    }

    fn trim(&mut self) {
        let slowest = self.next.iter().copied().min().unwrap_or(0);
        // The front goes when every cursor's latest is after it and the item after it is
        // still at or before the floor (so the latest at the floor stays).
        while self.base + 1 < slowest && self.buf.get(1).is_some_and(|x| x.t_ns() <= self.floor_ns)
        {
            self.buf.pop_front();
            self.base += 1;
        }
    }

    /// The item at index `i` of the stream, pulling as needed; `None` past its end.
    fn item(
        &mut self,
        i: u64,
        pull: &mut dyn FnMut() -> Result<Option<T>, ExportError>,
    ) -> Result<Option<&T>, ExportError> {
        while !self.done && i >= self.base + self.buf.len() as u64 {
            match pull()? {
                Some(x) => self.buf.push_back(x),
                None => self.done = true,
            }
        }
        Ok(self.buf.get((i - self.base) as usize))
    }

    /// Cursor `c`'s latest item at or before `t_ns`: any time at or after its last, or back
    /// to the floor.
    pub(crate) fn latest_at(
        &mut self,
        c: usize,
        t_ns: u64,
        pull: &mut dyn FnMut() -> Result<Option<T>, ExportError>,
    ) -> Result<Option<T>, ExportError> {
        while self.next[c] > self.base
            && self.buf[(self.next[c] - 1 - self.base) as usize].t_ns() > t_ns
        {
            // Going back is safe to the floor only (what is before it may be gone).
            debug_assert!(
                t_ns >= self.floor_ns,
                "{t_ns} before the floor {}",
                self.floor_ns
            );
            self.next[c] -= 1;
        }
        while let Some(x) = self.item(self.next[c], pull)? {
            if x.t_ns() > t_ns {
                break;
            }
            self.next[c] += 1;
        }
        let latest = (self.next[c] > self.base)
            .then(|| self.buf[(self.next[c] - 1 - self.base) as usize].clone());
        self.trim();
        Ok(latest)
    }

    /// Cursor `c`'s next item (the stream's first, before any is passed).
    pub(crate) fn upcoming(
        &mut self,
        c: usize,
        pull: &mut dyn FnMut() -> Result<Option<T>, ExportError>,
    ) -> Result<Option<T>, ExportError> {
        Ok(self.item(self.next[c], pull)?.cloned())
    }

    #[cfg(test)]
    pub(crate) fn held(&self) -> usize {
        self.buf.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    impl Timed for u64 {
        fn t_ns(&self) -> u64 {
            *self
        }
    }

    #[test]
    fn two_cursors_read_one_stream_holding_only_what_lies_between_them() {
        let mut next = 0u64;
        let mut pull = || -> Result<Option<u64>, ExportError> {
            next += 10;
            Ok((next <= 100_000).then_some(next))
        };
        let mut fan = Fan::<u64>::new(2);
        let mut most = 0;
        for t in (35..100_000).step_by(7) {
            // Cursor 1 reads 35 ns behind cursor 0.
            fan.set_floor(t - 35);
            assert_eq!(fan.latest_at(0, t, &mut pull).unwrap(), Some(t / 10 * 10));
            let u = t - 35;
            assert_eq!(
                fan.latest_at(1, u, &mut pull).unwrap(),
                (u >= 10).then_some(u / 10 * 10)
            );
            most = most.max(fan.held());
        }
        assert!(most < 10, "held {most} items");
    }

    #[test]
    fn a_cursor_goes_back_to_the_floor() {
        let items = [5u64, 10, 20, 30, 40];
        let mut i = 0;
        let mut pull = || -> Result<Option<u64>, ExportError> {
            i += 1;
            Ok(items.get(i - 1).copied())
        };
        let mut fan = Fan::<u64>::new(1);
        fan.set_floor(12);
        assert_eq!(fan.latest_at(0, 35, &mut pull).unwrap(), Some(30));
        // Back to the floor: the latest at or before it is still there.
        assert_eq!(fan.latest_at(0, 12, &mut pull).unwrap(), Some(10));
        assert_eq!(fan.latest_at(0, 25, &mut pull).unwrap(), Some(20));
    }
}
