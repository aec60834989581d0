//! Recording a slave session to MCAP (`teleop-slave run --record FILE`).
//!
//! The control thread and the command callback only push `Copy` records into the
//! recorder's bounded lock-free queues ([`SlaveTaps`], reached through a `OnceLock` in
//! [`Shared`]: one atomic load per tick when no recording runs). A full queue drops the value
//! and counts it; the counts are reported when the recording finishes. A sampler thread
//! records the slave's counters periodically, off the control thread.
//!
//! Channels: commands received ([`TOPIC_COMMAND`], every decoded one, stamped with its arrival
//! time, before the sequence filter), commands the controller applied
//! ([`TOPIC_COMMAND_APPLIED`]), states sent ([`TOPIC_STATE`]), control ticks with their period
//! and joint targets ([`TOPIC_SLAVE_TICK`]) and counters ([`TOPIC_SLAVE_STATS`]); and, made by
//! the writer thread from the recorded states (never on the control thread), the arm's 3-D
//! channels of the live view at 50 Hz ([`teleop_record::foxglove`]: frames, links and the
//! simulator's scene, the commanded pose; no force arrow, since the slave does not know the
//! master's `K_f`), so the recording opens in Foxglove with the live view's layout.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_protocol::time::monotonic_ns;
use teleop_record::foxglove::ArmRecording;
use teleop_record::messages::{
    SlaveStatsRecord, TOPIC_COMMAND, TOPIC_COMMAND_APPLIED, TOPIC_SLAVE_STATS, TOPIC_SLAVE_TICK,
    TOPIC_STATE,
};
use teleop_record::{
    ChannelWriter, RecordError, Recorder, RecorderBuilder, RecorderConfig, RecordingSummary,
};

use super::Shared;

pub use crate::shared::SlaveTaps;

/// A slave recording in progress.
#[derive(Debug)]
pub struct SlaveRecording {
    recorder: Option<Recorder>,
    path: PathBuf,
    stop: Arc<AtomicBool>,
    sampler: Option<JoinHandle<()>>,
}

/// One sample of the slave's counters.
pub fn stats_record(shared: &Shared) -> SlaveStatsRecord {
    let p = shared.periods.summary().us();
    SlaveStatsRecord {
        ticks: shared.ticks.load(Ordering::Relaxed),
        period_p50_us: p.p50_us,
        period_p99_us: p.p99_us,
        period_max_us: p.max_us,
        commands_accepted: shared.command_filter.accepted(),
        commands_filtered: shared.command_filter.filtered(),
        decode_errors: shared.decode_errors.load(Ordering::Relaxed),
        master_alive: shared.peer_alive.load(Ordering::Acquire),
    }
}

impl SlaveRecording {
    /// Creates `path`, declares the channels, hands the taps to `shared` (before the control
    /// thread and the network start, or while they run: they pick them up on their next
    /// tick) and starts the writer and the counter sampler (every `stats_interval`); `arm`
    /// draws the 3-D channels from the states.
    ///
    /// A second recording on the same `shared` is refused.
    pub fn start(
        path: &Path,
        metadata: &[(String, String)],
        shared: &Arc<Shared>,
        stats_interval: Duration,
        arm: ArmRecording,
    ) -> Result<SlaveRecording, RecordError> {
        let mut b = RecorderBuilder::new(RecorderConfig::default())
            .metadata("recorder", "teleop-slave")
            .metadata("version", env!("CARGO_PKG_VERSION"));
        for (k, v) in metadata {
            b = b.metadata(k, v);
        }
        let taps = SlaveTaps {
            commands_received: b.channel(TOPIC_COMMAND)?,
            commands_applied: b.channel(TOPIC_COMMAND_APPLIED)?,
            states: b.channel_deriving(TOPIC_STATE, arm)?,
            ticks: b.channel(TOPIC_SLAVE_TICK)?,
        };
        let stats: ChannelWriter<SlaveStatsRecord> = b.channel(TOPIC_SLAVE_STATS)?;
        let io_err = |source| RecordError::Io {
            path: path.display().to_string(),
            source,
        };
        if shared.taps.get().is_some() {
            return Err(io_err(std::io::Error::other(
                "this slave is already recording",
            )));
        }
        let recorder = b.start(path)?;
        let _ = shared.taps.set(taps);
        let stop = Arc::new(AtomicBool::new(false));
        let (t_stop, t_shared) = (Arc::clone(&stop), Arc::clone(shared));
        let sampler = std::thread::Builder::new()
            .name("stats-sampler".into())
            .spawn(move || {
                while !t_stop.load(Ordering::Relaxed) {
                    stats.record(monotonic_ns(), stats_record(&t_shared));
                    std::thread::park_timeout(stats_interval);
                }
                stats.record(monotonic_ns(), stats_record(&t_shared));
            })
            .map_err(io_err)?;
        Ok(SlaveRecording {
            recorder: Some(recorder),
            path: path.to_owned(),
            stop,
            sampler: Some(sampler),
        })
    }

    /// Where the recording goes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Takes a last counter sample, drains every queue and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        self.stop_sampler(true);
        match self.recorder.take() {
            Some(r) => r.finish(),
            None => Ok(RecordingSummary::default()),
        }
    }

    fn stop_sampler(&mut self, wait: bool) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(s) = self.sampler.take() {
            s.thread().unpark();
            if wait {
                let _ = s.join();
            }
        }
    }
}

impl Drop for SlaveRecording {
    fn drop(&mut self) {
        self.stop_sampler(false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::kinematic::KinematicArm;
    use crate::arm::model::ArmModel;
    use crate::config::RawConfig;
    use crate::control::Controller;
    use crate::runtime::{run_control_loop, LoopConfig};
    use teleop_kinematics::baxter::Side;
    use teleop_record::foxglove::{ArmPicture, World};
    use teleop_record::messages::{SlaveTickRecord, StateRecordOwned};

    fn drawing() -> ArmRecording {
        ArmRecording::new(
            ArmPicture::new(
                Side::Left,
                teleop_kinematics::baxter::BaxterLengths::Urdf,
                None,
            ),
            World::default(),
        )
    }

    #[test]
    fn the_control_loop_records_its_ticks_and_states() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        let cfg = RawConfig::default().validate(Side::Left).unwrap();
        let shared = Arc::new(Shared::new());
        let rec = SlaveRecording::start(
            &path,
            &[("arm".into(), "kinematic".into())],
            &shared,
            Duration::from_millis(20),
            drawing(),
        )
        .unwrap();
        assert!(
            SlaveRecording::start(
                &dir.path().join("b.mcap"),
                &[],
                &shared,
                Duration::from_secs(1),
                drawing(),
            )
            .is_err(),
            "a second recording on the same slave"
        );
        let arm = KinematicArm::new(ArmModel::baxter(), cfg.kinematic.clone()).unwrap();
        let controller = Controller::new(cfg.control);
        let stop = Arc::clone(&shared.stop);
        let stopper = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            stop.store(true, Ordering::Release);
        });
        let report = run_control_loop(arm, controller, &shared, LoopConfig::default(), None);
        stopper.join().unwrap();
        let summary = rec.finish().unwrap();
        assert_eq!(summary.dropped.values().sum::<u64>(), 0);
        let r = teleop_record::read_recording(&path).unwrap();
        assert!(!r.truncated);
        assert_eq!(r.metadata["recorder"], "teleop-slave");
        let ticks: Vec<(u64, SlaveTickRecord)> = r.topic(TOPIC_SLAVE_TICK).unwrap();
        assert_eq!(ticks.len() as u64, report.ticks);
        assert!(ticks.iter().skip(1).all(|(_, t)| t.period_ns > 0));
        let states: Vec<(u64, StateRecordOwned)> = r.topic(TOPIC_STATE).unwrap();
        assert_eq!(states.len() as u64, report.ticks);
        assert!(
            r.topic::<SlaveStatsRecord>(TOPIC_SLAVE_STATS)
                .unwrap()
                .len()
                >= 2
        );
    }
}
