//! A passive third peer on a teleoperation session: it subscribes to the command and state keys
//! and records every message it sees to MCAP, without taking part in the control.
//!
//! The demo and the real-process experiments use it to obtain the trajectories, errors and the
//! figures of a session run by two separate programs, exactly as a lab would tap a session from
//! a third machine.
//!
//! Besides the states and commands it records the live view's channels (the arm's frames,
//! links, ghost, force arrow, plots and log, [`crate::live_view`]) at [`VIEW_RATE_HZ`], so the
//! recording opens in Foxglove in 3-D with the layout of the live view; given a Foxglove address
//! it serves them live as well.

use crate::figures::TraceSample;
use crate::live_view::FoxgloveSink;
use crate::live_view::{
    self, FoxgloveServer, Publisher, RecordingSink, SessionTap, ViewModel, ViewSettings, ViewSink,
    ViewThread,
};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::Path;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig};
use teleop_protocol::{decode, Command, State};
use teleop_record::messages::{
    CommandRecord, StateRecord, StateRecordOwned, TOPIC_COMMAND, TOPIC_STATE,
};
use teleop_record::{read_recording, Recorder, RecorderBuilder, RecorderConfig, Recording};

/// Updates per second of the view's channels, in the recording and live.
pub const VIEW_RATE_HZ: f64 = 50.0;

/// A running observer.
#[derive(Debug)]
pub struct Observer {
    link: Link,
    recorder: Recorder,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    tap: SessionTap,
    view: ViewThread,
    server: Option<FoxgloveServer>,
}

impl Observer {
    /// Connects to `connect` (the slave's endpoint) and listens on `listen` (give it to the
    /// master as a second `--connect`: zenoh peers do not relay between other peers, so the
    /// observer must be a direct peer of both), subscribes to `keys`' command and state keys
    /// and starts recording to `path`; with `foxglove`, it serves the live view there too.
    pub async fn start(
        connect: &str,
        listen: &str,
        keys: &KeySpace,
        path: &Path,
        foxglove: Option<SocketAddr>,
    ) -> anyhow::Result<Self> {
        let server = match foxglove {
            Some(addr) => Some(FoxgloveServer::start(addr, "teleop-lab demo").await?),
            None => None,
        };
        let live = server.as_ref().map(|s| s.sink(live_view::unix_offset_ns()));
        let mut observer = Observer::start_sharing(connect, listen, keys, path, live).await?;
        observer.server = server;
        Ok(observer)
    }

    /// As [`Observer::start`], the live view going to `live`, a sink of a server the caller
    /// runs (one server for both arms of a robot: [`FoxgloveServer::start_arms`]).
    pub async fn start_sharing(
        connect: &str,
        listen: &str,
        keys: &KeySpace,
        path: &Path,
        live: Option<FoxgloveSink>,
    ) -> anyhow::Result<Self> {
        let link = Link::open(&LinkConfig {
            connect: vec![connect.to_owned()],
            listen: vec![listen.to_owned()],
            ..LinkConfig::default()
        })
        .await
        .with_context(|| format!("observer: cannot open a session to {connect}"))?;
        let mut builder = RecorderBuilder::new(RecorderConfig::default())
            .metadata("recorder", "teleop-lab observer")
            .metadata("robot", keys.robot())
            .metadata("arm", keys.arm());
        let states = builder.channel::<StateRecord>(TOPIC_STATE)?;
        let commands = builder.channel::<CommandRecord>(TOPIC_COMMAND)?;
        let mut sinks: Vec<Box<dyn ViewSink>> =
            vec![Box::new(RecordingSink::declare(&mut builder)?)];
        if let Some(s) = live {
            sinks.push(Box::new(s));
        }
        let recorder = builder.start(path)?;
        let session = link.session();
        let tap = SessionTap::declare(session, keys).await?;
        let side = match keys.arm() {
            "right" => teleop_kinematics::baxter::Side::Right,
            _ => teleop_kinematics::baxter::Side::Left,
        };
        let publisher = Publisher::new(
            ViewModel::new(ViewSettings {
                side,
                ..ViewSettings::default()
            }),
            teleop_slave::arm::sim::scene::Scene::default().world(),
        );
        let view = ViewThread::spawn(tap.queues(), publisher, sinks, VIEW_RATE_HZ)
            .context("observer: cannot start the view thread")?;
        let state_sub = session
            .declare_subscriber(keys.state())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if let Ok(s) = decode::<State>(&bytes) {
                    states.record(teleop_protocol::time::monotonic_ns(), StateRecord::from(&s));
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("observer: subscribe to states: {e}"))?;
        let cmd_sub = session
            .declare_subscriber(keys.cmd())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if let Ok(c) = decode::<Command>(&bytes) {
                    commands.record(
                        teleop_protocol::time::monotonic_ns(),
                        CommandRecord::from(&c),
                    );
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("observer: subscribe to commands: {e}"))?;
        Ok(Self {
            link,
            recorder,
            subscribers: vec![state_sub, cmd_sub],
            tap,
            view,
            server: None,
        })
    }

    /// Where the live view listens, when it serves one.
    pub fn foxglove_addr(&self) -> Option<SocketAddr> {
        self.server.as_ref().map(|s| s.local_addr())
    }

    /// Viewers connected to the live view.
    pub fn viewers(&self) -> usize {
        self.server.as_ref().map_or(0, |s| s.client_count())
    }

    /// Stops, closes the recording and returns how many messages it holds per topic.
    pub async fn finish(self) -> anyhow::Result<teleop_record::RecordingSummary> {
        for s in self.subscribers {
            let _ = s.undeclare().await;
        }
        self.tap.undeclare().await;
        self.view.finish();
        if let Some(s) = self.server {
            s.stop().await;
        }
        let _ = self.link.close().await;
        Ok(self.recorder.finish()?)
    }
}

/// The engaged part of a recorded session as a trace for the figures: the slave's target and
/// actual positions, and the eq. 10 force `K_f · error` clamped to `max_force_n`.
pub fn trace_from_recording(
    rec: &Recording,
    k_f_n_per_m: f64,
    max_force_n: f64,
) -> anyhow::Result<Vec<TraceSample>> {
    let states: Vec<(u64, StateRecordOwned)> = rec.topic(TOPIC_STATE)?;
    let t0 = states.first().map_or(0, |(t, _)| *t);
    Ok(states
        .iter()
        .filter(|(_, s)| s.mode == "engaged")
        .map(|(t, s)| {
            let mut f: [f64; 3] = s.position_error_m.map(|e| e * k_f_n_per_m);
            let n = f.iter().map(|v| v * v).sum::<f64>().sqrt();
            if n > max_force_n {
                f = f.map(|v| v * max_force_n / n);
            }
            TraceSample {
                t_s: (*t - t0) as f64 * 1e-9,
                desired_m: s.target_m(),
                slave_m: s.ee_position_m,
                force_n: f,
                device_force_n: n.min(max_force_n),
            }
        })
        .collect())
}

/// Reads a recording made by an observer (or a program) into a trace.
pub fn trace_from_file(
    path: &Path,
    k_f_n_per_m: f64,
    max_force_n: f64,
) -> anyhow::Result<(Recording, Vec<TraceSample>)> {
    let rec = read_recording(path)?;
    let trace = trace_from_recording(&rec, k_f_n_per_m, max_force_n)?;
    Ok((rec, trace))
}
