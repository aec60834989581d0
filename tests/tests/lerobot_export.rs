//! `teleop-lab export lerobot` against LeRobot itself (issue 29): a real short session
//! (slave and master, both recording) is exported, then loaded with the `lerobot` package's
//! `LeRobotDataset`, offline, from the folder (`tests/tests/lerobot/check_dataset.py`).
//!
//! What is compared is computed here from the recordings, not from the exporter: the ticks
//! (the master's force records), the engagement's start, the documented slot rule (a tick
//! takes its nearest 1 ms slot, or the one after the previous tick's) and the arm's state
//! at each frame's instant (its last slot) through the master's clock-offset estimate. So a
//! window shifted by one sample, a renamed feature or a wrong shape fails. The round trip
//! exports the whole master recording as one episode and finds every 1 kHz sample of it in
//! the windows' valid slots, in order, once.
//!
//! The `lerobot` package lives in a venv that `.ci/setup` installs; without it the test
//! fails naming `.ci/setup`, unless `TELEOP_SKIP` names `lerobot`: then it skips, loudly.

mod deploy_common;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use teleop_lab::export::{export, EpisodeRule, ExportOptions};
use teleop_lab::programs::{free_tcp_port, program, spawn_slave, ChildGuard};
use teleop_protocol::stats::{clock_offset::ClockOffset, Exchange};
use teleop_record::messages::{
    EngagementName, EngagementRecord, ForceRecord, StateRecordOwned, TOPIC_ENGAGEMENT, TOPIC_FORCE,
    TOPIC_STATE,
};
use teleop_record::{read_recording, Recording};

const FPS: u32 = 50;
const W: usize = (1000 / FPS) as usize;
const MS: u64 = 1_000_000;

/// The venv's Python with `lerobot` importable, or why not.
fn lerobot_python() -> Result<PathBuf, String> {
    let python = match std::env::var_os("TELEOP_LEROBOT_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => {
            let cache = std::env::var_os("XDG_CACHE_HOME")
                .map(PathBuf::from)
                .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
                .ok_or("has no cache folder (neither XDG_CACHE_HOME nor HOME is set)")?;
            cache.join("teleop-lerobot/venv/bin/python")
        }
    };
    if !python.is_file() {
        return Err(format!("is not installed ({} missing)", python.display()));
    }
    let ok = Command::new(&python)
        .args(["-c", "import lerobot.datasets.lerobot_dataset"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        Ok(python)
    } else {
        Err(format!("does not import in {}", python.display()))
    }
}

/// A real session: a simulated slave and master over loopback, both recording.
fn record_session(dir: &Path, seconds: &str) -> (PathBuf, PathBuf) {
    let (m, s) = (dir.join("master.mcap"), dir.join("slave.mcap"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let mut slave = spawn_slave(&endpoint, "sim", &["--record", s.to_str().unwrap()]).unwrap();
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Command::new(program("teleop-master").unwrap())
            .args([
                "run",
                "--quiet",
                "--device",
                "sim",
                "--script",
                "experiment-a",
            ])
            .args(["--connect", &endpoint, "--seconds", seconds, "--record"])
            .arg(&m)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let status = master
        .wait_timeout(std::time::Duration::from_secs(60))
        .unwrap()
        .expect("the master ends with its --seconds");
    assert!(status.success(), "the master failed: {status}");
    slave.stop(std::time::Duration::from_secs(5)).unwrap();
    (m, s)
}

/// The master's ticks as recorded: (servo time, force), in order.
fn ticks(master: &Recording) -> Vec<(u64, [f64; 3])> {
    let mut t: Vec<(u64, [f64; 3])> = master
        .topic::<ForceRecord>(TOPIC_FORCE)
        .unwrap()
        .into_iter()
        .map(|(t, f)| (t, f.force_n))
        .collect();
    t.sort_by_key(|x| x.0);
    t
}

/// The documented slot rule, written again here: each tick of `[start, end)` in order takes
/// its nearest 1 ms slot, or the one after the previous tick's.
fn slots(ticks: &[(u64, [f64; 3])], start: u64, end: u64) -> Vec<(usize, usize)> {
    let mut next = 0usize;
    let mut out = Vec::new();
    for (i, (t, _)) in ticks.iter().enumerate() {
        if *t < start || *t >= end {
            continue;
        }
        let s = (((t - start) as f64 / MS as f64).round() as usize).max(next);
        out.push((s, i));
        next = s + 1;
    }
    out
}

#[test]
fn lerobot_loads_the_export_and_its_frames_are_the_recordings_samples() {
    let Some(python) = deploy_common::tool_or_skip(
        "lerobot",
        lerobot_python(),
        "lerobot_loads_the_export_and_its_frames_are_the_recordings_samples",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (m_path, s_path) = record_session(dir.path(), "4");
    let (m, s) = (
        read_recording(&m_path).unwrap(),
        read_recording(&s_path).unwrap(),
    );

    // Engagement episodes of the two recordings merged.
    let out = dir.path().join("dataset");
    let task = "follow the script";
    let summary = export(&ExportOptions {
        recordings: vec![m_path.clone(), s_path.clone()],
        out: out.clone(),
        fps: FPS,
        task: task.into(),
        episodes: EpisodeRule::Engagement,
        force: false,
    })
    .unwrap();
    assert_eq!(summary.episodes, 1, "experiment-a engages once");
    assert_eq!(summary.robot_type, "baxter_left");

    // Independently: the engagement's start, the ticks, the clock offset, the states.
    let start = m
        .topic::<EngagementRecord>(TOPIC_ENGAGEMENT)
        .unwrap()
        .into_iter()
        .find(|(_, e)| e.engagement == EngagementName::Engaged)
        .expect("the master engaged")
        .0;
    let ticks = ticks(&m);
    let offset = ClockOffset::default();
    let master_states: Vec<(u64, StateRecordOwned)> = m.topic(TOPIC_STATE).unwrap();
    for (arrived, st) in &master_states {
        offset.observe(&Exchange {
            sent_ns: st.echo_sent_ns,
            peer_recv_ns: st.slave_recv_ns,
            peer_sent_ns: st.slave_sent_ns,
            recv_ns: *arrived,
        });
    }
    let theta = offset.offset_ns().expect("the master saw exchanges");
    let mut seen = HashSet::new();
    let mut states: Vec<(u64, [f64; 7])> = master_states
        .into_iter()
        .chain(s.topic::<StateRecordOwned>(TOPIC_STATE).unwrap())
        .filter(|(_, st)| seen.insert((st.seq, st.slave_sent_ns)))
        .map(|(_, st)| ((st.slave_sent_ns as i64 - theta) as u64, st.q_rad))
        .collect();
    states.sort_by_key(|x| x.0);
    let placed = slots(&ticks, start, u64::MAX);
    let frames = summary.frames;
    // Engaged from the first round trip after the press (0.5 s into the script; later on a
    // loaded machine) to the master's end at 4 s.
    let engaged_s = frames as f64 / FPS as f64;
    assert!(
        (2.0..3.6).contains(&engaged_s),
        "{frames} frames: {engaged_s} s engaged"
    );

    let frame_check = |k: usize| {
        let mut window = Vec::with_capacity(W);
        let mut held: Option<[f64; 3]> = None;
        let mut valid = Vec::with_capacity(W);
        for slot in k * W..(k + 1) * W {
            valid.push(if placed.iter().any(|(s, _)| *s == slot) {
                1.0f32
            } else {
                0.0
            });
            if let Some((_, i)) = placed.iter().rev().find(|(s, _)| *s <= slot) {
                held = Some(ticks[*i].1);
            }
            window.push(held.unwrap_or(ticks[placed[0].1].1).map(|v| v as f32));
        }
        let instant = start + ((k + 1) * W - 1) as u64 * MS;
        let q = states
            .iter()
            .rev()
            .find(|(t, _)| *t <= instant)
            .expect("a state before the frame")
            .1;
        serde_json::json!({
            "episode": 0,
            "frame": k,
            "q_rad": q.map(|v| v as f32),
            "force_window_n": window,
            "window_valid": valid,
        })
    };
    let expected = serde_json::json!({
        "frames": frames,
        "episodes": 1,
        "fps": FPS,
        "robot_type": "baxter_left",
        "task": task,
        "features": summary.features,
        "shapes": {
            "observation.state": [14],
            "action": [7],
            "action.joint_targets": [7],
            "observation.operator.stylus_angles": [6],
            "observation.operator.stylus_pose": [7],
            "observation.operator.buttons": [2],
            "observation.operator.force": [3],
            "observation.force_window": [W, 3],
            "observation.stylus_window": [W, 6],
            "observation.stylus_position_window": [W, 3],
            "observation.window_valid": [W],
            "observation.arm_position_window": [W, 3],
            "observation.link": [4],
            "timestamp": [],
            "frame_index": [],
            "episode_index": [],
            "index": [],
            "task_index": [],
        },
        "frames_to_check": [frame_check(1), frame_check(frames / 2), frame_check(frames - 2)],
    });
    let exp_path = dir.path().join("expected.json");
    std::fs::write(&exp_path, serde_json::to_vec(&expected).unwrap()).unwrap();
    run_check(&python, &out, &exp_path);

    // Round trip: the whole master recording as one episode holds every 1 kHz sample.
    let whole = dir.path().join("whole");
    let summary = export(&ExportOptions {
        recordings: vec![m_path.clone()],
        out: whole.clone(),
        fps: FPS,
        task: task.into(),
        episodes: EpisodeRule::Recording,
        force: false,
    })
    .unwrap();
    let expected = serde_json::json!({
        "frames": summary.frames,
        "episodes": 1,
        "fps": FPS,
        "robot_type": "baxter_left",
        "task": task,
        "features": summary.features,
        "shapes": {"observation.force_window": [W, 3]},
        "frames_to_check": [],
        "all_tick_ns": ticks.iter().map(|t| t.0).collect::<Vec<_>>(),
        "all_forces_n": ticks.iter().map(|t| t.1.map(|v| v as f32)).collect::<Vec<_>>(),
    });
    std::fs::write(&exp_path, serde_json::to_vec(&expected).unwrap()).unwrap();
    run_check(&python, &whole, &exp_path);
    // Two episodes (each recording whole): LeRobot finds each episode's frames and the
    // statistics of both aggregate to the dataset's.
    let two = dir.path().join("two");
    let summary2 = export(&ExportOptions {
        recordings: vec![m_path.clone(), s_path.clone()],
        out: two.clone(),
        fps: FPS,
        task: task.into(),
        episodes: EpisodeRule::Recording,
        force: false,
    })
    .unwrap();
    assert_eq!(summary2.episodes, 2);
    let expected = serde_json::json!({
        "frames": summary2.frames,
        "episodes": 2,
        "fps": FPS,
        "robot_type": "baxter_left",
        "task": task,
        "features": summary2.features,
        "shapes": {"observation.state": [14], "observation.arm_position_window": [W, 3]},
        "frames_to_check": [],
    });
    std::fs::write(&exp_path, serde_json::to_vec(&expected).unwrap()).unwrap();
    run_check(&python, &two, &exp_path);

    // Only the ticks before the first state and command are outside the episode.
    assert!(
        ticks.len() - summary.samples_1khz < 500,
        "{} of {} ticks before the episode",
        ticks.len() - summary.samples_1khz,
        ticks.len()
    );
}

fn run_check(python: &Path, dataset: &Path, expected: &Path) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lerobot/check_dataset.py");
    let out = Command::new(python)
        .arg(&script)
        .arg(dataset)
        .arg(expected)
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_LEROBOT_HOME", dataset.parent().unwrap().join("hf-home"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}");
    assert!(
        out.status.success(),
        "LeRobot's check failed:\n{stdout}\n{stderr}"
    );
}
