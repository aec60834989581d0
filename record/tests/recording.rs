//! Recordings round-trip, never block the producer, and survive a killed recorder.

use serde::{Deserialize, Serialize};
use std::time::Duration;
use teleop_record::schema::{object, FieldType, Recordable};
use teleop_record::{read_recording, RecorderBuilder, RecorderConfig};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Sample {
    seq: u64,
    force_n: [f64; 3],
}

impl Recordable for Sample {
    const SCHEMA_NAME: &'static str = "test.Sample";
    fn json_schema() -> serde_json::Value {
        object(
            "Sample",
            &[
                ("seq", FieldType::Integer, "sequence"),
                ("force_n", FieldType::Numbers(3), "force, N"),
            ],
        )
    }
}

fn sample(i: u64) -> Sample {
    Sample {
        seq: i,
        force_n: [i as f64, -(i as f64), 0.5],
    }
}

#[test]
fn a_finished_recording_reads_back_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    let mut b = RecorderBuilder::new(RecorderConfig::default()).metadata("program", "test");
    let forces = b.channel::<Sample>("/master/force").unwrap();
    let other = b.channel::<Sample>("/slave/state").unwrap();
    assert!(
        b.channel::<Sample>("/master/force").is_err(),
        "duplicate topic refused"
    );
    let rec = b.start(&path).unwrap();
    for i in 0..1000 {
        assert!(forces.record(i * 1_000_000, sample(i)));
        if i % 10 == 0 {
            assert!(other.record(i * 1_000_000 + 1, sample(i)));
        }
        if i % 100 == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let summary = rec.finish().unwrap();
    assert_eq!(summary.messages["/master/force"], 1000);
    assert_eq!(summary.messages["/slave/state"], 100);
    let r = read_recording(&path).unwrap();
    assert!(!r.truncated);
    assert_eq!(r.topics(), vec!["/master/force", "/slave/state"]);
    assert_eq!(r.schemas["/master/force"], "test.Sample");
    assert_eq!(r.metadata["program"], "test");
    let got: Vec<(u64, Sample)> = r.topic("/master/force").unwrap();
    assert_eq!(got.len(), 1000);
    for (i, (t, s)) in got.iter().enumerate() {
        assert_eq!(*t, i as u64 * 1_000_000);
        assert_eq!(*s, sample(i as u64));
    }
    assert!(r
        .messages
        .windows(2)
        .all(|w| w[0].log_time_ns <= w[1].log_time_ns));
}

#[test]
fn a_full_queue_drops_and_counts_instead_of_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.mcap");
    let mut b = RecorderBuilder::new(RecorderConfig {
        queue_capacity: 4,
        ..RecorderConfig::default()
    });
    let ch = b.channel::<Sample>("/x").unwrap();
    let rec = b.start(&path).unwrap();
    let accepted = (0..10_000).filter(|&i| ch.record(i, sample(i))).count() as u64;
    assert!(ch.dropped() > 0, "a 4-deep queue cannot take 10000 at once");
    assert_eq!(accepted + ch.dropped(), 10_000);
    let summary = rec.finish().unwrap();
    assert_eq!(summary.messages["/x"], accepted);
}

#[test]
fn not_mcap_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("junk.mcap");
    std::fs::write(&path, b"definitely not an mcap file").unwrap();
    let err = read_recording(&path).unwrap_err().to_string();
    assert!(err.contains("junk.mcap"), "{err}");
}

/// The child half of `a_killed_recorder_leaves_the_flushed_chunks`: records until killed.
#[test]
#[ignore = "run as a child process by a_killed_recorder_leaves_the_flushed_chunks"]
fn child_records_until_killed() {
    let path = std::env::var("TELEOP_RECORD_CHILD_PATH").expect("path from the parent");
    let mut b = RecorderBuilder::new(RecorderConfig {
        flush_interval: Duration::from_millis(20),
        ..RecorderConfig::default()
    });
    let ch = b.channel::<Sample>("/master/force").unwrap();
    let _rec = b.start(std::path::Path::new(&path)).unwrap();
    for i in 0.. {
        ch.record(i * 1_000_000, sample(i));
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_killed_recorder_leaves_the_flushed_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let exe = std::env::current_exe().unwrap();
    let mut child = std::process::Command::new(exe)
        .args([
            "--ignored",
            "--exact",
            "child_records_until_killed",
            "--nocapture",
        ])
        .env("TELEOP_RECORD_CHILD_PATH", &path)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(600));
    // SIGKILL: no destructor, no footer.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGKILL);
    }
    child.wait().unwrap();
    let r = read_recording(&path).unwrap();
    assert!(r.truncated, "a killed recorder writes no footer");
    let got: Vec<(u64, Sample)> = r.topic("/master/force").unwrap();
    assert!(got.len() > 50, "only {} samples survived", got.len());
    for (i, (_, s)) in got.iter().enumerate() {
        assert_eq!(s.seq, i as u64, "survivors are a gap-free prefix");
    }
}
