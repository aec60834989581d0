//! What the 3-D panel draws besides the frames: the arm's links and joints (fixed in the joint
//! frames, so they are sent once a second for late joiners, not at the state rate), the floor
//! and the boxes (the table) of the arm's surroundings ([`World`]), and per update the ghost
//! of the commanded pose and the force arrow.
//!
//! A DH link `ⁱ⁻¹Aᵢ = Rz(θ) Tz(d) Tx(a) Rx(α)` runs from the origin of frame i−1 along its
//! z axis by `d`, then along the new x axis by `a`. Seen from frame i, both of those points
//! are fixed, whatever θ: the origin of frame i−1 is `(−a, −d sin α, −d cos α)` and the corner
//! `(−a, 0, 0)`. So each link is drawn as two cylinders in frame i that never change.

use serde_json::Value;
use teleop_kinematics::frame_tree::{frame_names, ArmFrames, BASE_FRAME};
use teleop_kinematics::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::wkt::{self, Primitives};

/// Diameter of the drawn links, m.
const LINK_DIAMETER_M: f64 = 0.07;
/// Diameter of the drawn joints, m.
const JOINT_DIAMETER_M: f64 = 0.09;
/// Arrow length per newton of force, m/N: 0.1 N (about the least an operator feels) draws
/// 25 mm, as long as the end-effector sphere is wide, and the demo's 0.3 N draws 75 mm.
pub const ARROW_M_PER_N: f64 = 0.25;
/// The longest arrow drawn, m (2 N and up): the arm's links are about 0.4 m long, and a
/// longer arrow would leave the 3-D panel's view of the arm.
pub const MAX_ARROW_M: f64 = 0.5;
/// Diameter of the arrow's shaft, m (its head is twice as wide): a few pixels at the
/// layout's camera distance.
const ARROW_DIAMETER_M: f64 = 0.016;
/// Below this the force arrow is not drawn, N.
const MIN_ARROW_FORCE_N: f64 = 0.01;
/// Diameter of the end-effector sphere, m; the force arrow starts at its surface, so that
/// none of a short arrow is hidden inside it.
pub const EE_DIAMETER_M: f64 = 0.05;
/// Half the length of each of the ghost's three bars, m: they reach 35 mm out of the
/// end-effector sphere, so the ghost shows even when the arm tracks it to the millimetre.
pub const GHOST_HALF_BAR_M: f64 = 0.06;
/// Diameter of the ghost's bars, m.
const GHOST_BAR_DIAMETER_M: f64 = 0.008;

const ARM_RGBA: [f64; 4] = [0.75, 0.12, 0.12, 1.0];
const JOINT_RGBA: [f64; 4] = [0.2, 0.2, 0.22, 1.0];
const TABLE_RGBA: [f64; 4] = [0.55, 0.42, 0.3, 1.0];
const FLOOR_RGBA: [f64; 4] = [0.5, 0.5, 0.5, 0.3];
const GHOST_RGBA: [f64; 4] = [0.1, 0.85, 0.3, 0.9];
const EE_RGBA: [f64; 4] = [0.9, 0.9, 0.9, 1.0];
const FORCE_RGBA: [f64; 4] = [1.0, 0.55, 0.0, 1.0];

/// A cylinder between two points of one frame, or `None` when they coincide.
fn segment(from: Vector3<f64>, to: Vector3<f64>, diameter_m: f64, rgba: [f64; 4]) -> Option<Value> {
    let d = to - from;
    let length_m = d.norm();
    if length_m < 1e-6 {
        return None;
    }
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &d).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let centre = Isometry3::from_parts(Translation3::from((from + to) * 0.5), rotation);
    Some(wkt::cylinder(&centre, diameter_m, length_m, rgba))
}

/// A box of the arm's surroundings, in `base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldBox {
    /// Its centre, m.
    pub center_m: [f64; 3],
    /// Half its size along its own axes, m.
    pub half_extents_m: [f64; 3],
    /// Its turn about the vertical, rad.
    pub yaw_rad: f64,
    /// A table (drawn in wood) or another obstacle.
    pub table: bool,
}

/// What surrounds the arm, as drawn: a floor and boxes (the simulator's scene; empty for an
/// arm whose surroundings the program does not know).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct World {
    /// The floor's height in `base`, m, if there is one.
    pub floor_height_m: Option<f64>,
    /// The boxes.
    pub boxes: Vec<WorldBox>,
}

/// The arm's links and joints, one entity per joint frame, and the end effector.
pub fn arm_entities(model: &ArmFrames, t_ns: u64) -> Vec<Value> {
    let names = frame_names(model.side);
    let mut out = Vec::with_capacity(9);
    for (i, joint) in model.chain.joints.iter().enumerate() {
        let (sa, ca) = joint.alpha_rad.sin_cos();
        let previous = Vector3::new(-joint.a_m, -joint.d_m * sa, -joint.d_m * ca);
        let corner = Vector3::new(-joint.a_m, 0.0, 0.0);
        let mut p = Primitives::default();
        p.cylinders
            .extend(segment(previous, corner, LINK_DIAMETER_M, ARM_RGBA));
        p.cylinders
            .extend(segment(corner, Vector3::zeros(), LINK_DIAMETER_M, ARM_RGBA));
        p.spheres.push(wkt::sphere(
            &Isometry3::identity(),
            JOINT_DIAMETER_M,
            JOINT_RGBA,
        ));
        let frame = names[i + 1];
        out.push(wkt::entity(t_ns, frame, &format!("link/{frame}"), p));
    }
    let mut p = Primitives::default();
    p.spheres
        .push(wkt::sphere(&Isometry3::identity(), EE_DIAMETER_M, EE_RGBA));
    out.push(wkt::entity(t_ns, names[8], "end_effector", p));
    out
}

/// The floor and the boxes (the table) of the arm's surroundings, in `base`.
pub fn world_entities(world: &World, t_ns: u64) -> Vec<Value> {
    let mut p = Primitives::default();
    if let Some(height_m) = world.floor_height_m {
        let pose = Isometry3::translation(0.5, 0.0, height_m - 0.005);
        p.cubes.push(wkt::cube(&pose, [3.0, 3.0, 0.01], FLOOR_RGBA));
    }
    for o in &world.boxes {
        let pose = Isometry3::from_parts(
            Translation3::new(o.center_m[0], o.center_m[1], o.center_m[2]),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), o.yaw_rad),
        );
        let size = o.half_extents_m.map(|h| 2.0 * h);
        let rgba = if o.table { TABLE_RGBA } else { JOINT_RGBA };
        p.cubes.push(wkt::cube(&pose, size, rgba));
    }
    vec![wkt::entity(t_ns, BASE_FRAME, "world", p)]
}

/// The ghost: where the commanded pose asks the end effector to be, in `base`. A wire
/// marker, not a solid: three thin bars along the tool's axes, each longer than the
/// end-effector sphere is wide, and a thicker stub along the tool's z axis. A solid ghost
/// the size of the sphere hides inside it (or hides it) whenever the arm tracks well, which
/// is most of the time.
pub fn ghost_entity(target: &Isometry3<f64>, t_ns: u64) -> Value {
    let mut p = Primitives::default();
    let centre = target.translation.vector;
    for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
        let half = target.rotation * axis * GHOST_HALF_BAR_M;
        p.cylinders.extend(segment(
            centre - half,
            centre + half,
            GHOST_BAR_DIAMETER_M,
            GHOST_RGBA,
        ));
    }
    let stub_axis = target.rotation * Vector3::z();
    p.cylinders.extend(segment(
        centre + stub_axis * GHOST_HALF_BAR_M,
        centre + stub_axis * (GHOST_HALF_BAR_M + 0.04),
        0.015,
        GHOST_RGBA,
    ));
    wkt::entity(t_ns, BASE_FRAME, "command_ghost", p)
}

/// The drawn length of the arrow of a force of `force_n`, m: [`ARROW_M_PER_N`] per newton,
/// at most [`MAX_ARROW_M`].
pub fn arrow_length_m(force_n: f64) -> f64 {
    (force_n * ARROW_M_PER_N).min(MAX_ARROW_M)
}

/// The force arrow out of the end effector at `at_m`, along `force_n`
/// ([`arrow_length_m`] long), in `base`: it starts on the end-effector sphere's surface, so
/// all of it shows. An empty entity when the force is negligible, so the last arrow goes.
pub fn force_entity(at_m: &Vector3<f64>, force_n: &Vector3<f64>, t_ns: u64) -> Value {
    let mut p = Primitives::default();
    let n = force_n.norm();
    if n >= MIN_ARROW_FORCE_N {
        let rotation =
            UnitQuaternion::rotation_between(&Vector3::x(), force_n).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
            });
        let start = at_m + force_n / n * (0.5 * EE_DIAMETER_M);
        let pose = Isometry3::from_parts(Translation3::from(start), rotation);
        p.arrows.push(wkt::arrow(
            &pose,
            arrow_length_m(n),
            ARROW_DIAMETER_M,
            FORCE_RGBA,
        ));
    }
    wkt::entity(t_ns, BASE_FRAME, "force", p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_kinematics::baxter::{BaxterLengths, Side};

    #[test]
    fn each_link_ends_where_the_previous_frame_is_whatever_the_joint_angle() {
        let m = ArmFrames::new(Side::Left, BaxterLengths::Urdf);
        for (i, joint) in m.chain.joints.iter().enumerate() {
            let (sa, ca) = joint.alpha_rad.sin_cos();
            let drawn = Vector3::new(-joint.a_m, -joint.d_m * sa, -joint.d_m * ca);
            for q in [-1.0, 0.0, 0.7] {
                let actual = joint.transform(q).inverse().translation.vector;
                assert!((actual - drawn).norm() < 1e-12, "joint {i} at {q}");
            }
        }
        let e = arm_entities(&m, 5);
        assert_eq!(e.len(), 8);
        assert_eq!(e[0]["frame_id"], "left_s0");
    }

    #[test]
    fn the_arrow_points_along_the_force() {
        let f = Vector3::new(0.0, 2.0, 0.0);
        let e = force_entity(&Vector3::new(0.5, 0.1, 0.2), &f, 1);
        let a = &e["arrows"][0];
        let q = &a["pose"]["orientation"];
        let q = UnitQuaternion::from_quaternion(teleop_kinematics::nalgebra::Quaternion::new(
            q["w"].as_f64().unwrap(),
            q["x"].as_f64().unwrap(),
            q["y"].as_f64().unwrap(),
            q["z"].as_f64().unwrap(),
        ));
        assert!((q * Vector3::x() - Vector3::y()).norm() < 1e-9);
        let total = a["shaft_length"].as_f64().unwrap() + a["head_length"].as_f64().unwrap();
        assert!(
            (total - MAX_ARROW_M).abs() < 1e-12,
            "2 N draws the longest arrow"
        );
        let none = force_entity(&Vector3::zeros(), &Vector3::zeros(), 1);
        assert_eq!(none["arrows"].as_array().unwrap().len(), 0);
    }

    #[test]
    fn a_tenth_of_a_newton_draws_an_arrow_out_of_the_sphere() {
        let at = Vector3::new(0.5, 0.1, 0.2);
        let e = force_entity(&at, &Vector3::new(0.0, 0.0, -0.1), 1);
        let a = &e["arrows"][0];
        let total = a["shaft_length"].as_f64().unwrap() + a["head_length"].as_f64().unwrap();
        // At least 20 mm: a few pixels' width at the layout's camera distance (2.6 m) would
        // not show; 25 mm is the sphere's width.
        assert!(total >= 0.02, "{total} m");
        let p = &a["pose"]["position"];
        let start = Vector3::new(
            p["x"].as_f64().unwrap(),
            p["y"].as_f64().unwrap(),
            p["z"].as_f64().unwrap(),
        );
        // Starts on the sphere's surface, below the end effector (the force's way).
        assert!(
            (start - (at - Vector3::z() * 0.025)).norm() < 1e-12,
            "{start}"
        );
    }

    #[test]
    fn the_ghost_reaches_out_of_the_end_effector_sphere() {
        let target = Isometry3::translation(0.5, 0.1, 0.2);
        let g = ghost_entity(&target, 1);
        let bars = g["cylinders"].as_array().unwrap();
        assert_eq!(bars.len(), 4, "three bars and the stub");
        let longest = bars
            .iter()
            .map(|c| c["size"]["z"].as_f64().unwrap())
            .fold(0.0, f64::max);
        assert!(longest > EE_DIAMETER_M + 0.05, "{longest} m");
        assert!(
            g["spheres"].as_array().unwrap().is_empty(),
            "no solid ghost"
        );
    }

    #[test]
    fn a_floor_and_a_table_are_two_cubes() {
        let world = World {
            floor_height_m: Some(-0.9),
            boxes: vec![WorldBox {
                center_m: [0.8, 0.0, -0.5],
                half_extents_m: [0.3, 0.6, 0.4],
                yaw_rad: 0.0,
                table: true,
            }],
        };
        let w = world_entities(&world, 1);
        let cubes = w[0]["cubes"].as_array().unwrap();
        assert_eq!(cubes.len(), 2);
        assert_eq!(cubes[1]["size"]["y"], 1.2);
        assert_eq!(cubes[1]["color"]["r"], TABLE_RGBA[0]);
    }
}
