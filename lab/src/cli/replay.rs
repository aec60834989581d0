//! `teleop-lab replay FILE`: what a session recording holds, and what can be done with it
//! again — its figures re-rendered (`--figures`), or the operator's stylus trajectory written
//! as the master's replay-device CSV (`--to-csv`) so that the same hand motion can be run
//! against a slave once more (`teleop-master run --device replay --recording FILE.csv`).
//!
//! The summary lists every channel with its schema, message count, time span and rate, and
//! the recording's session metadata; a recording whose writer was killed is read up to its
//! last complete chunk and said to be truncated.
//!
//! `--foxglove HOST:PORT` plays the recording's commands and states into the live view at
//! real speed (`--speed` to change it), once a viewer has connected (`--no-wait`: at once),
//! with the same channels and layout as `teleop-lab view` (see
//! [`crate::live_view::replay`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use teleop_record::messages::{DeviceRecord, TOPIC_DEVICE};
use teleop_record::{read_recording, Recording};

/// Arguments of `teleop-lab replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A session recording (MCAP).
    pub recording: PathBuf,
    /// Also draw its figures (into --out, default next to the recording).
    #[arg(long)]
    pub figures: bool,
    /// Output folder of --figures.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the recorded stylus trajectory (the master's device samples) as the replay
    /// device's raw-angle CSV.
    #[arg(long, value_name = "FILE")]
    pub to_csv: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Play the recording into a live view served on HOST:PORT (Foxglove WebSocket).
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// With --foxglove: times real speed.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// With --foxglove: updates per second sent to the viewers, Hz.
    #[arg(long, default_value_t = 60.0)]
    pub rate_hz: f64,
    /// With --foxglove: start at once instead of waiting for a viewer to connect.
    #[arg(long)]
    pub no_wait: bool,
    /// With --foxglove: the arm shown.
    #[command(flatten)]
    pub arm: super::view::ViewArmArgs,
}

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChannelSummary {
    /// Topic.
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Messages.
    pub messages: u64,
    /// First message, s after the recording's first message.
    pub first_s: f64,
    /// Last message, s after the recording's first message.
    pub last_s: f64,
    /// Mean rate between the first and the last message, Hz (0 for fewer than two).
    pub rate_hz: f64,
}

/// What a recording holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordingSummary {
    /// The file.
    pub path: String,
    /// The writer was killed before it closed the file.
    pub truncated: bool,
    /// Session metadata.
    pub metadata: BTreeMap<String, String>,
    /// Channels with messages, by topic.
    pub channels: Vec<ChannelSummary>,
}

/// Summarises a recording read back.
pub fn summarize(path: &Path, rec: &Recording) -> RecordingSummary {
    let t0 = rec.messages.first().map_or(0, |m| m.log_time_ns);
    let mut per: BTreeMap<&str, (u64, u64, u64)> = BTreeMap::new();
    for m in &rec.messages {
        let e = per
            .entry(m.topic.as_str())
            .or_insert((0, m.log_time_ns, m.log_time_ns));
        e.0 += 1;
        e.1 = e.1.min(m.log_time_ns);
        e.2 = e.2.max(m.log_time_ns);
    }
    let channels = per
        .into_iter()
        .map(|(topic, (n, first, last))| {
            let span_s = (last - first) as f64 * 1e-9;
            ChannelSummary {
                topic: topic.to_owned(),
                schema: rec.schemas.get(topic).cloned().unwrap_or_default(),
                messages: n,
                first_s: (first - t0) as f64 * 1e-9,
                last_s: (last - t0) as f64 * 1e-9,
                rate_hz: if n > 1 && span_s > 0.0 {
                    (n - 1) as f64 / span_s
                } else {
                    0.0
                },
            }
        })
        .collect();
    RecordingSummary {
        path: path.display().to_string(),
        truncated: rec.truncated,
        metadata: rec.metadata.clone(),
        channels,
    }
}

/// The summary as text.
pub fn describe(s: &RecordingSummary) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}{}",
        s.path,
        if s.truncated {
            " (truncated: its recorder stopped abruptly; read up to the last complete chunk)"
        } else {
            ""
        }
    );
    for (k, v) in &s.metadata {
        let _ = writeln!(out, "  {k} = {v}");
    }
    let _ = writeln!(
        out,
        "  {:<28} {:<20} {:>9} {:>9} {:>9} {:>9}",
        "topic", "schema", "messages", "from (s)", "to (s)", "rate (Hz)"
    );
    for c in &s.channels {
        let _ = writeln!(
            out,
            "  {:<28} {:<20} {:>9} {:>9.3} {:>9.3} {:>9.1}",
            c.topic, c.schema, c.messages, c.first_s, c.last_s, c.rate_hz
        );
    }
    out
}

/// The recorded device samples as the replay device's raw-angle CSV
/// (`t_s,j1_rad,j2_rad,j3_rad,g1_rad,g2_rad,g3_rad,button1,button2`, times from 0, strictly
/// increasing). Errors when the recording has no device samples (only the master records
/// them).
pub fn device_csv(rec: &Recording) -> anyhow::Result<String> {
    let samples: Vec<(u64, DeviceRecord)> = rec.topic(TOPIC_DEVICE)?;
    anyhow::ensure!(
        !samples.is_empty(),
        "the recording has no device samples (`{TOPIC_DEVICE}`): record with `teleop-master run --record`"
    );
    let t0 = samples[0].0;
    let mut out = String::from("t_s,j1_rad,j2_rad,j3_rad,g1_rad,g2_rad,g3_rad,button1,button2\n");
    let mut last: Option<u64> = None;
    for (t, d) in &samples {
        if last.is_some_and(|l| *t <= l) {
            continue;
        }
        last = Some(*t);
        let _ = write!(out, "{:.9}", (*t - t0) as f64 * 1e-9);
        for v in d.joints_rad.iter().chain(&d.gimbal_rad) {
            // Round-trip exact: the replay device plays these back verbatim.
            let _ = write!(out, ",{v:?}");
        }
        let _ = writeln!(out, ",{},{}", u8::from(d.button1), u8::from(d.button2));
    }
    Ok(out)
}

/// Runs `teleop-lab replay`.
pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let rec = read_recording(&args.recording)?;
    let summary = summarize(&args.recording, &rec);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", describe(&summary));
    }
    if let Some(csv) = &args.to_csv {
        let text = device_csv(&rec).with_context(|| args.recording.display().to_string())?;
        std::fs::write(csv, &text).with_context(|| format!("cannot write {}", csv.display()))?;
        println!(
            "wrote {} ({} device samples)",
            csv.display(),
            text.lines().count() - 1
        );
    }
    if args.figures {
        let out = args.out.clone().unwrap_or_else(|| {
            args.recording
                .parent()
                .map(|p| p.to_path_buf())
                .unwrap_or_default()
        });
        for f in super::figures::draw(&rec, &out, None, None)? {
            println!("wrote {}", f.display());
        }
    }
    if let Some(addr) = &args.foxglove {
        serve(&args, &rec, addr)?;
    }
    Ok(())
}

/// Plays `rec` into a live view on `addr` (see the module's documentation).
fn serve(args: &ReplayArgs, rec: &Recording, addr: &str) -> anyhow::Result<()> {
    use crate::live_view::{replay, FoxgloveServer, Publisher, ViewModel, ViewSink};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    super::view::check_rate_hz(args.rate_hz)?;
    anyhow::ensure!(
        args.speed.is_finite() && args.speed > 0.0,
        "--speed must be positive, not {}",
        args.speed
    );
    let addr = crate::live_view::server::parse_address(addr)?;
    let events = replay::timeline(rec).with_context(|| args.recording.display().to_string())?;
    let t0 = events.first().map_or(0, |(t, _)| *t);
    let mut publisher = Publisher::new(
        ViewModel::new(args.arm.settings()),
        args.arm.scene()?.world(),
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let (speed, rate_hz, no_wait) = (args.speed, args.rate_hz, args.no_wait);
    runtime.block_on(async move {
        let server = FoxgloveServer::start(addr, "teleop-lab replay").await?;
        eprintln!(
            "replay: serving on ws://{} (open it in Foxglove with deploy/foxglove/teleop-layout.json)",
            server.local_addr()
        );
        let stop = Arc::new(AtomicBool::new(false));
        if !no_wait {
            eprintln!("replay: waiting for a viewer to connect (Ctrl-C to give up)");
            loop {
                tokio::select! {
                    r = tokio::signal::ctrl_c() => {
                        r.context("cannot watch SIGINT")?;
                        server.stop().await;
                        return anyhow::Ok(());
                    }
                    _ = tokio::time::sleep(std::time::Duration::from_millis(100)) => {}
                }
                if server.client_count() > 0 {
                    break;
                }
            }
        }
        // Stamps as if the session were happening now.
        let unix_now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let mut sink = server.sink(unix_now_ns - t0 as i64);
        let stop_play = Arc::clone(&stop);
        let playing = tokio::task::spawn_blocking(move || {
            let mut sinks: [&mut dyn ViewSink; 1] = [&mut sink];
            replay::play(&events, &mut publisher, &mut sinks, speed, rate_hz, &stop_play)
        });
        tokio::pin!(playing);
        let totals = tokio::select! {
            r = &mut playing => r,
            r = tokio::signal::ctrl_c() => {
                r.context("cannot watch SIGINT")?;
                stop.store(true, Ordering::Release);
                playing.await
            }
        }
        .context("the replay thread panicked")??;
        // The server sends from per-viewer queues: give the last updates a moment to leave
        // before stopping it, or a viewer misses the end of the recording.
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
        server.stop().await;
        eprintln!(
            "replay: {} messages ({:.1} s of recording) in {} updates",
            totals.messages, totals.recorded_s, totals.updates
        );
        anyhow::Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_record::RecordedMessage;

    fn device_message(t: u64, b1: bool) -> RecordedMessage {
        RecordedMessage {
            topic: TOPIC_DEVICE.into(),
            log_time_ns: t,
            value: serde_json::to_value(DeviceRecord {
                joints_rad: [0.1, -0.2, 0.3 + t as f64 * 1e-10],
                gimbal_rad: [0.4, 0.5, 0.6],
                button1: b1,
                button2: false,
                calibrated: true,
            })
            .unwrap(),
        }
    }

    #[test]
    fn device_samples_become_a_replayable_csv() {
        let rec = Recording {
            messages: vec![
                device_message(5_000_000, false),
                device_message(6_000_000, true),
                device_message(6_000_000, true),
                device_message(7_000_000, true),
            ],
            ..Recording::default()
        };
        let csv = device_csv(&rec).unwrap();
        let parsed = teleop_master::device::recording::Recording::parse(&csv).unwrap();
        assert_eq!(parsed.samples.len(), 3, "the duplicate time is skipped");
        assert_eq!(parsed.samples[0].values[..2], [0.1, -0.2]);
        assert_eq!(parsed.samples[1].buttons, Some([true, false]));
        assert!((parsed.samples[2].t_s - 0.002).abs() < 1e-12);
    }

    #[test]
    fn a_recording_without_device_samples_says_so() {
        let err = device_csv(&Recording::default()).unwrap_err().to_string();
        assert!(err.contains("/teleop/device"), "{err}");
    }

    #[test]
    fn the_summary_counts_channels_and_rates() {
        let rec = Recording {
            messages: (0..11)
                .map(|i| device_message(i * 1_000_000, true))
                .collect(),
            ..Recording::default()
        };
        let s = summarize(Path::new("x.mcap"), &rec);
        assert_eq!(s.channels.len(), 1);
        assert_eq!(s.channels[0].messages, 11);
        assert!((s.channels[0].rate_hz - 1000.0).abs() < 1e-6);
        assert!(describe(&s).contains("/teleop/device"));
    }
}
