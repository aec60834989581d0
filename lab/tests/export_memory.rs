//! `teleop-lab export lerobot` in bounded memory (issue 29): the export of a long session
//! needs no more memory than that of a short one.
//!
//! Why a synthetic session: a real one takes its length in wall-clock time to record, and
//! what is measured here is the exporter, not the programs. The recordings are written with
//! the programs' own recorder and channel types, as a master and a slave record a session:
//! the master's 1 kHz device samples, forces and commands, the states as they arrive (0.6 ms
//! after the slave sent them), its engagement changes (an episode of 50 s every minute);
//! the slave's states, the commands as they arrive, and its 500 Hz control ticks with joint
//! targets, on a clock 5 s ahead of the master's. Both are exported merged, by the
//! `teleop-lab` binary, and its peak resident memory (`ru_maxrss` of the child) is compared.
//! Every engaged tick of the session must be in a window slot (the summary's 1 kHz
//! samples), and no slot masked: none lost or repeated over the whole session.
//!
//! `TELEOP_EXPORT_MINUTES` (default 3) sets the long session's length, the short one being
//! a minute (one whole episode); the figures are printed:
//!
//! ```sh
//! cargo test -p teleop-lab --release --test export_memory -- --nocapture
//! TELEOP_EXPORT_MINUTES=10 cargo test -p teleop-lab --release --test export_memory -- --nocapture
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use teleop_protocol::{Buttons, Command as Cmd, Pose, SlaveMode, State};
use teleop_record::messages::{
    CommandRecord, DeviceRecord, EngagementName, EngagementRecord, ForceRecord, SlaveTickRecord,
    StateRecord, TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_ENGAGEMENT, TOPIC_FORCE, TOPIC_SLAVE_TICK,
    TOPIC_STATE,
};
use teleop_record::{ChannelWriter, RecorderBuilder, RecorderConfig};

const MS: u64 = 1_000_000;
/// The slave's clock minus the master's.
const SLAVE_AHEAD_NS: u64 = 5_000_000_000;

/// Queues `value`, waiting for the writer when its queue is full (a synthetic session has
/// no real-time thread to protect, and must lose nothing).
fn push<T: teleop_record::schema::Recordable + Copy>(ch: &ChannelWriter<T>, t_ns: u64, value: T) {
    while !ch.record(t_ns, value) {
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// Whether the operator is engaged at tick `i` (ms): from 5 s into each minute to 55 s.
fn engaged_at(i: u64) -> bool {
    (5_000..55_000).contains(&(i % 60_000))
}

/// Writes `seconds` of a session: the master's recording and the slave's.
fn write_session(dir: &Path, seconds: u64) -> (PathBuf, PathBuf) {
    let (m_path, s_path) = (dir.join("master.mcap"), dir.join("slave.mcap"));
    // A queue of 128 values: the generator waits for the writer as a 1 kHz producer
    // never has to, so no channel lands in the file far behind the others (the real
    // recorder drains every 5 ms; a backlog would be a lag the export must span).
    let config = RecorderConfig {
        queue_capacity: 128,
        ..RecorderConfig::default()
    };
    let mut m = RecorderBuilder::new(config.clone()).metadata("recorder", "teleop-master");
    let device = m.channel::<DeviceRecord>(TOPIC_DEVICE).unwrap();
    let force = m.channel::<ForceRecord>(TOPIC_FORCE).unwrap();
    let m_commands = m.channel::<CommandRecord>(TOPIC_COMMAND).unwrap();
    let m_states = m.channel::<StateRecord>(TOPIC_STATE).unwrap();
    let engagement = m.channel::<EngagementRecord>(TOPIC_ENGAGEMENT).unwrap();
    let m_rec = m.start(&m_path).unwrap();
    let mut s = RecorderBuilder::new(config)
        .metadata("recorder", "teleop-slave")
        .metadata("side", "left");
    let s_states = s.channel::<StateRecord>(TOPIC_STATE).unwrap();
    let s_commands = s.channel::<CommandRecord>(TOPIC_COMMAND).unwrap();
    let ticks = s.channel::<SlaveTickRecord>(TOPIC_SLAVE_TICK).unwrap();
    let s_rec = s.start(&s_path).unwrap();

    let start_ns = 2_000_000_000u64;
    let mut engaged = None;
    for i in 0..seconds * 1000 {
        let t = start_ns + i * MS;
        let x = i as f64 * 1e-3;
        let now_engaged = engaged_at(i);
        let angle = |k: usize| (x * (0.3 + 0.1 * k as f64)).sin() * 0.5;
        push(
            &device,
            t,
            DeviceRecord {
                joints_rad: [angle(0), angle(1), angle(2)],
                gimbal_rad: [angle(3), angle(4), angle(5)],
                button1: now_engaged,
                button2: false,
                calibrated: true,
            },
        );
        let f = [angle(1), angle(2), angle(3)];
        push(
            &force,
            t,
            ForceRecord {
                force_n: f,
                norm_n: (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt(),
                gain: 1.0,
                damping_n_s_per_m: 0.0,
                rtt_s: 0.0012,
                state_age_s: 0.0008,
                observed_energy_j: 0.0,
                injected_damping_n_s_per_m: 0.0,
                passivity_active: false,
            },
        );
        let command = CommandRecord::from(&Cmd {
            seq: i + 1,
            sent_ns: t,
            pose: Pose {
                position_m: [0.6 + 0.1 * angle(0), 0.2 * angle(1), 0.1 + 0.1 * angle(2)],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
            omni_angles_rad: std::array::from_fn(angle),
            buttons: Buttons {
                operator_present: now_engaged,
                clutch: false,
            },
            ..Cmd::default()
        });
        push(&m_commands, t, command);
        push(&s_commands, t + SLAVE_AHEAD_NS + MS / 10, command);
        if engaged != Some(now_engaged) {
            engaged = Some(now_engaged);
            let name = if now_engaged {
                EngagementName::Engaged
            } else {
                EngagementName::Disengaged
            };
            push(
                &engagement,
                t,
                EngagementRecord {
                    engagement: name,
                    engage_epoch: 1,
                    peer_ready: true,
                },
            );
        }
        if i % 2 == 0 {
            let slave_sent = t + SLAVE_AHEAD_NS + 3 * MS / 10;
            let mut state = State {
                seq: i / 2 + 1,
                echo_seq: i + 1,
                echo_sent_ns: t,
                slave_recv_ns: t + SLAVE_AHEAD_NS + MS / 10,
                slave_sent_ns: slave_sent,
                mode: if now_engaged {
                    SlaveMode::Engaged
                } else {
                    SlaveMode::Holding
                },
                ..State::default()
            };
            state.q_rad = std::array::from_fn(|k| angle(k) as f32);
            state.ee_pose.position_m = [0.6 + 0.1 * angle(0), 0.2 * angle(1), 0.1];
            state.ee_pose.orientation_wxyz = [1.0, 0.0, 0.0, 0.0];
            let record = StateRecord::from(&state);
            push(&s_states, slave_sent, record);
            push(&m_states, t + 6 * MS / 10, record);
            push(
                &ticks,
                slave_sent,
                SlaveTickRecord {
                    period_ns: 2 * MS,
                    new_command: true,
                    echo_seq: i + 1,
                    has_target: true,
                    target_rad: std::array::from_fn(angle),
                },
            );
        }
    }
    m_rec.finish().unwrap();
    s_rec.finish().unwrap();
    (m_path, s_path)
}

/// What one export took: its peak resident memory and its time.
#[derive(Debug, Clone, Copy)]
struct Run {
    peak_mb: f64,
    seconds: f64,
    frames: u64,
    samples_1khz: u64,
    masked_slots: u64,
}

/// Exports the recordings with the `teleop-lab` binary and measures the child.
#[expect(
    clippy::zombie_processes,
    reason = "the child is waited for by wait4, which also gives its resource usage"
)]
fn export(recordings: &[PathBuf], out: &Path) -> Run {
    let started = Instant::now();
    let child = Command::new(env!("CARGO_BIN_EXE_teleop-lab"))
        .args(["export", "lerobot"])
        .args(recordings)
        .arg("--out")
        .arg(out)
        .arg("--json")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .unwrap();
    let pid = child.id() as libc::pid_t;
    let mut stdout = child.stdout.unwrap();
    let mut json = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut json).unwrap();
    let mut status = 0;
    // SAFETY: an all-zero rusage is valid, and the pointers are to locals that outlive the call.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(waited, pid, "wait4: {}", std::io::Error::last_os_error());
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "the export failed ({status})"
    );
    let summary: serde_json::Value = serde_json::from_str(&json).unwrap();
    Run {
        // Linux gives ru_maxrss in kB.
        peak_mb: usage.ru_maxrss as f64 / 1024.0,
        seconds: started.elapsed().as_secs_f64(),
        frames: summary["frames"].as_u64().unwrap(),
        samples_1khz: summary["samples_1khz"].as_u64().unwrap(),
        masked_slots: summary["masked_slots"].as_u64().unwrap(),
    }
}

fn file_mb(paths: &[PathBuf]) -> f64 {
    paths
        .iter()
        .map(|p| std::fs::metadata(p).unwrap().len())
        .sum::<u64>() as f64
        / 1e6
}

#[test]
fn a_long_session_exports_in_the_memory_of_a_short_one() {
    let long_minutes: f64 = std::env::var("TELEOP_EXPORT_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(3.0);
    let dir = tempfile::tempdir().unwrap();
    let mut runs = Vec::new();
    for (name, seconds) in [("short", 60u64), ("long", (long_minutes * 60.0) as u64)] {
        let sub = dir.path().join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let (m, s) = write_session(&sub, seconds);
        let recordings = vec![m, s];
        let run = export(&recordings, &sub.join("dataset"));
        eprintln!(
            "{name}: {seconds} s session, {:.0} MB of recordings, {} frames: peak {:.1} MB, {:.1} s",
            file_mb(&recordings),
            run.frames,
            run.peak_mb,
            run.seconds
        );
        // Every engaged tick once, in whole seconds of 50 frames: nothing masked.
        let engaged = (0..seconds * 1000).filter(|&i| engaged_at(i)).count() as u64;
        assert_eq!(run.samples_1khz, engaged, "1 kHz samples in the windows");
        assert_eq!(run.masked_slots, 0, "masked slots");
        assert_eq!(run.frames, engaged / 20, "frames");
        for p in &recordings {
            std::fs::remove_file(p).unwrap();
        }
        runs.push(run);
    }
    let (short, long) = (runs[0], runs[1]);
    // Measured: about the same peak for 1 and for 3 or 10 minutes (docs/lerobot.md). A
    // session held in memory adds some 35 MB a minute, so 3 minutes would pass this by far;
    // the 8 MB allow for the allocator.
    assert!(
        long.peak_mb <= 1.5 * short.peak_mb + 8.0,
        "the long session's export peaked at {:.1} MB, the short one's at {:.1} MB",
        long.peak_mb,
        short.peak_mb
    );
}
