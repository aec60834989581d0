//! The Baxter arm as the slave knows it: joint names, the neutral pose, and the arm model
//! file (`models/baxter_arm.toml`) with its links, joints, position, velocity and effort
//! limits, URDF masses and inertias and collision capsules.
//!
//! It describes the robot and nothing more: every backend (the physics simulator, the
//! kinematic arm, the ROS 1 arm), the arm guard's limits, the configuration and the
//! handshake's joint table read it. It is not a simulation (no bodies, no time: those are in
//! [`super::sim`], which builds its multibody from this model) and not the controller's
//! kinematics (the DH chain of `teleop_kinematics::baxter`, checked against
//! [`ArmModel::link_poses`] by the crate's tests).
//!
//! The model is a file rather than a URDF read at run time so that the simulator can stay in
//! f64 (`rapier3d-f64`) and so that the model the project uses is a file the project owns and
//! reviews. The default model ([`ArmModel::baxter`]) is compiled in.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use teleop_kinematics::baxter::Side;

use crate::arm::JOINTS;

/// The Baxter arm model shipped with the crate (`models/baxter_arm.toml`).
pub const BAXTER_ARM_TOML: &str = include_str!("../../models/baxter_arm.toml");

/// Baxter's neutral pose (s0 … w2).
pub const NEUTRAL_Q_RAD: [f64; JOINTS] = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];

const LEFT_NAMES: [&str; JOINTS] = [
    "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2",
];
const RIGHT_NAMES: [&str; JOINTS] = [
    "right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2",
];

/// Joint names of one arm as the robot spells them.
pub fn joint_names(side: Side) -> [&'static str; JOINTS] {
    match side {
        Side::Left => LEFT_NAMES,
        Side::Right => RIGHT_NAMES,
    }
}

/// Errors reading a model file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The TOML did not parse into the model schema.
    #[error("arm model does not parse: {source}")]
    Parse {
        /// The parser's message (names the field and line).
        #[from]
        source: toml::de::Error,
    },
    /// The model has the wrong number of joints.
    #[error("arm model has {found} joints, expected {expected}")]
    JointCount {
        /// Joints in the file.
        found: usize,
        /// Joints of one Baxter arm.
        expected: usize,
    },
    /// A numeric field is out of its physical range.
    #[error("arm model: {field} of joint {joint} is invalid ({value})")]
    Invalid {
        /// The joint's name.
        joint: String,
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    mount: RawMounts,
    tool: RawFrame,
    joint: Vec<RawJoint>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMounts {
    left: RawFrame,
    right: RawFrame,
}

#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawFrame {
    xyz: [f64; 3],
    rpy: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    name: String,
    origin_xyz: [f64; 3],
    origin_rpy: [f64; 3],
    lower_rad: f64,
    upper_rad: f64,
    max_velocity_rad_s: f64,
    max_effort_nm: f64,
    damping_nms_per_rad: f64,
    link: RawLink,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLink {
    name: String,
    mass_kg: f64,
    com_xyz: [f64; 3],
    inertia: RawInertia,
    #[serde(default)]
    colliders: Vec<RawCapsule>,
    #[serde(default)]
    attached: Vec<RawAttached>,
}

#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawInertia {
    ixx: f64,
    ixy: f64,
    ixz: f64,
    iyy: f64,
    iyz: f64,
    izz: f64,
}

#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawCapsule {
    xyz: [f64; 3],
    rpy: [f64; 3],
    radius_m: f64,
    length_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAttached {
    #[allow(dead_code)]
    name: String,
    xyz: [f64; 3],
    mass_kg: f64,
    com_xyz: [f64; 3],
    inertia: RawInertia,
}

/// Rigid-body inertia of one link, in the link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkInertia {
    /// Mass in kg.
    pub mass_kg: f64,
    /// Centre of mass in the link frame, metres.
    pub com_m: Point3<f64>,
    /// Inertia tensor about the centre of mass, axes of the link frame, kg·m².
    pub inertia_kg_m2: Matrix3<f64>,
}

/// A collision capsule fixed on a link: its frame in the link frame, axis along its z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// Pose of the capsule's centre frame in the link frame.
    pub pose: Isometry3<f64>,
    /// Radius, metres.
    pub radius_m: f64,
    /// End-to-end length including the caps, metres.
    pub length_m: f64,
}

/// One revolute joint and the link it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct JointModel {
    /// Joint name without the side prefix (`s0` …).
    pub name: String,
    /// Child link frame in the parent link frame at q = 0; the joint turns about its z axis.
    pub origin: Isometry3<f64>,
    /// Lower position limit.
    pub lower_rad: f64,
    /// Upper position limit.
    pub upper_rad: f64,
    /// Velocity limit.
    pub max_velocity_rad_s: f64,
    /// Torque limit of the motor.
    pub max_effort_nm: f64,
    /// Viscous joint damping.
    pub damping_nms_per_rad: f64,
    /// The child link's name.
    pub link_name: String,
    /// The child link's inertia (attachments merged in).
    pub inertia: LinkInertia,
    /// The child link's collision capsules.
    pub colliders: Vec<Capsule>,
}

/// A validated arm model.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// Left arm mount in the Baxter `base` frame.
    pub mount_left: Isometry3<f64>,
    /// Right arm mount in the Baxter `base` frame.
    pub mount_right: Isometry3<f64>,
    /// End-effector frame on the last link.
    pub tool: Isometry3<f64>,
    /// Joints from the shoulder to the wrist.
    pub joints: Vec<JointModel>,
}

/// URDF roll-pitch-yaw (R = Rz(yaw)·Ry(pitch)·Rx(roll)) plus a translation.
pub fn urdf_pose(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

fn frame(raw: RawFrame) -> Isometry3<f64> {
    urdf_pose(raw.xyz, raw.rpy)
}

fn tensor(i: RawInertia) -> Matrix3<f64> {
    Matrix3::new(
        i.ixx, i.ixy, i.ixz, //
        i.ixy, i.iyy, i.iyz, //
        i.ixz, i.iyz, i.izz,
    )
}

/// Merges rigid bodies (mass, com, inertia about com; all in one frame) into one.
fn merge(parts: &[LinkInertia]) -> LinkInertia {
    let mass_kg: f64 = parts.iter().map(|p| p.mass_kg).sum();
    let com = parts
        .iter()
        .fold(Vector3::zeros(), |acc, p| acc + p.com_m.coords * p.mass_kg)
        / mass_kg;
    let inertia = parts.iter().fold(Matrix3::zeros(), |acc, p| {
        // Parallel-axis theorem: I_c + m (|d|² E − d dᵀ).
        let d = p.com_m.coords - com;
        acc + p.inertia_kg_m2
            + (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * p.mass_kg
    });
    LinkInertia {
        mass_kg,
        com_m: Point3::from(com),
        inertia_kg_m2: inertia,
    }
}

impl ArmModel {
    /// The compiled-in Baxter arm model.
    pub fn baxter() -> Self {
        // The shipped file is checked by a unit test; failing here is a build defect.
        Self::from_toml(BAXTER_ARM_TOML).expect("the shipped Baxter arm model is valid")
    }

    /// Parses and validates a model file.
    pub fn from_toml(text: &str) -> Result<Self, ModelError> {
        let raw: RawModel = toml::from_str(text)?;
        if raw.joint.len() != JOINTS {
            return Err(ModelError::JointCount {
                found: raw.joint.len(),
                expected: JOINTS,
            });
        }
        let mut joints = Vec::with_capacity(JOINTS);
        for j in raw.joint {
            let invalid = |field: &'static str, value: f64| ModelError::Invalid {
                joint: j.name.clone(),
                field,
                value,
            };
            if !(j.lower_rad.is_finite() && j.upper_rad.is_finite() && j.lower_rad < j.upper_rad) {
                return Err(invalid("lower_rad/upper_rad", j.lower_rad));
            }
            for (field, value) in [
                ("max_velocity_rad_s", j.max_velocity_rad_s),
                ("max_effort_nm", j.max_effort_nm),
                ("link.mass_kg", j.link.mass_kg),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(invalid(field, value));
                }
            }
            if !(j.damping_nms_per_rad.is_finite() && j.damping_nms_per_rad >= 0.0) {
                return Err(invalid("damping_nms_per_rad", j.damping_nms_per_rad));
            }
            let mut parts = vec![LinkInertia {
                mass_kg: j.link.mass_kg,
                com_m: Point3::from(j.link.com_xyz),
                inertia_kg_m2: tensor(j.link.inertia),
            }];
            for a in &j.link.attached {
                if !(a.mass_kg.is_finite() && a.mass_kg > 0.0) {
                    return Err(invalid("link.attached.mass_kg", a.mass_kg));
                }
                let offset = Vector3::from(a.xyz);
                parts.push(LinkInertia {
                    mass_kg: a.mass_kg,
                    com_m: Point3::from(Vector3::from(a.com_xyz) + offset),
                    inertia_kg_m2: tensor(a.inertia),
                });
            }
            let mut colliders = Vec::with_capacity(j.link.colliders.len());
            for c in &j.link.colliders {
                if !(c.radius_m > 0.0 && c.length_m > 0.0) {
                    return Err(invalid("link.colliders.radius_m/length_m", c.radius_m));
                }
                colliders.push(Capsule {
                    pose: urdf_pose(c.xyz, c.rpy),
                    radius_m: c.radius_m,
                    length_m: c.length_m,
                });
            }
            joints.push(JointModel {
                origin: urdf_pose(j.origin_xyz, j.origin_rpy),
                lower_rad: j.lower_rad,
                upper_rad: j.upper_rad,
                max_velocity_rad_s: j.max_velocity_rad_s,
                max_effort_nm: j.max_effort_nm,
                damping_nms_per_rad: j.damping_nms_per_rad,
                link_name: j.link.name,
                inertia: merge(&parts),
                colliders,
                name: j.name,
            });
        }
        Ok(Self {
            mount_left: frame(raw.mount.left),
            mount_right: frame(raw.mount.right),
            tool: frame(raw.tool),
            joints,
        })
    }

    /// The mount of the given arm in the Baxter `base` frame.
    pub fn mount(&self, side: Side) -> Isometry3<f64> {
        match side {
            Side::Left => self.mount_left,
            Side::Right => self.mount_right,
        }
    }

    /// Forward kinematics of the model (no physics): the pose of every link frame and of the
    /// tool in the Baxter `base` frame. Used to place the bodies and to check the DH chain.
    pub fn link_poses(
        &self,
        side: Side,
        q_rad: &[f64; JOINTS],
    ) -> ([Isometry3<f64>; JOINTS], Isometry3<f64>) {
        let mut pose = self.mount(side);
        let mut out = [Isometry3::identity(); JOINTS];
        for (i, j) in self.joints.iter().enumerate() {
            pose = pose * j.origin * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q_rad[i]);
            out[i] = pose;
        }
        (out, pose * self.tool)
    }

    /// Total mass of the moving links.
    pub fn total_mass_kg(&self) -> f64 {
        self.joints.iter().map(|j| j.inertia.mass_kg).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_model_parses_with_urdf_masses() {
        let m = ArmModel::baxter();
        assert_eq!(m.joints.len(), JOINTS);
        let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]);
        // URDF link masses: 5.70044 + 3.22698 + 4.31272 + 2.07206 + 2.24665 + 1.60979 + 0.35093 + hand 0.19125.
        assert!((m.total_mass_kg() - 19.71082).abs() < 1e-9);
        assert_eq!(m.joints[1].max_effort_nm, 100.0);
        assert_eq!(m.joints[6].max_velocity_rad_s, 4.0);
    }

    #[test]
    fn unknown_field_is_rejected_by_name() {
        let text = BAXTER_ARM_TOML.replace(
            "damping_nms_per_rad = 0.7\n\n[joint.link]\nname = \"upper_shoulder\"",
            "damping_nms_per_rad = 0.7\nfrobnicate = 1\n\n[joint.link]\nname = \"upper_shoulder\"",
        );
        let err = ArmModel::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("frobnicate"), "{err}");
    }

    #[test]
    fn inverted_limits_are_rejected() {
        let text = BAXTER_ARM_TOML.replacen("lower_rad = -2.147", "lower_rad = 2.0", 1);
        let err = ArmModel::from_toml(&text).unwrap_err();
        assert!(
            matches!(err, ModelError::Invalid { ref joint, .. } if joint == "s1"),
            "{err}"
        );
    }

    #[test]
    fn merged_inertia_keeps_mass_and_moves_com() {
        let a = LinkInertia {
            mass_kg: 1.0,
            com_m: Point3::new(0.0, 0.0, 0.0),
            inertia_kg_m2: Matrix3::zeros(),
        };
        let b = LinkInertia {
            mass_kg: 1.0,
            com_m: Point3::new(0.0, 0.0, 2.0),
            inertia_kg_m2: Matrix3::zeros(),
        };
        let m = merge(&[a, b]);
        assert_eq!(m.mass_kg, 2.0);
        assert!((m.com_m.z - 1.0).abs() < 1e-12);
        // Two point masses 1 m from the com: Ixx = Iyy = 2, Izz = 0.
        assert!((m.inertia_kg_m2[(0, 0)] - 2.0).abs() < 1e-12);
        assert!(m.inertia_kg_m2[(2, 2)].abs() < 1e-12);
    }
}
