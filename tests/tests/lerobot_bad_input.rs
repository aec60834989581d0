//! `teleop-lab export lerobot` on bad input (issue 29): each refusal names the problem, and
//! a failed export leaves nothing behind. The recordings are written here with the recorder
//! itself (no programs run), so the cases are exact:
//!
//! - a file that is not MCAP, an empty recording, one without states: refused by name;
//! - no engagement: refused, and exported whole with `--episodes recording`;
//! - `--fps` not dividing 1000: refused;
//! - two recordings of different sessions: refused, unless each is its own episode;
//! - an existing output: never replaced without `--force`;
//! - a truncated recording (cut mid-file, as a killed program leaves it): exported up to its
//!   last complete chunk, and said so.

use std::path::{Path, PathBuf};
use std::process::Command;

use teleop_lab::export::{export, EpisodeRule, ExportError, ExportOptions};
use teleop_lab::programs::program;
use teleop_protocol::{Command as Cmd, SlaveMode, State};
use teleop_record::messages::{
    CommandRecord, DeviceRecord, StateRecord, TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_STATE,
};
use teleop_record::{RecorderBuilder, RecorderConfig};

const MS: u64 = 1_000_000;

/// A slave-like recording of `seconds` of states (500 Hz) and commands (1 kHz), engaged
/// from 0.5 s on when `engaged`; `session` shifts the sequence numbers and times, so two
/// different values give recordings of two sessions.
fn recording(path: &Path, seconds: f64, engaged: bool, session: u64) {
    // Small chunks: a file cut in the middle loses its end, not only its index.
    let mut b = RecorderBuilder::new(RecorderConfig {
        chunk_size_bytes: 16 * 1024,
        ..RecorderConfig::default()
    })
    .metadata("recorder", "teleop-slave")
    .metadata("side", "left");
    let states = b.channel::<StateRecord>(TOPIC_STATE).unwrap();
    let commands = b.channel::<CommandRecord>(TOPIC_COMMAND).unwrap();
    let rec = b.start(path).unwrap();
    let base = session * 1_000_000_000_000;
    let n = (seconds * 1000.0) as u64;
    for i in 0..n {
        let t = base + i * MS;
        commands.record(
            t,
            CommandRecord::from(&Cmd {
                seq: session * 1_000_000 + i + 1,
                sent_ns: t,
                ..Cmd::default()
            }),
        );
        if i % 2 == 0 {
            let mode = if engaged && i >= 500 {
                SlaveMode::Engaged
            } else {
                SlaveMode::Holding
            };
            states.record(
                t,
                StateRecord::from(&State {
                    seq: session * 1_000_000 + i / 2 + 1,
                    echo_seq: session * 1_000_000 + i + 1,
                    echo_sent_ns: t,
                    slave_recv_ns: t + 100_000,
                    slave_sent_ns: t + 200_000,
                    mode,
                    ..State::default()
                }),
            );
        }
        // The recorder's queues are bounded: let its thread keep up.
        if i % 500 == 0 {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }
    rec.finish().unwrap();
}

fn options(recordings: Vec<PathBuf>, out: &Path) -> ExportOptions {
    ExportOptions {
        recordings,
        out: out.to_owned(),
        fps: 50,
        task: "t".into(),
        episodes: EpisodeRule::Engagement,
        force: false,
    }
}

/// Nothing but the given names in `dir` (no dataset, no partial folder).
fn only(dir: &Path, names: &[&str]) {
    let mut left: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    let mut want: Vec<String> = names.iter().map(|s| (*s).to_owned()).collect();
    want.sort();
    assert_eq!(left, want, "a failed export left something behind");
}

#[test]
fn each_bad_input_is_refused_by_name_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("ds");

    let text = d.join("notes.mcap");
    std::fs::write(&text, "not a recording").unwrap();
    let e = export(&options(vec![text.clone()], &out)).unwrap_err();
    assert!(matches!(e, ExportError::NotARecording { .. }), "{e}");
    assert!(e.to_string().contains("not an MCAP file"), "{e}");

    let empty = d.join("empty.mcap");
    RecorderBuilder::new(RecorderConfig::default())
        .start(&empty)
        .unwrap()
        .finish()
        .unwrap();
    let e = export(&options(vec![empty.clone()], &out)).unwrap_err();
    assert!(matches!(e, ExportError::Empty { .. }), "{e}");

    let stateless = d.join("stateless.mcap");
    let mut b = RecorderBuilder::new(RecorderConfig::default());
    let device = b.channel::<DeviceRecord>(TOPIC_DEVICE).unwrap();
    let rec = b.start(&stateless).unwrap();
    device.record(
        1,
        DeviceRecord {
            joints_rad: [0.0; 3],
            gimbal_rad: [0.0; 3],
            button1: true,
            button2: false,
            calibrated: true,
        },
    );
    rec.finish().unwrap();
    let e = export(&options(vec![stateless.clone()], &out)).unwrap_err();
    assert!(matches!(e, ExportError::NoStates { .. }), "{e}");
    assert!(e.to_string().contains("no arm states"), "{e}");

    let idle = d.join("idle.mcap");
    recording(&idle, 1.0, false, 1);
    let e = export(&options(vec![idle.clone()], &out)).unwrap_err();
    assert!(matches!(e, ExportError::NoEngagement { .. }), "{e}");
    let whole = export(&ExportOptions {
        episodes: EpisodeRule::Recording,
        ..options(vec![idle.clone()], &out)
    })
    .unwrap();
    assert_eq!(
        (whole.episodes, whole.robot_type.as_str()),
        (1, "baxter_left")
    );
    std::fs::remove_dir_all(&out).unwrap();

    let e = export(&ExportOptions {
        fps: 30,
        ..options(vec![idle.clone()], &out)
    })
    .unwrap_err();
    assert!(matches!(e, ExportError::Fps { fps: 30 }), "{e}");

    let (a, b) = (d.join("a.mcap"), d.join("b.mcap"));
    recording(&a, 2.0, true, 2);
    recording(&b, 2.0, true, 3);
    let e = export(&options(vec![a.clone(), b.clone()], &out)).unwrap_err();
    assert!(matches!(e, ExportError::DifferentSessions { .. }), "{e}");
    assert!(e.to_string().contains("--episodes recording"), "{e}");
    only(
        d,
        &[
            "notes.mcap",
            "empty.mcap",
            "stateless.mcap",
            "idle.mcap",
            "a.mcap",
            "b.mcap",
        ],
    );
    let two = export(&ExportOptions {
        episodes: EpisodeRule::Recording,
        ..options(vec![a.clone(), b.clone()], &out)
    })
    .unwrap();
    assert_eq!(two.episodes, 2);
    // Without a master's recording: no haptic windows, but the arm's, at 1 kHz.
    assert!(!two.features.iter().any(|f| f == "observation.force_window"));
    assert!(two
        .features
        .iter()
        .any(|f| f == "observation.arm_position_window"));

    // An existing output stays unless --force.
    let e = export(&options(vec![a.clone()], &out)).unwrap_err();
    assert!(matches!(e, ExportError::OutputExists { .. }), "{e}");
    assert!(out.join("meta/info.json").is_file());
    let one = export(&ExportOptions {
        force: true,
        ..options(vec![a.clone()], &out)
    })
    .unwrap();
    assert_eq!(one.episodes, 1);
    // Engaged from 0.5 s to the end of a 2 s recording: 1.5 s at 50 fps.
    assert!((one.frames as i64 - 75).abs() <= 1, "{} frames", one.frames);
}

#[test]
fn a_truncated_recording_exports_to_its_last_complete_chunk_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    recording(&full, 3.0, true, 4);
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let whole = export(&options(vec![full], &dir.path().join("a"))).unwrap();
    let part = export(&options(vec![cut.clone()], &dir.path().join("b"))).unwrap();
    assert_eq!(part.truncated, vec![cut.clone()]);
    assert!(whole.truncated.is_empty());
    assert!(
        part.frames > 0 && part.frames < whole.frames,
        "{} of {} frames",
        part.frames,
        whole.frames
    );

    // The command line says so, and names the problem of a bad --fps.
    let lab = program("teleop-lab").unwrap();
    let run = Command::new(&lab)
        .args(["export", "lerobot"])
        .arg(&cut)
        .arg("--out")
        .arg(dir.path().join("c"))
        .output()
        .unwrap();
    assert!(run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("ends without its footer"), "{stderr}");
    let run = Command::new(&lab)
        .args(["export", "lerobot"])
        .arg(&cut)
        .args(["--fps", "60", "--out"])
        .arg(dir.path().join("d"))
        .output()
        .unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("must divide 1000"), "{stderr}");
}
