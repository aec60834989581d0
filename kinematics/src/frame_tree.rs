//! The Baxter arm as a tree of named frames, from the joint angles a state carries: what a
//! viewer composes into the arm (the live view's `foxglove.FrameTransforms` and the same
//! channel in the programs' recordings).
//!
//! One frame per joint, named as on the robot (`left_s0` … `left_w2`: DH frame i, which moves
//! with joint i), below the robot's `base` through the arm's DH frame 0 (`left_arm_mount`,
//! fixed), and the end effector (`left_ee`, the chain's tool) below the last joint. Each
//! transform is one DH link (`ⁱ⁻¹Aᵢ(qᵢ)`), so composing them from the root gives exactly the
//! chain's forward kinematics, and the links can be drawn once, fixed in their frames.

use nalgebra::Isometry3;

use crate::baxter::{baxter_arm, BaxterLengths, Side};
use crate::dh::DhChain;

/// The root frame: Baxter's `base`, the frame of the states' end-effector pose.
pub const BASE_FRAME: &str = "base";

/// Frames per arm: the mount, seven joints, the end effector.
pub const FRAMES: usize = 9;

/// The frame names of one arm, root first: mount, s0 … w2, end effector.
pub fn frame_names(side: Side) -> [&'static str; FRAMES] {
    match side {
        Side::Left => [
            "left_arm_mount",
            "left_s0",
            "left_s1",
            "left_e0",
            "left_e1",
            "left_w0",
            "left_w1",
            "left_w2",
            "left_ee",
        ],
        Side::Right => [
            "right_arm_mount",
            "right_s0",
            "right_s1",
            "right_e0",
            "right_e1",
            "right_w0",
            "right_w1",
            "right_w2",
            "right_ee",
        ],
    }
}

/// One edge of the frame tree: `child` in `parent`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameLink {
    /// The parent frame.
    pub parent: &'static str,
    /// The child frame.
    pub child: &'static str,
    /// The child's pose in the parent, metres.
    pub transform: Isometry3<f64>,
}

/// The frame tree of one arm: the same DH chain the slave's controller uses.
#[derive(Debug, Clone)]
pub struct ArmFrames {
    /// Which arm.
    pub side: Side,
    /// The chain (base in Baxter's `base` frame).
    pub chain: DhChain<7>,
}

impl ArmFrames {
    /// The frames of `side` with `lengths`.
    pub fn new(side: Side, lengths: BaxterLengths) -> Self {
        Self {
            side,
            chain: baxter_arm(side, lengths),
        }
    }

    /// The frame tree at joint angles `q_rad`, root first.
    pub fn frames(&self, q_rad: &[f64; 7]) -> [FrameLink; FRAMES] {
        let names = frame_names(self.side);
        core::array::from_fn(|i| {
            let (parent, transform) = match i {
                0 => (BASE_FRAME, self.chain.base),
                8 => (names[7], self.chain.tool),
                _ => (
                    names[i - 1],
                    self.chain.joints[i - 1].transform(q_rad[i - 1]),
                ),
            };
            FrameLink {
                parent,
                child: names[i],
                transform,
            }
        })
    }
}

/// Composes a chain of frame links from the root: the pose of the last child in the first
/// parent (what a viewer does with the transforms).
pub fn compose(links: &[FrameLink]) -> Isometry3<f64> {
    links
        .iter()
        .fold(Isometry3::identity(), |acc, l| acc * l.transform)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_composed_frames_are_the_forward_kinematics() {
        for side in [Side::Left, Side::Right] {
            let m = ArmFrames::new(side, BaxterLengths::Urdf);
            let q = [0.3, -0.5, 0.2, 1.1, -0.4, 0.9, 0.6];
            let f = m.frames(&q);
            let ee = compose(&f);
            let fk = m.chain.fk(&q);
            assert!((ee.translation.vector - fk.translation.vector).norm() < 1e-12);
            assert!(ee.rotation.angle_to(&fk.rotation) < 1e-9);
            for (i, link) in f.iter().enumerate().skip(1) {
                assert_eq!(link.parent, f[i - 1].child, "the frames form one chain");
            }
            assert_eq!(f[0].parent, BASE_FRAME);
            for (link, joint) in f[1..8].iter().zip(crate::baxter::joint_names(side)) {
                assert_eq!(
                    link.child, joint,
                    "the joints' frames carry the joints' names"
                );
            }
        }
    }
}
