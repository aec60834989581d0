//! From the model to messages: the view's channels, their schemas, and the one function that
//! turns what changed into JSON messages for any number of sinks (the Foxglove server, a
//! recording). The live view, the demo's recording and the replay all go through it, so what a
//! viewer shows live, from a file and from a replay is the same.

use serde_json::{json, Value};
use teleop_record::foxglove::{self, wkt, World, SCENE_EVERY_NS};
use teleop_record::schema::{object, FieldType};

use super::model::{ViewModel, ViewUpdate};

/// The view's channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// The arm's frames (`foxglove.FrameTransforms`), one per state shown.
    Transforms,
    /// Links, joints, table and floor (`foxglove.SceneUpdate`), fixed in their frames: sent
    /// at the start and once a second after.
    Scene,
    /// The ghost of the commanded pose and the force arrow (`foxglove.SceneUpdate`).
    Markers,
    /// Tracking error, round trip, ages, force, mode (plottable, `teleop.ViewMetrics`).
    Metrics,
    /// The joint angles and the slave's reported end effector the frames were made from
    /// (`teleop.ViewJoints`).
    Joints,
    /// Session, mode and fault changes (`foxglove.Log`).
    Log,
}

impl Topic {
    /// Every channel, in the order they are advertised.
    pub const ALL: [Topic; 6] = [
        Topic::Transforms,
        Topic::Scene,
        Topic::Markers,
        Topic::Metrics,
        Topic::Joints,
        Topic::Log,
    ];

    /// The channel's topic.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Transforms => foxglove::TOPIC_TRANSFORMS,
            Topic::Scene => foxglove::TOPIC_SCENE,
            Topic::Markers => foxglove::TOPIC_MARKERS,
            Topic::Metrics => "/teleop/view/metrics",
            Topic::Joints => "/teleop/view/joints",
            Topic::Log => "/teleop/view/log",
        }
    }

    /// The schema's name.
    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::Transforms => wkt::FRAME_TRANSFORMS,
            Topic::Scene | Topic::Markers => wkt::SCENE_UPDATE,
            Topic::Metrics => "teleop.ViewMetrics",
            Topic::Joints => "teleop.ViewJoints",
            Topic::Log => wkt::LOG,
        }
    }

    /// The JSON Schema.
    pub fn schema(self) -> Value {
        use FieldType::*;
        match self {
            Topic::Transforms => wkt::frame_transforms_schema(),
            Topic::Scene | Topic::Markers => wkt::scene_update_schema(),
            Topic::Log => wkt::log_schema(),
            Topic::Metrics => object(
                "ViewMetrics",
                &[
                    (
                        "timestamp",
                        Object(time_schema),
                        "when the view received the state",
                    ),
                    ("state_seq", Integer, "sequence number of the state"),
                    ("tracking_error_m", Number, "reported tracking error, m"),
                    (
                        "position_error_m",
                        Numbers(3),
                        "actual minus target, base frame, m",
                    ),
                    (
                        "rtt_ms",
                        Number,
                        "round trip seen from the view, ms (null before the first echo)",
                    ),
                    (
                        "command_age_ms",
                        Number,
                        "age of the command the slave acted on, ms",
                    ),
                    ("state_age_ms", Number, "age of the state at the view, ms"),
                    (
                        "force_n",
                        Number,
                        "norm of K_f times the error, clamped, while engaged, N",
                    ),
                    ("mode", String, "disabled, holding, engaged or fault"),
                    (
                        "mode_index",
                        Integer,
                        "0 disabled, 1 holding, 2 engaged, 3 fault",
                    ),
                    ("fault", String, "the slave's fault code"),
                    ("session_held", Boolean, "a master holds the arm"),
                    (
                        "master_energy_j",
                        Numbers(2),
                        "master port's energy into and out of the channel (latest command), J",
                    ),
                    (
                        "slave_energy_j",
                        Numbers(2),
                        "slave port's energy into and out of the channel (this state), J",
                    ),
                    (
                        "channel_energy_j",
                        Number,
                        "both ports' net input from the latest reports, J",
                    ),
                ],
            ),
            Topic::Joints => object(
                "ViewJoints",
                &[
                    (
                        "timestamp",
                        Object(time_schema),
                        "the same as the transforms'",
                    ),
                    ("state_seq", Integer, "sequence number of the state"),
                    ("q_rad", Numbers(7), "joint angles s0..w2, rad"),
                    (
                        "ee_position_m",
                        Numbers(3),
                        "the slave's reported end effector, base, m",
                    ),
                    ("ee_orientation_wxyz", Numbers(4), "its orientation"),
                ],
            ),
        }
    }
}

fn time_schema() -> Value {
    object(
        "Time",
        &[
            ("sec", FieldType::Integer, "seconds"),
            ("nsec", FieldType::Integer, "nanoseconds"),
        ],
    )
}

/// Where messages go. A sink must not block: the Foxglove server's queue per client drops the
/// oldest, a recording's queue drops the newest.
pub trait ViewSink: Send {
    /// What the sink adds to the model's clock to stamp messages, ns (the Foxglove server
    /// wants Unix time, a recording its own clock).
    fn stamp_offset_ns(&self) -> i64 {
        0
    }
    /// One message on `topic`, stamped `stamp_ns` (the sink's time base).
    fn log(&mut self, topic: Topic, stamp_ns: u64, json: &[u8]);
}

/// Turns the model's updates into messages.
#[derive(Debug)]
pub struct Publisher {
    model: ViewModel,
    world: World,
    last_scene_ns: Option<u64>,
    buf: Vec<u8>,
}

fn stamp(t_ns: u64, offset_ns: i64) -> u64 {
    (t_ns as i64).saturating_add(offset_ns).max(0) as u64
}

impl Publisher {
    /// A publisher of `model`'s updates, drawing `world`.
    pub fn new(model: ViewModel, world: World) -> Self {
        Self {
            model,
            world,
            last_scene_ns: None,
            buf: Vec::with_capacity(4096),
        }
    }

    /// The model, to feed it.
    pub fn model_mut(&mut self) -> &mut ViewModel {
        &mut self.model
    }

    /// The model.
    pub fn model(&self) -> &ViewModel {
        &self.model
    }

    fn emit(buf: &mut Vec<u8>, sink: &mut dyn ViewSink, topic: Topic, stamp_ns: u64, v: &Value) {
        buf.clear();
        serde_json::to_writer(&mut *buf, v).expect("a JSON value serialises");
        sink.log(topic, stamp_ns, buf);
    }

    /// Publishes what changed since the last call, `now_ns` on the model's clock: the fixed
    /// scene when it is due, the log lines, and the latest state (older states that arrived
    /// since are skipped: the view shows the newest). Returns whether a state was published.
    pub fn publish(&mut self, now_ns: u64, sinks: &mut [&mut dyn ViewSink]) -> bool {
        let scene_due = self
            .last_scene_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= SCENE_EVERY_NS);
        if scene_due {
            self.last_scene_ns = Some(now_ns);
        }
        let logs = self.model.take_logs();
        let update = self.model.update();
        for sink in sinks.iter_mut() {
            let offset = sink.stamp_offset_ns();
            if scene_due {
                let t = stamp(now_ns, offset);
                let v = self.model.picture().scene(&self.world, t);
                Self::emit(&mut self.buf, &mut **sink, Topic::Scene, t, &v);
            }
            for l in &logs {
                let t = stamp(l.t_ns, offset);
                let v = wkt::log(t, l.level, "slave", &l.message);
                Self::emit(&mut self.buf, &mut **sink, Topic::Log, t, &v);
            }
            if let Some(u) = &update {
                let t = stamp(u.t_ns, offset);
                for (topic, v) in messages(u, t) {
                    Self::emit(&mut self.buf, &mut **sink, topic, t, &v);
                }
            }
        }
        update.is_some()
    }
}

fn messages(u: &ViewUpdate, stamp: u64) -> [(Topic, Value); 4] {
    let ee = u.pose.ee_reported;
    let m = &u.metrics;
    let q = ee.rotation;
    let joints = json!({
        "timestamp": wkt::time(stamp),
        "state_seq": m.state_seq,
        "q_rad": u.q_rad,
        "ee_position_m": [ee.translation.x, ee.translation.y, ee.translation.z],
        "ee_orientation_wxyz": [q.w, q.i, q.j, q.k],
    });
    let metrics = json!({
        "timestamp": wkt::time(stamp),
        "state_seq": m.state_seq,
        "tracking_error_m": m.tracking_error_m,
        "position_error_m": m.position_error_m,
        "rtt_ms": m.rtt_ms,
        "command_age_ms": m.command_age_ms,
        "state_age_ms": m.state_age_ms,
        "force_n": m.force_n,
        "mode": m.mode,
        "mode_index": m.mode_index,
        "fault": m.fault,
        "session_held": m.session_held,
        "master_energy_j": m.master_energy_j,
        "slave_energy_j": m.slave_energy_j,
        "channel_energy_j": m.channel_energy_j,
    });
    [
        (Topic::Transforms, foxglove::transforms(&u.pose, stamp)),
        (Topic::Markers, foxglove::markers(&u.pose, stamp)),
        (Topic::Joints, joints),
        (Topic::Metrics, metrics),
    ]
}

/// A sink that keeps every message, for tests.
#[derive(Debug, Default)]
pub struct CollectSink {
    /// Added to the model's clock.
    pub offset_ns: i64,
    /// `(topic, stamp, message)` in order.
    pub messages: Vec<(Topic, u64, Value)>,
}

impl ViewSink for CollectSink {
    fn stamp_offset_ns(&self) -> i64 {
        self.offset_ns
    }
    fn log(&mut self, topic: Topic, stamp_ns: u64, json: &[u8]) {
        let v = serde_json::from_slice(json).expect("the publisher writes JSON");
        self.messages.push((topic, stamp_ns, v));
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::ViewSettings;
    use super::*;
    use teleop_protocol::{SlaveMode, State};

    #[test]
    fn a_state_becomes_frames_markers_joints_and_metrics_and_the_scene_comes_first() {
        let mut p = Publisher::new(ViewModel::new(ViewSettings::default()), World::default());
        let s = State {
            seq: 4,
            mode: SlaveMode::Engaged,
            q_rad: [0.1, -0.5, 0.0, 0.8, 0.0, 1.2, 0.0],
            ..State::default()
        };
        p.model_mut().on_state(5_000, &s);
        let mut c = CollectSink {
            offset_ns: 1000,
            ..CollectSink::default()
        };
        assert!(p.publish(6_000, &mut [&mut c]));
        let topics: Vec<Topic> = c.messages.iter().map(|m| m.0).collect();
        assert_eq!(
            topics,
            [
                Topic::Scene,
                Topic::Log,
                Topic::Log,
                Topic::Transforms,
                Topic::Markers,
                Topic::Joints,
                Topic::Metrics
            ]
        );
        assert_eq!(
            c.messages[3].1, 6_000,
            "stamped with the receipt time plus the offset"
        );
        assert_eq!(c.messages[3].2["transforms"].as_array().unwrap().len(), 9);
        assert_eq!(c.messages[6].2["mode"], "engaged");
        assert!(c.messages[6].2["rtt_ms"].is_null());
        assert!(!p.publish(7_000, &mut [&mut c]), "nothing new");
    }

    #[test]
    fn every_metrics_and_joints_field_is_in_the_schema() {
        let mut p = Publisher::new(ViewModel::new(ViewSettings::default()), World::default());
        p.model_mut().on_state(1, &State::default());
        let mut c = CollectSink::default();
        p.publish(1, &mut [&mut c]);
        for (topic, _, v) in &c.messages {
            if matches!(topic, Topic::Metrics | Topic::Joints) {
                let schema = topic.schema();
                for k in v.as_object().unwrap().keys() {
                    assert!(schema["properties"].get(k).is_some(), "{topic:?}: {k}");
                }
            }
        }
    }

    #[test]
    fn each_plot_of_the_shipped_layout_has_one_unit_which_its_title_names() {
        let layout: Value =
            serde_json::from_str(include_str!("../../../deploy/foxglove/teleop-layout.json"))
                .unwrap();
        // A field's unit is its name's suffix; the title's words for it.
        let unit = |path: &str| match path.rsplit('_').next() {
            Some("m") => "(m)",
            Some("n") => "(N)",
            Some("ms") => "(ms)",
            Some("j") => "(J)",
            Some("index") => "(0 ",
            other => panic!("{path}: no unit suffix ({other:?})"),
        };
        let mut plots = 0;
        for (id, panel) in layout["configById"].as_object().unwrap() {
            let Some(paths) = panel["paths"].as_array() else {
                continue;
            };
            plots += 1;
            let units: std::collections::BTreeSet<&str> = paths
                .iter()
                .map(|p| unit(p["value"].as_str().unwrap()))
                .collect();
            assert_eq!(units.len(), 1, "{id} mixes units: {units:?}");
            let title = panel["title"].as_str().unwrap();
            let u = units.first().unwrap();
            assert!(title.contains(u), "{id}: {title:?} does not name {u}");
        }
        assert!(plots >= 4, "{plots} plots");
    }

    #[test]
    fn the_shipped_layout_names_only_channels_that_exist() {
        let layout: Value =
            serde_json::from_str(include_str!("../../../deploy/foxglove/teleop-layout.json"))
                .unwrap();
        let names: Vec<&str> = Topic::ALL.iter().map(|t| t.name()).collect();
        for (id, panel) in layout["configById"].as_object().unwrap() {
            for p in panel["paths"].as_array().into_iter().flatten() {
                let topic = p["value"].as_str().unwrap().split('.').next().unwrap();
                // The master's force (passivity energy) is in its own recordings only.
                assert!(
                    names.contains(&topic) || topic == teleop_record::messages::TOPIC_FORCE,
                    "{id}: {topic}"
                );
            }
            for t in panel["topics"].as_object().into_iter().flatten() {
                assert!(names.contains(&t.0.as_str()), "{id}: {}", t.0);
            }
        }
        assert_eq!(
            layout["configById"]["RosOut!log"]["topicToRender"],
            Topic::Log.name()
        );
    }
}
