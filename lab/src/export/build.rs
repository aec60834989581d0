//! The frames of a dataset, made one at a time: every feature LeRobot reads, sampled at each
//! frame's instant on the master's clock, and the 1 kHz windows slot by slot
//! ([`super::frames::walk_episode`]), handed to the sink ([`super::files::DataSink`]) as
//! they are made.
//!
//! Why one frame at a time: a session's samples are never held, only what the next frame
//! needs (the merged streams of [`super::stream`], read through cursors that ask for "the
//! latest at or before `t`"), so the memory an export needs does not grow with the session.
//! Why columns of plain numbers: they are what the Parquet file stores, what the statistics
//! are computed over, and what a test compares with the recording, with no row type between.

use super::column::Column;
use super::files::DataSink;
use super::frames::{latest_at, walk_episode, EpisodeSpan, EpisodeWalk};
use super::plan::{ArmState, Cmd, JointTargets, SessionPlan, Tick};
use super::stream::{Fan, SessionStreams};
use super::ExportError;

/// Which optional features every session given can fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Available {
    /// The master's 1 kHz ticks (device and force).
    pub haptics: bool,
    /// The slave's joint targets.
    pub joint_targets: bool,
}

impl Available {
    pub(crate) fn of(plans: &[SessionPlan]) -> Available {
        Available {
            haptics: plans.iter().all(SessionPlan::has_ticks),
            joint_targets: plans.iter().all(SessionPlan::has_joint_targets),
        }
    }
}

/// What the windows held: the 1 kHz samples (each tick once) and the slots without one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct WindowCounts {
    /// Samples of the master's 1 kHz ticks in the windows.
    pub samples_1khz: usize,
    /// Window slots no tick reached (gaps, and the padding of each episode's last frame):
    /// held and masked.
    pub masked_slots: usize,
}

const JOINTS: [&str; 7] = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"];

fn state_names() -> Vec<&'static str> {
    let mut n: Vec<&str> = JOINTS.to_vec();
    n.extend([
        "ee_x_m", "ee_y_m", "ee_z_m", "ee_qw", "ee_qx", "ee_qy", "ee_qz",
    ]);
    n
}

/// The columns, empty, for what is available at `samples_per_frame` samples a frame.
pub(crate) fn columns(avail: Available, w: usize) -> Vec<Column> {
    let mut c = vec![
        Column::f32("observation.state", vec![14], &state_names()),
        Column::f32(
            "action",
            vec![7],
            &["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"],
        ),
    ];
    if avail.joint_targets {
        c.push(Column::f32("action.joint_targets", vec![7], &JOINTS));
    }
    c.push(Column::f32(
        "observation.operator.stylus_angles",
        vec![6],
        &[
            "dh1_rad", "dh2_rad", "dh3_rad", "dh4_rad", "dh5_rad", "dh6_rad",
        ],
    ));
    c.push(Column::f32(
        "observation.operator.stylus_pose",
        vec![7],
        &["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"],
    ));
    c.push(Column::f32(
        "observation.operator.buttons",
        vec![2],
        &["operator_present", "clutch"],
    ));
    if avail.haptics {
        c.push(Column::f32(
            "observation.operator.force",
            vec![3],
            &["x_n", "y_n", "z_n"],
        ));
        c.push(Column::f32(
            "observation.force_window",
            vec![w, 3],
            &["sample_1khz", "axis_xyz_n"],
        ));
        c.push(Column::f32(
            "observation.stylus_window",
            vec![w, 6],
            &["sample_1khz", "raw_angle_rad"],
        ));
        c.push(Column::f32(
            "observation.stylus_position_window",
            vec![w, 3],
            &["sample_1khz", "device_axis_xyz_m"],
        ));
        c.push(Column::f32(
            "observation.window_valid",
            vec![w],
            &["sample_1khz"],
        ));
    }
    c.push(Column::f32(
        "observation.arm_position_window",
        vec![w, 3],
        &["sample_1khz", "axis_xyz_m"],
    ));
    if avail.haptics {
        c.push(Column::f32(
            "observation.link",
            vec![4],
            &["rtt_s", "command_age_s", "state_age_s", "engaged"],
        ));
    } else {
        c.push(Column::f32(
            "observation.link",
            vec![3],
            &["command_age_s", "state_age_s", "engaged"],
        ));
    }
    for name in ["frame_index", "episode_index", "index", "task_index"] {
        c.push(Column::i64(name));
    }
    let mut ts = Column::f32("timestamp", vec![1], &[]);
    ts.names = None;
    c.push(ts);
    c
}

/// The stylus (gimbal centre) pose from its DH angles, in the device's axes (x right, y up,
/// z toward the operator, m; orientation `[w, x, y, z]`), by the Omni chain of Table I.
fn stylus_pose(dh_rad: &[f32; 6]) -> [f32; 7] {
    let pose = teleop_kinematics::omni::omni_chain().fk(&dh_rad.map(f64::from));
    let (p, q) = (pose.translation.vector, pose.rotation);
    [p.x, p.y, p.z, q.w, q.i, q.j, q.k].map(|v| v as f32)
}

fn f32s<const N: usize>(v: [f64; N]) -> [f32; N] {
    v.map(|x| x as f32)
}

fn bools(v: [bool; 2]) -> [f32; 2] {
    v.map(|b| if b { 1.0 } else { 0.0 })
}

/// A tick with the stylus position of its command.
#[derive(Debug, Clone, Copy)]
struct TickAt {
    tick: Tick,
    stylus_position_m: [f32; 3],
}

/// The command cursor of the frames' instants, and of the ticks.
const FRAME_COMMAND: usize = 0;
const TICK_COMMAND: usize = 1;
/// Between episodes the cursors move on together in steps of this, so no stream runs far
/// ahead of the others (what one reads ahead, the others hold), ns.
const SKIP_STEP_NS: u64 = 100_000_000;

/// A session's merged streams as the frames read them.
#[derive(Debug)]
struct FrameReader {
    streams: SessionStreams,
    states: Fan<ArmState>,
    commands: Fan<Cmd>,
    targets: Fan<JointTargets>,
    tick: Option<TickAt>,
    avail: Available,
    /// Where the cursors stand at least (every query from now on is at or after it).
    floor_ns: u64,
}

impl FrameReader {
    fn new(plan: &SessionPlan, avail: Available) -> Result<FrameReader, ExportError> {
        Ok(FrameReader {
            streams: SessionStreams::for_frames(plan, avail.haptics, avail.joint_targets)?,
            states: Fan::new(1),
            commands: Fan::new(if avail.haptics { 2 } else { 1 }),
            targets: Fan::new(1),
            tick: None,
            avail,
            floor_ns: 0,
        })
    }

    /// Every query from now on is at or after `t_ns` (and never earlier than before).
    fn set_floor(&mut self, t_ns: u64) {
        self.floor_ns = self.floor_ns.max(t_ns);
        self.states.set_floor(self.floor_ns);
        self.commands.set_floor(self.floor_ns);
        self.targets.set_floor(self.floor_ns);
    }

    /// The arm's state at `t_ns`: the latest sent at or before it (the first, before any).
    fn state_at(&mut self, t_ns: u64) -> Result<ArmState, ExportError> {
        let streams = &mut self.streams;
        let mut pull = || streams.next_state();
        match self.states.latest_at(0, t_ns, &mut pull)? {
            Some(s) => Ok(s),
            None => Ok(self.states.upcoming(0, &mut pull)?.unwrap_or(ArmState {
                t_ns: 0,
                seq: 0,
                slave_sent_ns: 0,
                echo_sent_ns: 0,
                q_rad: [0.0; 7],
                ee_position_m: [0.0; 3],
                ee_orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                engaged: false,
            })),
        }
    }

    fn command_at(&mut self, cursor: usize, t_ns: u64) -> Result<Option<Cmd>, ExportError> {
        let streams = &mut self.streams;
        self.commands
            .latest_at(cursor, t_ns, &mut || streams.next_command())
    }

    fn targets_at(&mut self, t_ns: u64) -> Result<Option<JointTargets>, ExportError> {
        let streams = &mut self.streams;
        self.targets
            .latest_at(0, t_ns, &mut || streams.next_targets())
    }

    /// The next tick (with its stylus position: the master's command of that tick, stamped
    /// with its time, carries the calibrated DH angles).
    fn peek_tick(&mut self) -> Result<Option<TickAt>, ExportError> {
        if self.tick.is_none() && self.avail.haptics {
            if let Some(tick) = self.streams.next_tick()? {
                let stylus_position_m =
                    self.command_at(TICK_COMMAND, tick.t_ns)?
                        .map_or([0.0; 3], |c| {
                            let p = stylus_pose(&f32s(c.omni_angles_rad));
                            [p[0], p[1], p[2]]
                        });
                self.tick = Some(TickAt {
                    tick,
                    stylus_position_m,
                });
            }
        }
        Ok(self.tick)
    }

    /// Moves every cursor on to `t_ns`, dropping the ticks before it.
    fn skip_to(&mut self, t_ns: u64) -> Result<(), ExportError> {
        let mut at = self.floor_ns;
        while at < t_ns {
            at = at.saturating_add(SKIP_STEP_NS).min(t_ns);
            self.set_floor(at);
            self.state_at(at)?;
            self.command_at(FRAME_COMMAND, at)?;
            if self.avail.joint_targets {
                self.targets_at(at)?;
            }
            while self.peek_tick()?.is_some_and(|t| t.tick.t_ns < at) {
                self.tick = None;
            }
        }
        Ok(())
    }
}

/// One episode being made, frame by frame.
struct Episode<'a> {
    reader: &'a mut FrameReader,
    sink: &'a mut DataSink,
    plan: &'a SessionPlan,
    span: EpisodeSpan,
    index: usize,
    /// Global index of its first frame.
    from: usize,
    w: usize,
    fps: u32,
    /// The sample a window slot without a tick repeats (the episode's first before any),
    /// and the latest tick taken.
    held: Option<TickAt>,
    last_tick: Option<TickAt>,
    /// The current frame's windows.
    force: Vec<f32>,
    stylus: Vec<f32>,
    stylus_m: Vec<f32>,
    valid: Vec<f32>,
    arm: Vec<f32>,
    counts: &'a mut WindowCounts,
}

impl EpisodeWalk for Episode<'_> {
    type Error = ExportError;

    fn next_tick_ns(&mut self) -> Result<Option<u64>, ExportError> {
        Ok(self.reader.peek_tick()?.map(|t| t.tick.t_ns))
    }

    fn take_tick(&mut self) -> Result<(), ExportError> {
        let t = self.reader.peek_tick()?;
        self.reader.tick = None;
        self.held = t;
        self.last_tick = t;
        Ok(())
    }

    fn slot(&mut self, slot: usize, filled: bool) -> Result<(), ExportError> {
        let t_ns = self.span.slot_ns(slot);
        if slot.is_multiple_of(self.w) {
            self.reader.set_floor(t_ns.min(self.span.end_ns));
        }
        if self.reader.avail.haptics {
            let (f, s, m) = self.held.map_or(([0.0; 3], [0.0; 6], [0.0; 3]), |h| {
                (
                    f32s(h.tick.force_n),
                    f32s(h.tick.stylus_rad),
                    h.stylus_position_m,
                )
            });
            self.force.extend_from_slice(&f);
            self.stylus.extend_from_slice(&s);
            self.stylus_m.extend_from_slice(&m);
            self.valid.push(if filled { 1.0 } else { 0.0 });
            if filled {
                self.counts.samples_1khz += 1;
            } else {
                self.counts.masked_slots += 1;
            }
        }
        let arm = self.reader.state_at(t_ns)?.ee_position_m;
        self.arm.extend_from_slice(&f32s(arm));
        Ok(())
    }

    /// Frame `k`'s values sampled at its instant, and its windows.
    fn frame(&mut self, k: usize) -> Result<(), ExportError> {
        let (avail, instant) = (self.reader.avail, self.span.frame_instant_ns(k, self.w));
        let st = self.reader.state_at(instant)?;
        let sink = &mut *self.sink;
        let mut obs = [0f32; 14];
        obs[..7].copy_from_slice(&f32s(st.q_rad));
        obs[7..10].copy_from_slice(&f32s(st.ee_position_m));
        obs[10..].copy_from_slice(&f32s(st.ee_orientation_wxyz));
        sink.f32("observation.state", &obs);

        let cmd = self.reader.command_at(FRAME_COMMAND, instant)?;
        let (pose, dh, cmd_buttons) = match cmd {
            Some(c) => {
                let mut p = [0f32; 7];
                p[..3].copy_from_slice(&f32s(c.position_m));
                p[3..].copy_from_slice(&f32s(c.orientation_wxyz));
                (p, f32s(c.omni_angles_rad), bools(c.buttons))
            }
            // Before the first command: the arm's own pose is where it is held.
            None => (std::array::from_fn(|i| obs[7 + i]), [0.0; 6], [0.0; 2]),
        };
        sink.f32("action", &pose);
        if avail.joint_targets {
            let t = self
                .reader
                .targets_at(instant)?
                .map_or(st.q_rad, |t| t.target_rad);
            sink.f32("action.joint_targets", &f32s(t));
        }
        sink.f32("observation.operator.stylus_angles", &dh);
        sink.f32("observation.operator.stylus_pose", &stylus_pose(&dh));
        let last_tick = self.last_tick.filter(|_| avail.haptics).map(|t| t.tick);
        let buttons = last_tick.map_or(cmd_buttons, |t| bools(t.buttons));
        sink.f32("observation.operator.buttons", &buttons);
        if avail.haptics {
            let f = last_tick.map_or([0.0; 3], |t| f32s(t.force_n));
            sink.f32("observation.operator.force", &f);
            sink.f32("observation.force_window", &self.force);
            sink.f32("observation.stylus_window", &self.stylus);
            sink.f32("observation.stylus_position_window", &self.stylus_m);
            sink.f32("observation.window_valid", &self.valid);
        }
        sink.f32("observation.arm_position_window", &self.arm);
        for v in [
            &mut self.force,
            &mut self.stylus,
            &mut self.stylus_m,
            &mut self.valid,
            &mut self.arm,
        ] {
            v.clear();
        }

        let command_age_s = (st.t_ns.saturating_sub(st.echo_sent_ns) as f64 * 1e-9) as f32;
        let state_age_s = (instant.saturating_sub(st.t_ns) as f64 * 1e-9) as f32;
        let engaged = match &self.plan.engagement {
            Some(changes) => latest_at(changes, instant, |c| c.0).is_some_and(|i| changes[i].1),
            None => st.engaged,
        };
        let engaged = if engaged { 1.0 } else { 0.0 };
        if avail.haptics {
            let rtt_s = last_tick.map_or(0.0, |t| t.rtt_s) as f32;
            sink.f32(
                "observation.link",
                &[rtt_s, command_age_s, state_age_s, engaged],
            );
        } else {
            sink.f32("observation.link", &[command_age_s, state_age_s, engaged]);
        }
        sink.i64("frame_index", k as i64);
        sink.i64("episode_index", self.index as i64);
        sink.i64("index", (self.from + k) as i64);
        sink.i64("task_index", 0);
        sink.f32("timestamp", &[(k as f64 / self.fps as f64) as f32]);
        sink.end_frame()
    }
}

/// Makes the frames of every episode of one session, `fps` frames a second (a divisor of
/// 1000), all with task 0, into `sink`.
pub(crate) fn build_session(
    plan: &SessionPlan,
    avail: Available,
    fps: u32,
    sink: &mut DataSink,
    counts: &mut WindowCounts,
) -> Result<(), ExportError> {
    let w = (1000 / fps) as usize;
    let mut reader = FrameReader::new(plan, avail)?;
    let recordings: Vec<String> = plan
        .recordings()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    for span in &plan.spans {
        reader.skip_to(span.start_ns)?;
        let (index, from) =
            sink.begin_episode(span.start_ns, span.frames(w), recordings.clone())?;
        let held = reader
            .peek_tick()?
            .filter(|t| t.tick.t_ns >= span.start_ns && t.tick.t_ns < span.end_ns);
        let mut episode = Episode {
            reader: &mut reader,
            sink: &mut *sink,
            plan,
            span: *span,
            index,
            from,
            w,
            fps,
            held,
            last_tick: None,
            force: Vec::with_capacity(w * 3),
            stylus: Vec::with_capacity(w * 6),
            stylus_m: Vec::with_capacity(w * 3),
            valid: Vec::with_capacity(w),
            arm: Vec::with_capacity(w * 3),
            counts: &mut *counts,
        };
        walk_episode(*span, w, &mut episode)?;
        sink.end_episode()?;
    }
    super::session::check_sessions(plan, Some(&reader.streams.shared))
}
