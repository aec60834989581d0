//! The programs' own recordings (`--record FILE`), with the real binaries over loopback zenoh:
//!
//! - a master and a slave killed with SIGKILL mid-session leave recordings that read back up
//!   to their last flushed chunk: every channel has messages, and the file holds what it held
//!   before the kill plus at most the last unflushed fraction of a second;
//! - a clean run records every channel without dropping, `teleop-lab replay` summarises it,
//!   re-renders its figures and exports the stylus trajectory as the replay device's CSV, and
//!   a master fed that CSV (`--device replay`) reproduces the recorded device samples.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_record::messages::{
    CommandRecord, DeviceRecord, EngagementName, EngagementRecord, ForceRecord, LinkRecord,
    SlaveStatsRecord, SlaveTickRecord, StateRecordOwned, TOPIC_COMMAND, TOPIC_COMMAND_APPLIED,
    TOPIC_DEVICE, TOPIC_ENGAGEMENT, TOPIC_FORCE, TOPIC_LINK, TOPIC_SLAVE_STATS, TOPIC_SLAVE_TICK,
    TOPIC_STATE,
};
use teleop_record::{read_recording, Recording};

fn quiet(cmd: &mut Command) -> &mut Command {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
}

/// A slave listening on a fresh loopback port, recording to `record`; returns it and its
/// endpoint once it accepts connections.
fn slave(record: &Path) -> (ChildGuard, String) {
    let port = free_tcp_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let child = ChildGuard::spawn(
        "teleop-slave",
        quiet(
            Command::new(program("teleop-slave").unwrap())
                .args(["run", "--arm", "sim", "--listen", &endpoint])
                .arg("--record")
                .arg(record),
        ),
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "the slave never listened");
        std::thread::sleep(Duration::from_millis(20));
    }
    (child, endpoint)
}

fn master(endpoint: &str, args: &[&str], record: &Path) -> ChildGuard {
    ChildGuard::spawn(
        "teleop-master",
        quiet(
            Command::new(program("teleop-master").unwrap())
                .args(["run", "--quiet", "--connect", endpoint])
                .args(args)
                .arg("--record")
                .arg(record),
        ),
    )
    .unwrap()
}

fn count(rec: &Recording, topic: &str) -> usize {
    rec.messages.iter().filter(|m| m.topic == topic).count()
}

fn last_time(rec: &Recording, topic: &str) -> u64 {
    rec.messages
        .iter()
        .filter(|m| m.topic == topic)
        .map(|m| m.log_time_ns)
        .max()
        .unwrap_or(0)
}

fn engaged(rec: &Recording) -> bool {
    rec.topic::<EngagementRecord>(TOPIC_ENGAGEMENT)
        .unwrap()
        .iter()
        .any(|(_, e)| e.engagement == EngagementName::Engaged)
}

#[test]
fn recordings_of_killed_programs_read_back_to_their_last_flushed_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (m_path, s_path) = (
        dir.path().join("master.mcap"),
        dir.path().join("slave.mcap"),
    );
    let (slave, endpoint) = slave(&s_path);
    let master = master(
        &endpoint,
        &["--script", "circle", "--seconds", "60"],
        &m_path,
    );

    // Read the master's file while it is being written, until it shows an engaged session.
    let deadline = Instant::now() + Duration::from_secs(40);
    let (seen_at, seen) = loop {
        assert!(Instant::now() < deadline, "the master never engaged");
        std::thread::sleep(Duration::from_millis(300));
        let Ok(rec) = read_recording(&m_path) else {
            continue;
        };
        if engaged(&rec) && count(&rec, TOPIC_DEVICE) > 2000 {
            break (Instant::now(), rec);
        }
    };
    assert!(seen.truncated, "a file being written has no footer yet");
    std::thread::sleep(Duration::from_millis(1500));
    let killed_after = seen_at.elapsed();
    master.signal(libc::SIGKILL).unwrap();
    slave.signal(libc::SIGKILL).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    drop((master, slave));

    let m = read_recording(&m_path).unwrap();
    assert!(m.truncated, "a killed master writes no footer");
    assert_eq!(m.metadata["recorder"], "teleop-master");
    for topic in [
        TOPIC_DEVICE,
        TOPIC_FORCE,
        TOPIC_COMMAND,
        TOPIC_STATE,
        TOPIC_LINK,
        TOPIC_ENGAGEMENT,
    ] {
        assert!(count(&m, topic) > 0, "the master's {topic} is empty");
    }
    assert!(count(&m, TOPIC_DEVICE) >= count(&seen, TOPIC_DEVICE));
    // Everything up to the last flush (every 200 ms) survived: the device samples go on for
    // the time the master ran after the file was first read, less what was not yet flushed.
    let extra_s = (last_time(&m, TOPIC_DEVICE) - last_time(&seen, TOPIC_DEVICE)) as f64 * 1e-9;
    let ran_s = killed_after.as_secs_f64();
    eprintln!(
        "master ran {ran_s:.2} s more after the first read; the file holds {extra_s:.2} s more"
    );
    assert!(
        extra_s > ran_s - 0.6,
        "only {extra_s:.2} s of the last {ran_s:.2} s survived the kill"
    );
    // Records decode with their types.
    assert!(m.topic::<DeviceRecord>(TOPIC_DEVICE).is_ok());
    assert!(m.topic::<ForceRecord>(TOPIC_FORCE).is_ok());
    assert!(m.topic::<LinkRecord>(TOPIC_LINK).is_ok());
    assert!(m.topic::<CommandRecord>(TOPIC_COMMAND).is_ok());

    let s = read_recording(&s_path).unwrap();
    assert!(s.truncated, "a killed slave writes no footer");
    assert_eq!(s.metadata["recorder"], "teleop-slave");
    for topic in [
        TOPIC_STATE,
        TOPIC_SLAVE_TICK,
        TOPIC_COMMAND,
        TOPIC_COMMAND_APPLIED,
        TOPIC_SLAVE_STATS,
    ] {
        assert!(count(&s, topic) > 0, "the slave's {topic} is empty");
    }
    let states: Vec<(u64, StateRecordOwned)> = s.topic(TOPIC_STATE).unwrap();
    assert!(states.iter().any(|(_, st)| st.mode == "engaged"));
    let ticks: Vec<(u64, SlaveTickRecord)> = s.topic(TOPIC_SLAVE_TICK).unwrap();
    assert!(ticks.iter().any(|(_, t)| t.has_target));
    assert!(s.topic::<SlaveStatsRecord>(TOPIC_SLAVE_STATS).is_ok());
    assert_slave_recording_is_what_it_sent(&m, &s);
}

/// The killed slave's file holds what the slave did, not just something: its states are
/// every tick's, in order, and the ones the master received too are the same values; the
/// commands it recorded are the master's; and it reaches to within the last unflushed
/// fraction of a second of the last state the master got.
fn assert_slave_recording_is_what_it_sent(m: &Recording, s: &Recording) {
    use std::collections::HashMap;
    let sent: Vec<(u64, StateRecordOwned)> = s.topic(TOPIC_STATE).unwrap();
    let received: Vec<(u64, StateRecordOwned)> = m.topic(TOPIC_STATE).unwrap();
    let mut seqs: Vec<u64> = sent.iter().map(|(_, st)| st.seq).collect();
    seqs.sort_unstable();
    let gaps = seqs.windows(2).filter(|w| w[1] != w[0] + 1).count();
    let by_seq: HashMap<u64, &StateRecordOwned> = sent.iter().map(|(_, st)| (st.seq, st)).collect();
    let (mut common, mut differ) = (0usize, 0usize);
    for (_, r) in &received {
        if let Some(st) = by_seq.get(&r.seq) {
            common += 1;
            let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
            if !(same(&st.q_rad, &r.q_rad)
                && same(&st.ee_position_m, &r.ee_position_m)
                && st.echo_seq == r.echo_seq
                && st.mode == r.mode)
            {
                differ += 1;
            }
        }
    }
    let last_sent = *seqs.last().expect("the slave recorded states");
    let last_received = received.iter().map(|(_, r)| r.seq).max().unwrap();
    let commands: Vec<(u64, CommandRecord)> = s.topic(TOPIC_COMMAND).unwrap();
    let master_commands: HashMap<u64, CommandRecord> = m
        .topic::<CommandRecord>(TOPIC_COMMAND)
        .unwrap()
        .into_iter()
        .map(|(_, c)| (c.seq, c))
        .collect();
    // Commands after the master's last flushed one are in the slave's file only.
    let master_last = master_commands.keys().max().copied().unwrap_or(0);
    let foreign = commands
        .iter()
        .filter(|(_, c)| c.seq <= master_last)
        .filter(|(_, c)| {
            master_commands
                .get(&c.seq)
                .is_none_or(|mc| mc.position_m != c.position_m)
        })
        .count();
    eprintln!(
        "slave file: {} states (seq {}..={last_sent}, {gaps} gaps), {common} of them received \
         by the master ({differ} differ), the master's last {last_received}; {} commands, \
         {foreign} of the master's span not the master's",
        sent.len(),
        seqs[0],
        commands.len()
    );
    // Measured: 2,061-2,926 states, no gap, 1,278-1,654 of them in the master's file too,
    // all equal; the slave's file reached 7-60 states past the master's last (the master's
    // own tail was not flushed). A recorder drops only when its queue is full, which it never
    // is here: no gap at all. The master ran at least 1.5 s after it engaged, 750 states at
    // 500 Hz: at least 500 in both files. The slave's file may lack at most its last
    // unflushed chunk (200 ms, 100 states); the bound is twice that.
    assert_eq!(gaps, 0, "the slave's file skips states");
    assert!(common > 500, "only {common} states in both files");
    assert_eq!(
        differ, 0,
        "states in the slave's file differ from what the master received"
    );
    assert!(
        last_sent + 200 >= last_received,
        "the slave's file ends at state {last_sent}, the master received up to {last_received}"
    );
    assert!(commands.len() > 1000, "only {} commands", commands.len());
    assert_eq!(
        foreign, 0,
        "commands in the slave's file the master never sent"
    );
}

#[test]
fn a_clean_recording_is_complete_replays_and_redraws() {
    let dir = tempfile::tempdir().unwrap();
    let (m_path, s_path) = (
        dir.path().join("master.mcap"),
        dir.path().join("slave.mcap"),
    );
    let summary = dir.path().join("summary.json");
    let (mut slave, endpoint) = slave(&s_path);
    let mut master = ChildGuard::spawn(
        "teleop-master",
        quiet(
            Command::new(program("teleop-master").unwrap())
                .args(["run", "--quiet", "--connect", &endpoint])
                .args(["--script", "circle", "--seconds", "5"])
                .arg("--record")
                .arg(&m_path)
                .arg("--summary-json")
                .arg(&summary),
        ),
    )
    .unwrap();
    let status = master
        .wait_timeout(Duration::from_secs(60))
        .unwrap()
        .expect("the master ends by itself");
    assert!(status.success(), "master: {status}");

    let m = read_recording(&m_path).unwrap();
    assert!(!m.truncated);
    assert!(engaged(&m));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let rec = &json["recording"];
    let dropped: u64 = rec["dropped"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(dropped, 0, "{rec}");
    assert_eq!(
        rec["messages"][TOPIC_DEVICE].as_u64().unwrap() as usize,
        count(&m, TOPIC_DEVICE)
    );
    // About 1 kHz of device samples for 5 s.
    assert!(
        count(&m, TOPIC_DEVICE) > 4000,
        "{}",
        count(&m, TOPIC_DEVICE)
    );

    // teleop-lab replay: the summary, the figures, the CSV.
    let summary = teleop_lab::cli::replay::summarize(&m_path, &m);
    let device = summary
        .channels
        .iter()
        .find(|c| c.topic == TOPIC_DEVICE)
        .unwrap();
    assert_eq!(device.schema, "teleop.Device");
    assert!((800.0..1200.0).contains(&device.rate_hz), "{device:?}");
    let figs = teleop_lab::cli::figures::draw(&m, &dir.path().join("fig-m"), None, None).unwrap();
    assert!(figs.iter().any(|f| f.ends_with("rtt-histogram.svg")));
    let csv = dir.path().join("stylus.csv");
    std::fs::write(&csv, teleop_lab::cli::replay::device_csv(&m).unwrap()).unwrap();
    let parsed = teleop_master::device::recording::Recording::load(&csv).unwrap();
    assert_eq!(parsed.samples.len(), count(&m, TOPIC_DEVICE));

    // The CSV played back by the replay device: the new master reads the same samples.
    let m2_path = dir.path().join("replayed.mcap");
    let mut replayed = ChildGuard::spawn(
        "teleop-master",
        quiet(
            Command::new(program("teleop-master").unwrap())
                .args(["run", "--quiet", "--connect", &endpoint])
                .args(["--device", "replay", "--seconds", "2"])
                .arg("--recording")
                .arg(&csv)
                .arg("--record")
                .arg(&m2_path),
        ),
    )
    .unwrap();
    let status = replayed
        .wait_timeout(Duration::from_secs(60))
        .unwrap()
        .expect("the replaying master ends by itself");
    assert!(status.success(), "replaying master: {status}");
    let original: Vec<(u64, DeviceRecord)> = m.topic(TOPIC_DEVICE).unwrap();
    let m2 = read_recording(&m2_path).unwrap();
    let again: Vec<(u64, DeviceRecord)> = m2.topic(TOPIC_DEVICE).unwrap();
    assert!(again.len() > 1000);
    // A second session on the same slave: its sequence numbers start again, and the slave
    // follows it (the command filter forgot the first session's sequence).
    let states2: Vec<(u64, StateRecordOwned)> = m2.topic(TOPIC_STATE).unwrap();
    assert!(
        states2.iter().any(|(_, s)| s.mode == "engaged"),
        "the slave never followed the second master"
    );
    let (t0, t0_again) = (original[0].0, again[0].0);
    let mut compared = 0;
    for (t, d) in again.iter().step_by(50) {
        // The original sample at the same time into the recording (the replay device holds
        // each row until the next).
        let rel = t - t0_again;
        let i = original.partition_point(|(to, _)| to - t0 <= rel);
        let o = &original[i.max(1) - 1].1;
        for (k, (a, b)) in d.joints_rad.iter().zip(&o.joints_rad).enumerate() {
            assert!(
                (a - b).abs() < 0.02,
                "replayed joint {k} at {rel} ns: {a} vs recorded {b}"
            );
        }
        compared += 1;
    }
    assert!(compared > 20);

    // The slave's recording, after a clean stop, is complete and draws too.
    slave.stop(Duration::from_secs(10)).unwrap();
    let s = read_recording(&s_path).unwrap();
    assert!(!s.truncated);
    let figs = teleop_lab::cli::figures::draw(&s, &dir.path().join("fig-s"), None, None).unwrap();
    assert!(figs.iter().all(|f| f.is_file()));
}

/// The pose of a `foxglove.FrameTransform`.
fn transform_pose(t: &serde_json::Value) -> nalgebra::Isometry3<f64> {
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
    let (p, q) = (&t["translation"], &t["rotation"]);
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    Isometry3::from_parts(
        Translation3::new(f(p, "x"), f(p, "y"), f(p, "z")),
        UnitQuaternion::from_quaternion(Quaternion::new(
            f(q, "w"),
            f(q, "x"),
            f(q, "y"),
            f(q, "z"),
        )),
    )
}

/// The end effector in `base`, composing a frame set by its frames' names as a viewer does.
fn composed_ee(transforms: &[serde_json::Value]) -> nalgebra::Isometry3<f64> {
    let mut frame = "left_ee";
    let mut pose = nalgebra::Isometry3::identity();
    while frame != "base" {
        let t = transforms
            .iter()
            .find(|t| t["child_frame_id"] == frame)
            .unwrap_or_else(|| panic!("no transform to {frame}"));
        pose = transform_pose(t) * pose;
        frame = t["parent_frame_id"].as_str().unwrap();
    }
    pose
}

/// What the 3-D channels of one program's recording hold.
struct ArmChannels {
    frame_sets: usize,
    rate_hz: f64,
    worst_fk_m: f64,
    scenes: usize,
    markers: Vec<serde_json::Value>,
}

/// Checks a recording's 3-D channels: Foxglove's schema names, every frame set stamped with
/// a recorded state's log time and equal to the forward kinematics of that state's angles.
fn arm_channels(rec: &Recording, who: &str) -> ArmChannels {
    use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
    use teleop_record::foxglove::{TOPIC_MARKERS, TOPIC_SCENE, TOPIC_TRANSFORMS};
    assert_eq!(
        rec.schemas.get(TOPIC_TRANSFORMS).map(String::as_str),
        Some("foxglove.FrameTransforms"),
        "{who}: {:?}",
        rec.schemas
    );
    assert_eq!(rec.schemas[TOPIC_SCENE], "foxglove.SceneUpdate", "{who}");
    assert_eq!(rec.schemas[TOPIC_MARKERS], "foxglove.SceneUpdate", "{who}");
    let states: std::collections::HashMap<u64, StateRecordOwned> =
        rec.topic(TOPIC_STATE).unwrap().into_iter().collect();
    let arm = baxter_arm(Side::Left, BaxterLengths::Urdf);
    let frames: Vec<&teleop_record::RecordedMessage> = rec
        .messages
        .iter()
        .filter(|m| m.topic == TOPIC_TRANSFORMS)
        .collect();
    let mut worst_fk_m: f64 = 0.0;
    let mut moved = false;
    for m in &frames {
        let s = states
            .get(&m.log_time_ns)
            .unwrap_or_else(|| panic!("{who}: a frame set at {} ns, no state", m.log_time_ns));
        let composed = composed_ee(m.value["transforms"].as_array().unwrap());
        let fk = arm.fk(&s.q_rad);
        worst_fk_m = worst_fk_m.max((composed.translation.vector - fk.translation.vector).norm());
        moved |= s.q_rad != frames_first_q(&states, frames[0].log_time_ns);
    }
    assert!(moved, "{who}: the arm never moved in the frames");
    let span_s = (frames.last().unwrap().log_time_ns - frames[0].log_time_ns) as f64 * 1e-9;
    ArmChannels {
        frame_sets: frames.len(),
        rate_hz: (frames.len() - 1) as f64 / span_s,
        worst_fk_m,
        scenes: count(rec, TOPIC_SCENE),
        markers: rec
            .messages
            .iter()
            .filter(|m| m.topic == TOPIC_MARKERS)
            .map(|m| m.value.clone())
            .collect(),
    }
}

fn frames_first_q(states: &std::collections::HashMap<u64, StateRecordOwned>, t: u64) -> [f64; 7] {
    states[&t].q_rad
}

/// Issue #17: the master's and the slave's own recordings of a real session carry the live
/// view's 3-D channels in Foxglove's well-known schemas, made from their recorded states: the
/// frames are the forward kinematics of the recorded angles, at 50 Hz; the master's markers
/// draw the force, the slave's scene the simulator's table; and the recorded commands and
/// states carry the protocol's energy sums.
#[test]
fn issue_17_the_programs_recordings_carry_the_arm_in_foxgloves_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let (m_path, s_path) = (
        dir.path().join("master.mcap"),
        dir.path().join("slave.mcap"),
    );
    let (mut slave, endpoint) = slave(&s_path);
    let mut master = master(
        &endpoint,
        &["--script", "circle", "--seconds", "4"],
        &m_path,
    );
    let status = master
        .wait_timeout(Duration::from_secs(60))
        .unwrap()
        .expect("the master ends by itself");
    assert!(status.success(), "master: {status}");
    slave.stop(Duration::from_secs(10)).unwrap();

    let m = read_recording(&m_path).unwrap();
    let s = read_recording(&s_path).unwrap();
    assert!(engaged(&m), "the session engaged");
    let ma = arm_channels(&m, "master");
    let sa = arm_channels(&s, "slave");
    eprintln!(
        "master: {} frame sets at {:.1} Hz, FK {:.1e} m, {} scenes; slave: {} frame sets at \
         {:.1} Hz, FK {:.1e} m, {} scenes",
        ma.frame_sets,
        ma.rate_hz,
        ma.worst_fk_m,
        ma.scenes,
        sa.frame_sets,
        sa.rate_hz,
        sa.worst_fk_m,
        sa.scenes
    );
    for (who, a) in [("master", &ma), ("slave", &sa)] {
        // The same f64 angles through the same chain: only the JSON's rounding differs.
        assert!(a.worst_fk_m < 1e-6, "{who}: {} m", a.worst_fk_m);
        // At most 50 Hz by the states' log times, the recorder's rule (a state every 2 ms,
        // so a frame set 20 to 22 ms after the one before: 47 Hz measured); the floor is
        // half of that, for a loaded machine whose states arrive late.
        assert!(
            (23.0..=50.5).contains(&a.rate_hz),
            "{who}: {} Hz",
            a.rate_hz
        );
        // A scene a second for viewers that join later (5 measured over the 4 s session and
        // the slave's start; 3 leaves a slow start a second and more).
        assert!(a.scenes >= 3, "{who}: {} scenes", a.scenes);
    }
    // The master knows K_f: its markers carry the force arrow, drawn while engaged.
    assert!(ma
        .markers
        .iter()
        .all(|v| v["entities"].as_array().unwrap().len() == 2));
    assert!(ma
        .markers
        .iter()
        .any(|v| !v["entities"][1]["arrows"].as_array().unwrap().is_empty()));
    // The slave does not: the ghost alone; its scene draws the simulator's floor and table.
    assert!(sa
        .markers
        .iter()
        .all(|v| v["entities"].as_array().unwrap().len() == 1));
    let scene = &s
        .messages
        .iter()
        .find(|m| m.topic == teleop_record::foxglove::TOPIC_SCENE)
        .unwrap()
        .value;
    let world = scene["entities"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["id"] == "world")
        .unwrap();
    assert_eq!(
        world["cubes"].as_array().unwrap().len(),
        2,
        "floor and table"
    );

    // The energy sums of protocol v4 are recorded (the two-port bookkeeping runs in every
    // session: the master port's input grows once the operator moves).
    let commands: Vec<(u64, CommandRecord)> = m.topic(TOPIC_COMMAND).unwrap();
    assert!(commands.iter().any(|(_, c)| c.energy_input_j > 0.0));
    let states: Vec<(u64, StateRecordOwned)> = s.topic(TOPIC_STATE).unwrap();
    assert!(states
        .iter()
        .any(|(_, st)| st.energy_input_j > 0.0 || st.energy_output_j > 0.0));
}
