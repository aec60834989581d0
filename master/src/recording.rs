//! Recording a master session to MCAP (`teleop-master run --record FILE`).
//!
//! Why an observer of the servo rather than code inside it: the servo is the 1 kHz path and
//! must stay as it is with or without a recording. [`TickRecorder`] is handed each tick's
//! output by the servo (the force, the command it issued, the slave state it read), so it
//! never reads the mailboxes again, and pushes `Copy` records into the recorder's bounded
//! queues. A push never blocks or allocates; a full queue drops the value and counts it,
//! and the counts are reported when the recording finishes. A small sampler thread records
//! the link statistics periodically, off the haptic thread.
//!
//! Channels: commands the controller issued ([`TOPIC_COMMAND`], stamped with their send time;
//! the network side publishes the newest at `command_rate_hz`), the states the servo took
//! from its mailbox ([`TOPIC_STATE`], stamped with their arrival time; a state replaced
//! before the next tick read it is not recorded), forces rendered ([`TOPIC_FORCE`]),
//! device samples ([`TOPIC_DEVICE`]), engagement changes ([`TOPIC_ENGAGEMENT`]) and link
//! statistics ([`TOPIC_LINK`]); and, made by the writer thread from the recorded states (never
//! on the haptic thread), the arm's 3-D channels of the live view at 50 Hz
//! ([`teleop_record::foxglove`]: frames, links, the commanded pose and the force drawn with
//! this master's `K_f`), so the recording opens in Foxglove with the live view's layout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_kinematics::baxter::BaxterLengths;
use teleop_record::foxglove::{ArmPicture, ArmRecording, ForceDrawing, World};
use teleop_record::messages::{
    CommandRecord, DeviceRecord, EngagementName, EngagementRecord, ForceRecord, LinkRecord,
    StateRecord, TOPIC_COMMAND, TOPIC_DEVICE, TOPIC_ENGAGEMENT, TOPIC_FORCE, TOPIC_LINK,
    TOPIC_STATE,
};
use teleop_record::{
    ChannelWriter, RecordError, Recorder, RecorderBuilder, RecorderConfig, RecordingSummary,
};

use crate::control::Engagement;
use crate::net::NetStats;
use crate::tick::{Tick, TickObserver};

/// The producer handles the haptic thread records through.
#[derive(Debug, Clone)]
pub struct MasterChannels {
    commands: ChannelWriter<CommandRecord>,
    states: ChannelWriter<StateRecord>,
    forces: ChannelWriter<ForceRecord>,
    device: ChannelWriter<DeviceRecord>,
    engagement: ChannelWriter<EngagementRecord>,
}

/// What to record besides the servo's own channels.
#[derive(Debug, Clone)]
pub struct SessionInfo {
    /// Key/values for the recording's `session` metadata (device, script, mode, …).
    pub metadata: Vec<(String, String)>,
    /// Period of the link-statistics samples.
    pub link_interval: Duration,
    /// How the arm's 3-D channels draw the slave's arm.
    pub drawing: ArmPicture,
}

impl SessionInfo {
    /// The metadata of a `teleop-master run`: device, script, mode, `K_f` and the force
    /// limit in use (the figures draw with the latter two), the arm's side, and the
    /// configured interval. The
    /// arm is drawn as the configured side with the slave's default lengths (the URDF's: the
    /// master does not know the slave's model) and the force with the same `K_f` and limit.
    pub fn for_run(
        device: &str,
        script: &str,
        cfg: &crate::config::MasterConfig,
        max_force_n: f64,
    ) -> SessionInfo {
        SessionInfo {
            metadata: vec![
                ("device".into(), device.into()),
                ("script".into(), script.into()),
                (
                    "mode".into(),
                    crate::control::mode_name(cfg.control.mode).into(),
                ),
                (
                    "k_f_n_per_m".into(),
                    cfg.control.force.k_f_n_per_m.to_string(),
                ),
                ("max_force_n".into(), max_force_n.to_string()),
                // The arm this master drives, as the slave names it (a dataset's robot type).
                ("side".into(), cfg.arm.as_str().into()),
            ],
            link_interval: cfg.record.stats_interval,
            drawing: ArmPicture::new(
                cfg.arm,
                BaxterLengths::Urdf,
                Some(ForceDrawing {
                    k_f_n_per_m: cfg.control.force.k_f_n_per_m,
                    max_force_n,
                }),
            ),
        }
    }
}

/// A master recording in progress: the MCAP writer and the link sampler.
#[derive(Debug)]
pub struct MasterRecording {
    recorder: Option<Recorder>,
    path: PathBuf,
    stop: Arc<AtomicBool>,
    sampler: Option<JoinHandle<()>>,
}

impl MasterRecording {
    /// Creates `path`, declares the channels and starts the writer and the link sampler.
    /// Returns the recording and the channels to hand to [`TickRecorder::new`].
    pub fn start(
        path: &Path,
        info: &SessionInfo,
        net_stats: Arc<NetStats>,
    ) -> Result<(MasterRecording, MasterChannels), RecordError> {
        let mut b = RecorderBuilder::new(RecorderConfig::default())
            .metadata("recorder", "teleop-master")
            .metadata("version", env!("CARGO_PKG_VERSION"));
        for (k, v) in &info.metadata {
            b = b.metadata(k, v);
        }
        let channels = MasterChannels {
            commands: b.channel(TOPIC_COMMAND)?,
            // The master does not know the slave's surroundings: the arm alone.
            states: b.channel_deriving(
                TOPIC_STATE,
                ArmRecording::new(info.drawing.clone(), World::default()),
            )?,
            forces: b.channel(TOPIC_FORCE)?,
            device: b.channel(TOPIC_DEVICE)?,
            engagement: b.channel(TOPIC_ENGAGEMENT)?,
        };
        let link: ChannelWriter<LinkRecord> = b.channel(TOPIC_LINK)?;
        let recorder = b.start(path)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (t_stop, interval) = (Arc::clone(&stop), info.link_interval);
        let sampler = std::thread::Builder::new()
            .name("link-sampler".into())
            .spawn(move || {
                while !t_stop.load(Ordering::Relaxed) {
                    link.record(crate::net::clock(), link_record(&net_stats));
                    std::thread::park_timeout(interval);
                }
                link.record(crate::net::clock(), link_record(&net_stats));
            })
            .map_err(|source| RecordError::Io {
                path: path.display().to_string(),
                source,
            })?;
        Ok((
            MasterRecording {
                recorder: Some(recorder),
                path: path.to_owned(),
                stop,
                sampler: Some(sampler),
            },
            channels,
        ))
    }

    /// Where the recording goes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Takes a last link sample, drains every queue and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(s) = self.sampler.take() {
            s.thread().unpark();
            let _ = s.join();
        }
        match self.recorder.take() {
            Some(r) => r.finish(),
            None => Ok(RecordingSummary::default()),
        }
    }
}

impl Drop for MasterRecording {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(s) = self.sampler.take() {
            s.thread().unpark();
        }
    }
}

/// How a finished recording went, for the end-of-run summary.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordingReport {
    /// The file.
    pub path: String,
    /// Messages written, per topic.
    pub messages: BTreeMap<String, u64>,
    /// Values dropped because a queue was full, per topic.
    pub dropped: BTreeMap<String, u64>,
    /// Why the file could not be finished, if it could not.
    pub error: Option<String>,
}

impl MasterRecording {
    /// Finishes the recording and reports how it went (an error is reported, not returned:
    /// the session itself ran).
    pub fn finish_report(self) -> RecordingReport {
        let path = self.path().display().to_string();
        match self.finish() {
            Ok(s) => RecordingReport {
                path,
                messages: s.messages,
                dropped: s.dropped,
                error: None,
            },
            Err(e) => RecordingReport {
                path,
                messages: BTreeMap::new(),
                dropped: BTreeMap::new(),
                error: Some(e.to_string()),
            },
        }
    }
}

impl std::fmt::Display for RecordingReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(e) = &self.error {
            return write!(f, "recording {} failed: {e}", self.path);
        }
        write!(
            f,
            "recorded {} messages on {} channels to {} ({} dropped)",
            self.messages.values().sum::<u64>(),
            self.messages.len(),
            self.path,
            self.dropped.values().sum::<u64>()
        )
    }
}

/// One link-statistics sample.
pub fn link_record(s: &NetStats) -> LinkRecord {
    let r = Ordering::Relaxed;
    let rtt = s.rtt.summary().us();
    let net = s.network_rtt.summary().us();
    LinkRecord {
        ready: s.ready.load(Ordering::Acquire),
        handshakes: s.handshakes.load(r),
        commands_sent: s.commands_sent.load(r),
        states_received: s.states.arrivals(),
        states_lost: s.states.lost(),
        states_reordered: s.states.reordered(),
        rtt_p50_ms: rtt.p50_us * 1e-3,
        rtt_p99_ms: rtt.p99_us * 1e-3,
        network_rtt_p50_ms: net.p50_us * 1e-3,
        network_rtt_p99_ms: net.p99_us * 1e-3,
    }
}

fn engagement_name(e: Engagement) -> EngagementName {
    match e {
        Engagement::Disengaged => EngagementName::Disengaged,
        Engagement::Engaged => EngagementName::Engaged,
        Engagement::Clutched => EngagementName::Clutched,
    }
}

/// The servo's observer that records each tick into the recorder's queues.
#[derive(Debug)]
pub struct TickRecorder {
    channels: MasterChannels,
    state_version: u64,
    last_engagement: Option<EngagementRecord>,
}

impl TickRecorder {
    /// Records into `channels`.
    pub fn new(channels: MasterChannels) -> TickRecorder {
        TickRecorder {
            channels,
            state_version: 0,
            last_engagement: None,
        }
    }
}

impl TickObserver for TickRecorder {
    fn observe(&mut self, tick: &Tick<'_>) {
        let (ch, now_ns, sample) = (&self.channels, tick.now_ns, tick.sample);
        ch.device.record(
            now_ns,
            DeviceRecord {
                joints_rad: sample.joints_rad,
                gimbal_rad: sample.gimbal_rad,
                button1: sample.buttons.button1,
                button2: sample.buttons.button2,
                calibrated: sample.calibrated,
            },
        );
        if let Some(cmd) = &tick.output.command {
            ch.commands.record(cmd.sent_ns, CommandRecord::from(cmd));
        }
        if let Some((v, r)) = tick.state.filter(|(v, _)| *v > self.state_version) {
            self.state_version = v;
            ch.states.record(r.recv_ns, StateRecord::from(&r.msg));
        }
        let t = &tick.output.telemetry;
        let f = tick.output.force.force_n;
        ch.forces.record(
            now_ns,
            ForceRecord {
                force_n: [f.x, f.y, f.z],
                norm_n: (f.x * f.x + f.y * f.y + f.z * f.z).sqrt(),
                gain: t.gain,
                damping_n_s_per_m: t.damping_n_s_per_m,
                rtt_s: t.rtt_estimate_s,
                state_age_s: if t.state_age_s.is_finite() {
                    t.state_age_s
                } else {
                    -1.0
                },
                observed_energy_j: t.observed_energy_j,
                injected_damping_n_s_per_m: t.injected_damping_n_s_per_m,
                passivity_active: t.passivity_active,
            },
        );
        let engagement = EngagementRecord {
            engagement: engagement_name(t.engagement),
            engage_epoch: t.engage_epoch,
            // The link as the tick saw it, not as it is now: a record must not pair a new
            // link state with the old engagement.
            peer_ready: t.peer_ready,
        };
        if self.last_engagement != Some(engagement) {
            self.last_engagement = Some(engagement);
            ch.engagement.record(now_ns, engagement);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{ControlConfig, Controller};
    use crate::device::{DeviceButtons, DeviceSample, ServoCallback};
    use crate::servo::HapticServo;
    use crate::shared::Shared;
    use std::sync::Arc;
    use teleop_record::messages::StateRecordOwned;
    use teleop_record::read_recording;

    fn clock() -> u64 {
        0
    }

    #[test]
    fn the_record_section_is_validated() {
        let c = crate::config::MasterConfig::from_toml("[record]\npath = \"s.mcap\"\n").unwrap();
        assert_eq!(c.record.path, Some(PathBuf::from("s.mcap")));
        assert_eq!(c.record.stats_interval, Duration::from_millis(100));
        let e = crate::config::MasterConfig::from_toml("[record]\nlink_interval_s = 0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("record.link_interval_s"), "{e}");
        assert!(crate::config::MasterConfig::from_toml("[record]\nfile = \"x\"\n").is_err());
        assert_eq!(crate::config::MasterConfig::default().record.path, None);
    }

    #[test]
    fn a_recorded_servo_writes_every_channel() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mcap");
        let stats = Arc::new(NetStats::default());
        let info = SessionInfo {
            metadata: vec![("device".into(), "test".into())],
            link_interval: Duration::from_millis(10),
            drawing: ArmPicture::new(
                teleop_kinematics::baxter::Side::Left,
                BaxterLengths::Urdf,
                None,
            ),
        };
        let (rec, ch) = MasterRecording::start(&path, &info, Arc::clone(&stats)).unwrap();
        let shared = Arc::new(Shared::new(1_000_000));
        shared.peer_ready.store(true, Ordering::Release);
        let controller = Controller::new(ControlConfig::default(), None).unwrap();
        let mut servo = HapticServo::with_observer(
            controller,
            Arc::clone(&shared),
            clock,
            TickRecorder::new(ch),
        );
        let sample = DeviceSample {
            joints_rad: [0.0, 0.3, 0.6],
            gimbal_rad: [0.0, 0.0, 0.0],
            buttons: DeviceButtons {
                button1: true,
                button2: false,
            },
            calibrated: true,
        };
        let mut state = teleop_protocol::State {
            mode: teleop_protocol::SlaveMode::Engaged,
            ..Default::default()
        };
        for tick in 0..200u64 {
            let now = 1_000_000 * (tick + 1);
            let mut s = sample;
            // Released for the first ticks, then pressed: one engagement.
            s.buttons.button1 = tick >= 10;
            if tick % 2 == 0 {
                state.seq += 1;
                shared.state.store(teleop_protocol::link::Received {
                    msg: state,
                    recv_ns: now,
                });
            }
            servo.servo(&s, now);
        }
        std::thread::sleep(Duration::from_millis(30));
        let summary = rec.finish().unwrap();
        assert_eq!(summary.dropped.values().sum::<u64>(), 0);
        let r = read_recording(&path).unwrap();
        assert!(!r.truncated);
        assert_eq!(r.metadata["device"], "test");
        assert_eq!(r.topic::<DeviceRecord>(TOPIC_DEVICE).unwrap().len(), 200);
        assert_eq!(r.topic::<ForceRecord>(TOPIC_FORCE).unwrap().len(), 200);
        assert_eq!(r.topic::<CommandRecord>(TOPIC_COMMAND).unwrap().len(), 200);
        assert_eq!(r.topic::<StateRecordOwned>(TOPIC_STATE).unwrap().len(), 100);
        // 100 states over 0.2 s of log time: the arm's frames at 50 Hz.
        assert_eq!(
            summary.messages[teleop_record::foxglove::TOPIC_TRANSFORMS],
            10
        );
        let e: Vec<(u64, EngagementRecord)> = r.topic(TOPIC_ENGAGEMENT).unwrap();
        let names: Vec<_> = e.iter().map(|(_, e)| e.engagement).collect();
        assert_eq!(
            names,
            vec![EngagementName::Disengaged, EngagementName::Engaged]
        );
        assert_eq!(e[1].0, 11_000_000, "engaged at the first pressed tick");
        assert!(r.topic::<LinkRecord>(TOPIC_LINK).unwrap().len() >= 2);
        let dev: Vec<(u64, DeviceRecord)> = r.topic(TOPIC_DEVICE).unwrap();
        assert_eq!(dev[0].1.joints_rad, [0.0, 0.3, 0.6]);
        assert!(!dev[0].1.button1 && dev[10].1.button1);
    }

    #[test]
    fn a_lost_link_fades_the_force_out_within_fade_s() {
        let shared = Arc::new(Shared::new(1_000_000));
        shared.peer_ready.store(true, Ordering::Release);
        // Eq. 10 with the one-port scheme: a steady error is a steady force at once (the
        // default two-port scheme builds a force on a still stylus only from its pool).
        let controller = Controller::new(ControlConfig::eq10_one_port(), None).unwrap();
        let mut servo = HapticServo::new(controller, Arc::clone(&shared), clock);
        let mut state = teleop_protocol::State {
            mode: teleop_protocol::SlaveMode::Engaged,
            position_error_m: [0.02, 0.0, 0.0],
            ..Default::default()
        };
        let sample = |b1| DeviceSample {
            joints_rad: [0.0, 0.3, 0.6],
            gimbal_rad: [0.0; 3],
            buttons: DeviceButtons {
                button1: b1,
                button2: false,
            },
            calibrated: true,
        };
        let mut now = 0;
        let mut tick = |servo: &mut HapticServo, b1: bool, answer: bool| {
            now += 1_000_000;
            if answer {
                if let Some(c) = shared.command.load() {
                    state.seq += 1;
                    state.echo_seq = c.seq;
                    state.echo_sent_ns = c.sent_ns;
                    shared.state.store(teleop_protocol::link::Received {
                        msg: state,
                        recv_ns: now,
                    });
                }
            }
            servo.servo(&sample(b1), now).force_n.norm()
        };
        tick(&mut servo, false, true);
        // Engaged, answered, past the 0.5 s ramp: a steady force.
        let mut f = 0.0;
        for _ in 0..700 {
            f = tick(&mut servo, true, true);
        }
        assert!(f > 0.5, "{f}");
        shared.peer_ready.store(false, Ordering::Release);
        let fading: Vec<f64> = (0..60).map(|_| tick(&mut servo, true, false)).collect();
        assert!(
            fading[0] > 0.5 * f && fading[0] < f,
            "{} after {f}",
            fading[0]
        );
        assert!(fading.windows(2).all(|w| w[1] <= w[0] + 1e-9), "{fading:?}");
        assert_eq!(fading[51], 0.0, "faded within fade_s = 50 ms");
        // The deadman released during a fade stops the force at once.
        shared.peer_ready.store(true, Ordering::Release);
        tick(&mut servo, false, true);
        for _ in 0..700 {
            tick(&mut servo, true, true);
        }
        shared.peer_ready.store(false, Ordering::Release);
        assert!(tick(&mut servo, true, false) > 0.0);
        assert_eq!(tick(&mut servo, false, false), 0.0);
    }
}
