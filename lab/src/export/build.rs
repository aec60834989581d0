//! The frames of a dataset, column by column: every feature LeRobot reads, sampled at each
//! frame's instant on the master's clock, and the 1 kHz windows from the slot grid
//! ([`super::frames`]).
//!
//! Why columns of plain numbers: they are what the Parquet file stores, what the statistics
//! are computed over, and what a test compares with the recording, with no row type between.

use super::frames::{latest_at, EpisodeSpan, SlotMap};
use super::session::{ArmState, Session};

/// A feature's values, frame after frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Values {
    /// `float32` values, `shape.iter().product()` of them per frame.
    F32(Vec<f32>),
    /// `int64` values, one per frame.
    I64(Vec<i64>),
}

/// One feature of the dataset.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Column {
    /// LeRobot's key (e.g. `observation.state`).
    pub name: &'static str,
    /// Shape of one frame's value: `[1]` a scalar, `[n]` a vector, `[rows, n]` a window.
    pub shape: Vec<usize>,
    /// What `info.json` says the elements (or, for a window, the dimensions) are.
    pub names: Option<Vec<String>>,
    /// The values.
    pub values: Values,
}

impl Column {
    fn f32(name: &'static str, shape: Vec<usize>, names: &[&str]) -> Column {
        Column {
            name,
            shape,
            names: Some(names.iter().map(|n| (*n).to_owned()).collect()),
            values: Values::F32(Vec::new()),
        }
    }

    fn i64(name: &'static str) -> Column {
        Column {
            name,
            shape: vec![1],
            names: None,
            values: Values::I64(Vec::new()),
        }
    }

    /// Values per frame.
    pub(crate) fn width(&self) -> usize {
        self.shape.iter().product()
    }

    /// LeRobot's dtype name.
    pub(crate) fn dtype(&self) -> &'static str {
        match self.values {
            Values::F32(_) => "float32",
            Values::I64(_) => "int64",
        }
    }

    fn push_f32(&mut self, v: &[f32]) {
        debug_assert_eq!(v.len(), self.width(), "{}", self.name);
        if let Values::F32(d) = &mut self.values {
            d.extend_from_slice(v);
        }
    }

    fn push_i64(&mut self, v: i64) {
        if let Values::I64(d) = &mut self.values {
            d.push(v);
        }
    }
}

/// An episode as written: where its frames are and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EpisodeRow {
    /// Its index.
    pub index: usize,
    /// Its frames.
    pub length: usize,
    /// Global index of its first frame.
    pub from: usize,
    /// Global index after its last frame.
    pub to: usize,
    /// Its start on the master's clock, ns (frame `k`'s instant is this plus
    /// `((k + 1) · samples_per_frame − 1)` ms).
    pub start_ns: u64,
    /// The recordings it was read from.
    pub recordings: Vec<String>,
    /// The data file it is in (chunk `file / 1000`, file `file % 1000`).
    pub file: usize,
}

/// Which optional features every session given can fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Available {
    /// The master's 1 kHz ticks (device and force).
    pub haptics: bool,
    /// The slave's joint targets.
    pub joint_targets: bool,
}

impl Available {
    pub(crate) fn of(sessions: &[(Session, Vec<EpisodeSpan>)]) -> Available {
        Available {
            haptics: sessions.iter().all(|(s, _)| !s.ticks.is_empty()),
            joint_targets: sessions.iter().all(|(s, _)| s.joint_targets.is_some()),
        }
    }
}

/// The dataset's frames: the columns and the episodes.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Frames {
    /// Every feature, in the order written.
    pub columns: Vec<Column>,
    /// The episodes, in order.
    pub episodes: Vec<EpisodeRow>,
    /// Samples of the master's 1 kHz ticks in the windows (each once).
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
fn columns(avail: Available, w: usize) -> Vec<Column> {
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

/// The columns being filled, by name.
struct Table {
    cols: Vec<Column>,
    idx: std::collections::HashMap<&'static str, usize>,
}

impl Table {
    fn new(cols: Vec<Column>) -> Table {
        let idx = cols.iter().enumerate().map(|(i, c)| (c.name, i)).collect();
        Table { cols, idx }
    }

    fn f32(&mut self, name: &str, v: &[f32]) {
        self.cols[self.idx[name]].push_f32(v);
    }

    fn i64(&mut self, name: &str, v: i64) {
        self.cols[self.idx[name]].push_i64(v);
    }
}

/// One episode being sampled: its session, span and slot grid.
struct EpisodeFrames<'a> {
    session: &'a Session,
    span: EpisodeSpan,
    map: SlotMap,
    /// Slots (1 kHz samples) per frame.
    w: usize,
    avail: Available,
}

impl EpisodeFrames<'_> {
    fn state_at(&self, t_ns: u64) -> &ArmState {
        let states = &self.session.states;
        &states[latest_at(states, t_ns, |s| s.t_ns).unwrap_or(0)]
    }

    /// The haptic windows of every frame; returns the slots a tick filled and those masked.
    fn push_windows(&self, table: &mut Table, stylus_position_m: &[[f32; 3]]) -> (usize, usize) {
        let (ticks, map, w) = (&self.session.ticks, &self.map, self.w);
        let valid = map.valid_mask();
        let real = valid.iter().filter(|v| **v == 1.0).count();
        let force = map.window(|i| f32s(ticks[i].force_n));
        let stylus = map.window(|i| f32s(ticks[i].stylus_rad));
        let stylus_m = map.window(|i| stylus_position_m[i]);
        for k in 0..map.frames(w) {
            table.f32(
                "observation.force_window",
                &force[k * w * 3..(k + 1) * w * 3],
            );
            table.f32(
                "observation.stylus_window",
                &stylus[k * w * 6..(k + 1) * w * 6],
            );
            table.f32(
                "observation.stylus_position_window",
                &stylus_m[k * w * 3..(k + 1) * w * 3],
            );
            table.f32("observation.window_valid", &valid[k * w..(k + 1) * w]);
        }
        (real, valid.len() - real)
    }

    /// Frame `k`'s values sampled at its instant (all but the windows and the indices).
    fn push_frame(&self, table: &mut Table, k: usize) {
        let (session, w, avail) = (self.session, self.w, self.avail);
        let instant = self.span.frame_instant_ns(k, w);
        let st = self.state_at(instant);
        let mut obs = [0f32; 14];
        obs[..7].copy_from_slice(&f32s(st.q_rad));
        obs[7..10].copy_from_slice(&f32s(st.ee_position_m));
        obs[10..].copy_from_slice(&f32s(st.ee_orientation_wxyz));
        table.f32("observation.state", &obs);

        let cmd = latest_at(&session.commands, instant, |c| c.t_ns).map(|i| session.commands[i]);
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
        table.f32("action", &pose);
        if avail.joint_targets {
            let targets = session.joint_targets.as_deref().unwrap_or(&[]);
            let t =
                latest_at(targets, instant, |t| t.t_ns).map_or(st.q_rad, |i| targets[i].target_rad);
            table.f32("action.joint_targets", &f32s(t));
        }
        table.f32("observation.operator.stylus_angles", &dh);
        table.f32("observation.operator.stylus_pose", &stylus_pose(&dh));
        let last_tick = self.map.latest_tick((k + 1) * w - 1);
        let buttons = match last_tick {
            Some(i) if avail.haptics => bools(session.ticks[i].buttons),
            _ => cmd_buttons,
        };
        table.f32("observation.operator.buttons", &buttons);
        if avail.haptics {
            let f = last_tick.map_or([0.0; 3], |i| f32s(session.ticks[i].force_n));
            table.f32("observation.operator.force", &f);
        }
        let arm: Vec<f32> = (k * w..(k + 1) * w)
            .flat_map(|s| f32s(self.state_at(self.span.slot_ns(s)).ee_position_m))
            .collect();
        table.f32("observation.arm_position_window", &arm);

        let command_age_s = (st.t_ns.saturating_sub(st.echo_sent_ns) as f64 * 1e-9) as f32;
        let state_age_s = (instant.saturating_sub(st.t_ns) as f64 * 1e-9) as f32;
        let engaged = match &session.engagement {
            Some(changes) => latest_at(changes, instant, |c| c.0).is_some_and(|i| changes[i].1),
            None => st.engaged,
        };
        let engaged = if engaged { 1.0 } else { 0.0 };
        if avail.haptics {
            let rtt_s = last_tick.map_or(0.0, |i| session.ticks[i].rtt_s) as f32;
            table.f32(
                "observation.link",
                &[rtt_s, command_age_s, state_age_s, engaged],
            );
        } else {
            table.f32("observation.link", &[command_age_s, state_age_s, engaged]);
        }
    }
}

/// The stylus position at each tick: the master's command of that tick (stamped with its
/// time) carries the calibrated DH angles.
fn tick_stylus_positions_m(session: &Session) -> Vec<[f32; 3]> {
    session
        .ticks
        .iter()
        .map(|t| {
            latest_at(&session.commands, t.t_ns, |c| c.t_ns).map_or([0.0; 3], |i| {
                let p = stylus_pose(&f32s(session.commands[i].omni_angles_rad));
                [p[0], p[1], p[2]]
            })
        })
        .collect()
}

/// Assembles the frames of every episode of every session, `fps` frames a second (a divisor
/// of 1000), all with task 0.
pub(crate) fn build(sessions: &[(Session, Vec<EpisodeSpan>)], fps: u32) -> Frames {
    let w = (1000 / fps) as usize;
    let avail = Available::of(sessions);
    let mut table = Table::new(columns(avail, w));
    let mut out = Frames {
        columns: Vec::new(),
        episodes: Vec::new(),
        samples_1khz: 0,
        masked_slots: 0,
    };
    let mut global = 0usize;
    for (session, spans) in sessions {
        let tick_ns: Vec<u64> = session.ticks.iter().map(|t| t.t_ns).collect();
        let stylus_position_m = if avail.haptics {
            tick_stylus_positions_m(session)
        } else {
            Vec::new()
        };
        for span in spans {
            let episode = EpisodeFrames {
                session,
                span: *span,
                map: SlotMap::assign(&tick_ns, *span, w),
                w,
                avail,
            };
            let frames = episode.map.frames(w);
            let index = out.episodes.len();
            if avail.haptics {
                let (real, masked) = episode.push_windows(&mut table, &stylus_position_m);
                out.samples_1khz += real;
                out.masked_slots += masked;
            }
            for k in 0..frames {
                episode.push_frame(&mut table, k);
                table.i64("frame_index", k as i64);
                table.i64("episode_index", index as i64);
                table.i64("index", (global + k) as i64);
                table.i64("task_index", 0);
                table.f32("timestamp", &[(k as f64 / fps as f64) as f32]);
            }
            out.episodes.push(EpisodeRow {
                index,
                length: frames,
                from: global,
                to: global + frames,
                start_ns: span.start_ns,
                recordings: session
                    .recordings
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect(),
                file: 0,
            });
            global += frames;
        }
    }
    out.columns = table.cols;
    assign_files(&mut out);
    out
}

/// LeRobot's data file size, MB: a file takes episodes until the next would pass it.
pub(crate) const DATA_FILE_MB: usize = 100;

/// Puts the episodes into data files of at most [`DATA_FILE_MB`] (of values, before
/// compression: Snappy only makes them smaller), whole episodes each, as LeRobot's writer
/// does.
fn assign_files(frames: &mut Frames) {
    let frame_bytes: usize = frames
        .columns
        .iter()
        .map(|c| {
            c.width()
                * match c.values {
                    Values::F32(_) => 4,
                    Values::I64(_) => 8,
                }
        })
        .sum();
    let (mut file, mut bytes) = (0usize, 0usize);
    for e in &mut frames.episodes {
        let size = e.length * frame_bytes;
        if bytes > 0 && bytes + size > DATA_FILE_MB * 1_000_000 {
            file += 1;
            bytes = 0;
        }
        e.file = file;
        bytes += size;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(index: usize, length: usize) -> EpisodeRow {
        EpisodeRow {
            index,
            length,
            from: 0,
            to: length,
            start_ns: 0,
            recordings: Vec::new(),
            file: 0,
        }
    }

    #[test]
    fn data_files_take_whole_episodes_up_to_lerobots_size() {
        // 1000 float32 a frame: 4 kB, so 25,000 frames fill a 100 MB file.
        let mut frames = Frames {
            columns: vec![Column::f32("w", vec![1000], &[])],
            episodes: vec![
                episode(0, 20_000),
                episode(1, 5_000),
                episode(2, 1),
                episode(3, 30_000),
                episode(4, 10),
            ],
            samples_1khz: 0,
            masked_slots: 0,
        };
        assign_files(&mut frames);
        let files: Vec<usize> = frames.episodes.iter().map(|e| e.file).collect();
        // An episode larger than a file has a file of its own.
        assert_eq!(files, vec![0, 0, 1, 2, 3]);
    }
}
