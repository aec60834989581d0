//! The arm in Foxglove's 3-D panel, in Foxglove's well-known schemas: the frames of its joints
//! (`foxglove.FrameTransforms`, from a state's joint angles through the kinematics crate), its
//! links, the floor and the table (`foxglove.SceneUpdate`), the ghost of the commanded pose and
//! the force arrow (another `foxglove.SceneUpdate`).
//!
//! One home for both users: the live view (`teleop-lab view`, the demo's observer, the replay)
//! publishes these messages, and the programs' own recordings write them from their recorded
//! states ([`ArmRecording`], on the writer thread), so any recording opens in Foxglove with the
//! layout of the live view (`deploy/foxglove/teleop-layout.json`).
//!
//! What a state does not carry is derived: the commanded pose is the reported end effector
//! minus the reported error, with its orientation; the force drawn is `K_f · error` while the
//! slave is engaged, clamped to the peak force (the spring part of eq. 10), and only where the
//! drawing knows `K_f` ([`ForceDrawing`]: the master and the live view do, the slave does not).

pub mod scene;
pub mod wkt;

use serde_json::{json, Value};
use teleop_kinematics::baxter::{BaxterLengths, Side};
use teleop_kinematics::frame_tree::{ArmFrames, FrameLink, FRAMES};
use teleop_kinematics::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use teleop_protocol::{SlaveMode, State};

use crate::messages::StateRecord;
use crate::writer::{ChannelSpec, Derive, Derived};

pub use scene::{World, WorldBox};

/// Topic of the arm's frames (`foxglove.FrameTransforms`).
pub const TOPIC_TRANSFORMS: &str = "/arm/transforms";
/// Topic of the links, joints, floor and table (`foxglove.SceneUpdate`), fixed in their
/// frames: sent at the start and once a second after, for viewers that join later.
pub const TOPIC_SCENE: &str = "/arm/scene";
/// Topic of the commanded-pose ghost and the force arrow (`foxglove.SceneUpdate`).
pub const TOPIC_MARKERS: &str = "/arm/markers";

/// How often the fixed scene is sent again, ns.
pub const SCENE_EVERY_NS: u64 = 1_000_000_000;

/// The 3-D channels' rate in a program's recording, Hz: the rate of the demo's recorded view,
/// enough to watch, and a few hundred bytes a message instead of a state's every tick.
pub const RECORDED_RATE_HZ: f64 = 50.0;

/// How the force is drawn: the master's `K_f` and peak force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceDrawing {
    /// `K_f`, N/m.
    pub k_f_n_per_m: f64,
    /// The peak force, N.
    pub max_force_n: f64,
}

/// What a state says of the arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    /// Joint angles s0 … w2, rad.
    pub q_rad: [f64; 7],
    /// The slave's reported end effector, `base`, m.
    pub ee_position_m: [f64; 3],
    /// Its orientation `[w, x, y, z]`.
    pub ee_orientation_wxyz: [f64; 4],
    /// Actual minus target position, `base`, m.
    pub position_error_m: [f64; 3],
    /// The slave is engaged (the force is rendered).
    pub engaged: bool,
}

impl From<&State> for ArmSample {
    fn from(s: &State) -> Self {
        Self {
            q_rad: s.q_rad_f64(),
            ee_position_m: s.ee_pose.position_m,
            ee_orientation_wxyz: s.ee_pose.orientation_wxyz,
            position_error_m: s.position_error_m_f64(),
            engaged: s.mode == SlaveMode::Engaged,
        }
    }
}

impl From<&StateRecord> for ArmSample {
    fn from(s: &StateRecord) -> Self {
        Self {
            q_rad: s.q_rad,
            ee_position_m: s.ee_position_m,
            ee_orientation_wxyz: s.ee_orientation_wxyz,
            position_error_m: s.position_error_m,
            engaged: s.mode == "engaged",
        }
    }
}

/// The arm as one state shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmPose {
    /// The frames at the state's joint angles, root first.
    pub frames: [FrameLink; FRAMES],
    /// The slave's reported end effector, `base`.
    pub ee_reported: Isometry3<f64>,
    /// Where the command asks the end effector to be, `base`.
    pub target: Isometry3<f64>,
    /// The force drawn at the end effector, `base`, N (`None` where `K_f` is not known).
    pub force_n: Option<Vector3<f64>>,
}

/// The drawing of one arm: its frame tree and how the force is drawn.
#[derive(Debug, Clone)]
pub struct ArmPicture {
    frames: ArmFrames,
    force: Option<ForceDrawing>,
}

impl ArmPicture {
    /// The drawing of `side` with `lengths` (those of the slave's model), with the force drawn
    /// when `force` is given.
    pub fn new(side: Side, lengths: BaxterLengths, force: Option<ForceDrawing>) -> Self {
        Self {
            frames: ArmFrames::new(side, lengths),
            force,
        }
    }

    /// The frame tree.
    pub fn frames(&self) -> &ArmFrames {
        &self.frames
    }

    /// The arm at `s`.
    pub fn pose(&self, s: &ArmSample) -> ArmPose {
        let [w, x, y, z] = s.ee_orientation_wxyz;
        let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let p = s.ee_position_m;
        let ee_reported = Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), rotation);
        let error = Vector3::from(s.position_error_m);
        let target = Isometry3::from_parts(
            Translation3::from(ee_reported.translation.vector - error),
            rotation,
        );
        let force_n = self.force.map(|f| {
            let mut force = if s.engaged {
                error * f.k_f_n_per_m
            } else {
                Vector3::zeros()
            };
            if force.norm() > f.max_force_n {
                force *= f.max_force_n / force.norm();
            }
            force
        });
        ArmPose {
            frames: self.frames.frames(&s.q_rad),
            ee_reported,
            target,
            force_n,
        }
    }

    /// The fixed scene: the links and joints in their frames, and `world`.
    pub fn scene(&self, world: &World, t_ns: u64) -> Value {
        let mut entities = scene::arm_entities(&self.frames, t_ns);
        entities.extend(scene::world_entities(world, t_ns));
        wkt::scene_update(entities)
    }
}

/// The `foxglove.FrameTransforms` message of `pose`, stamped `t_ns`.
pub fn transforms(pose: &ArmPose, t_ns: u64) -> Value {
    let transforms: Vec<Value> = pose
        .frames
        .iter()
        .map(|f| wkt::frame_transform(t_ns, f.parent, f.child, &f.transform))
        .collect();
    json!({ "transforms": transforms })
}

/// The markers of `pose` (`foxglove.SceneUpdate`): the ghost, and the force arrow when the
/// force is drawn.
pub fn markers(pose: &ArmPose, t_ns: u64) -> Value {
    let mut entities = vec![scene::ghost_entity(&pose.target, t_ns)];
    if let Some(f) = &pose.force_n {
        entities.push(scene::force_entity(
            &pose.ee_reported.translation.vector,
            f,
            t_ns,
        ));
    }
    wkt::scene_update(entities)
}

/// The three 3-D channels, in the order [`ArmRecording`] writes them: transforms, scene,
/// markers.
pub fn channel_specs() -> Vec<ChannelSpec> {
    let spec = |topic: &str, schema_name: &str, schema: Value| ChannelSpec {
        topic: topic.to_owned(),
        schema_name: schema_name.to_owned(),
        schema,
    };
    vec![
        spec(
            TOPIC_TRANSFORMS,
            wkt::FRAME_TRANSFORMS,
            wkt::frame_transforms_schema(),
        ),
        spec(TOPIC_SCENE, wkt::SCENE_UPDATE, wkt::scene_update_schema()),
        spec(TOPIC_MARKERS, wkt::SCENE_UPDATE, wkt::scene_update_schema()),
    ]
}

/// The 3-D channels of a program's recording, made on the writer thread from the recorded
/// states ([`crate::RecorderBuilder::channel_deriving`] on the state channel): at most
/// [`RECORDED_RATE_HZ`] frame sets and markers by the states' log times, and the fixed scene
/// with the first and then every [`SCENE_EVERY_NS`]. Messages are stamped with the state's
/// log time, on the recording's clock.
#[derive(Debug)]
pub struct ArmRecording {
    picture: ArmPicture,
    world: World,
    period_ns: u64,
    last_ns: Option<u64>,
    last_scene_ns: Option<u64>,
    buf: Vec<u8>,
}

impl ArmRecording {
    /// Draws `picture` in `world`.
    pub fn new(picture: ArmPicture, world: World) -> Self {
        Self {
            picture,
            world,
            period_ns: (1e9 / RECORDED_RATE_HZ) as u64,
            last_ns: None,
            last_scene_ns: None,
            buf: Vec::with_capacity(4096),
        }
    }

    fn write(&mut self, out: &mut Derived<'_>, index: usize, t_ns: u64, v: &Value) {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, v).expect("a JSON value serialises");
        out.write(index, t_ns, &self.buf);
    }
}

impl Derive<StateRecord> for ArmRecording {
    fn channels(&self) -> Vec<ChannelSpec> {
        channel_specs()
    }

    fn derive(&mut self, t_ns: u64, state: &StateRecord, out: &mut Derived<'_>) {
        if self
            .last_scene_ns
            .is_none_or(|t| t_ns.saturating_sub(t) >= SCENE_EVERY_NS)
        {
            self.last_scene_ns = Some(t_ns);
            let v = self.picture.scene(&self.world, t_ns);
            self.write(out, 1, t_ns, &v);
        }
        if self
            .last_ns
            .is_some_and(|t| t_ns.saturating_sub(t) < self.period_ns)
        {
            return;
        }
        self.last_ns = Some(t_ns);
        let pose = self.picture.pose(&ArmSample::from(state));
        let v = transforms(&pose, t_ns);
        self.write(out, 0, t_ns, &v);
        let v = markers(&pose, t_ns);
        self.write(out, 2, t_ns, &v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::TOPIC_STATE;
    use crate::{read_recording, RecorderBuilder, RecorderConfig};

    #[test]
    fn the_force_is_drawn_only_where_k_f_is_known_and_only_while_engaged() {
        let s = ArmSample {
            q_rad: [0.0; 7],
            ee_position_m: [0.6, 0.2, 0.1],
            ee_orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            position_error_m: [0.01, 0.0, -0.02],
            engaged: true,
        };
        let force = ForceDrawing {
            k_f_n_per_m: 100.0,
            max_force_n: 1.5,
        };
        let p = ArmPicture::new(Side::Left, BaxterLengths::Urdf, Some(force)).pose(&s);
        let f = p.force_n.unwrap();
        assert!((f.norm() - 1.5).abs() < 1e-12, "clamped: {f}");
        assert!((p.target.translation.vector - Vector3::new(0.59, 0.2, 0.12)).norm() < 1e-12);
        assert_eq!(markers(&p, 1)["entities"].as_array().unwrap().len(), 2);
        let idle = ArmSample {
            engaged: false,
            ..s
        };
        let p = ArmPicture::new(Side::Left, BaxterLengths::Urdf, Some(force)).pose(&idle);
        assert_eq!(p.force_n, Some(Vector3::zeros()));
        let p = ArmPicture::new(Side::Left, BaxterLengths::Urdf, None).pose(&s);
        assert_eq!(p.force_n, None);
        let m = markers(&p, 1);
        assert_eq!(m["entities"].as_array().unwrap().len(), 1, "{m}");
        assert_eq!(m["entities"][0]["id"], "command_ghost");
    }

    #[test]
    fn a_recorded_state_channel_writes_the_arm_at_fifty_hertz_on_the_writer_thread() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("arm.mcap");
        let mut b = RecorderBuilder::new(RecorderConfig::default());
        let picture = ArmPicture::new(Side::Left, BaxterLengths::Urdf, None);
        let states = b
            .channel_deriving(TOPIC_STATE, ArmRecording::new(picture, World::default()))
            .unwrap();
        assert!(
            b.json_channel(TOPIC_SCENE, "x", json!({})).is_err(),
            "a derived topic is taken"
        );
        let rec = b.start(&path).unwrap();
        // 2 s of states at 500 Hz.
        for k in 0..1000u64 {
            let mut s = State {
                seq: k + 1,
                ..State::default()
            };
            s.q_rad[1] = -0.5 + 1e-3 * k as f32;
            s.q_rad[3] = 0.8;
            assert!(states.record(1_000_000_000 + k * 2_000_000, StateRecord::from(&s)));
        }
        let summary = rec.finish().unwrap();
        // 2 s at 50 Hz: one frame set every tenth state.
        assert_eq!(summary.messages[TOPIC_TRANSFORMS], 100, "{summary:?}");
        assert_eq!(summary.messages[TOPIC_MARKERS], 100);
        assert_eq!(
            summary.messages[TOPIC_SCENE], 2,
            "at the start and after 1 s"
        );
        let r = read_recording(&path).unwrap();
        assert_eq!(r.schemas[TOPIC_TRANSFORMS], "foxglove.FrameTransforms");
        assert_eq!(r.schemas[TOPIC_SCENE], "foxglove.SceneUpdate");
        assert_eq!(r.schemas[TOPIC_MARKERS], "foxglove.SceneUpdate");
        let frames = ArmFrames::new(Side::Left, BaxterLengths::Urdf);
        let recorded: Vec<(u64, crate::messages::StateRecordOwned)> = r.topic(TOPIC_STATE).unwrap();
        let mut checked = 0;
        for m in r.messages.iter().filter(|m| m.topic == TOPIC_TRANSFORMS) {
            let (_, s) = recorded
                .iter()
                .find(|(t, _)| *t == m.log_time_ns)
                .expect("stamped with a state's log time");
            let fk = frames.chain.fk(&s.q_rad);
            let links = m.value["transforms"].as_array().unwrap();
            assert_eq!(links.len(), FRAMES);
            let ee = links.iter().fold(Isometry3::identity(), |acc, l| {
                let (p, q) = (&l["translation"], &l["rotation"]);
                let f = |v: &Value, k: &str| v[k].as_f64().unwrap();
                acc * Isometry3::from_parts(
                    Translation3::new(f(p, "x"), f(p, "y"), f(p, "z")),
                    UnitQuaternion::from_quaternion(Quaternion::new(
                        f(q, "w"),
                        f(q, "x"),
                        f(q, "y"),
                        f(q, "z"),
                    )),
                )
            });
            assert!((ee.translation.vector - fk.translation.vector).norm() < 1e-9);
            checked += 1;
        }
        assert_eq!(checked, 100);
    }
}
