//! Picking one arm's joints out of `/robot/joint_states`.
//!
//! The robot publishes every joint it has (head, torso, both arms, grippers) in one message,
//! in its own order, and nothing promises that order stays the same between messages or
//! robots. So the arm's seven joints are found by name; the index map is cached and reused as
//! long as the name list is unchanged (the usual case), which keeps the per-message cost at a
//! comparison of names.

use crate::arm::JOINTS;

/// One arm's positions and velocities taken from a joint state message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickedJoints {
    /// Positions s0 … w2, rad.
    pub q_rad: [f64; JOINTS],
    /// Velocities s0 … w2, rad/s (zero when the message carries none).
    pub qd_rad_s: [f64; JOINTS],
}

/// Why a joint state message gave no arm state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PickError {
    /// The message does not name this joint (another publisher's message, or a wrong side).
    #[error("joint state has no joint named {joint}")]
    Missing {
        /// The missing name.
        joint: &'static str,
    },
    /// The position array does not match the name array.
    #[error("joint state names {names} joints but carries {positions} positions")]
    Positions {
        /// Length of `name`.
        names: usize,
        /// Length of `position`.
        positions: usize,
    },
    /// A velocity array is present but does not match the name array.
    #[error("joint state names {names} joints but carries {velocities} velocities")]
    Velocities {
        /// Length of `name`.
        names: usize,
        /// Length of `velocity`.
        velocities: usize,
    },
    /// A value of this arm is NaN or infinite.
    #[error("joint {joint} has a non-finite value")]
    NonFinite {
        /// The joint.
        joint: &'static str,
    },
}

/// Finds the arm's joints by name, caching the index map.
#[derive(Debug, Clone)]
pub struct JointPicker {
    names: [&'static str; JOINTS],
    cached_names: Vec<String>,
    indices: Option<[usize; JOINTS]>,
}

impl JointPicker {
    /// A picker for the joints `names` (s0 … w2 as the robot spells them).
    pub fn new(names: [&'static str; JOINTS]) -> Self {
        Self {
            names,
            cached_names: Vec::new(),
            indices: None,
        }
    }

    fn indices_for(&mut self, message_names: &[String]) -> Result<[usize; JOINTS], PickError> {
        if let Some(ix) = self.indices {
            if self.cached_names == message_names {
                return Ok(ix);
            }
        }
        let mut ix = [0usize; JOINTS];
        for (slot, name) in ix.iter_mut().zip(self.names) {
            *slot = message_names
                .iter()
                .position(|n| n == name)
                .ok_or(PickError::Missing { joint: name })?;
        }
        self.cached_names.clear();
        self.cached_names.extend(message_names.iter().cloned());
        self.indices = Some(ix);
        Ok(ix)
    }

    /// The arm's joints from one message's parallel arrays.
    pub fn pick(
        &mut self,
        names: &[String],
        positions: &[f64],
        velocities: &[f64],
    ) -> Result<PickedJoints, PickError> {
        if positions.len() != names.len() {
            return Err(PickError::Positions {
                names: names.len(),
                positions: positions.len(),
            });
        }
        if !velocities.is_empty() && velocities.len() != names.len() {
            return Err(PickError::Velocities {
                names: names.len(),
                velocities: velocities.len(),
            });
        }
        let ix = self.indices_for(names)?;
        let mut out = PickedJoints {
            q_rad: [0.0; JOINTS],
            qd_rad_s: [0.0; JOINTS],
        };
        for j in 0..JOINTS {
            let q = positions[ix[j]];
            let qd = velocities.get(ix[j]).copied().unwrap_or(0.0);
            if !(q.is_finite() && qd.is_finite()) {
                return Err(PickError::NonFinite {
                    joint: self.names[j],
                });
            }
            out.q_rad[j] = q;
            out.qd_rad_s[j] = qd;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::model::joint_names;
    use teleop_kinematics::baxter::Side;

    fn strings(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn picks_by_name_in_any_order_ignoring_other_joints() {
        // The order a Baxter publishes: sorted, with the head, torso and the other arm.
        let names = strings(&[
            "head_nod", "head_pan", "left_e0", "left_e1", "left_s0", "left_s1", "left_w0",
            "left_w1", "left_w2", "right_e0", "right_e1", "right_s0", "right_s1", "right_w0",
            "right_w1", "right_w2", "torso_t0",
        ]);
        let positions: Vec<f64> = (0..names.len()).map(|i| i as f64 * 0.1).collect();
        let velocities: Vec<f64> = (0..names.len()).map(|i| -(i as f64)).collect();
        let mut p = JointPicker::new(joint_names(Side::Left));
        let got = p.pick(&names, &positions, &velocities).unwrap();
        // s0, s1, e0, e1, w0, w1, w2 sit at indices 4, 5, 2, 3, 6, 7, 8.
        let want = [4usize, 5, 2, 3, 6, 7, 8];
        for j in 0..JOINTS {
            assert!((got.q_rad[j] - want[j] as f64 * 0.1).abs() < 1e-12);
            assert_eq!(got.qd_rad_s[j], -(want[j] as f64));
        }
        let mut p = JointPicker::new(joint_names(Side::Right));
        let got = p.pick(&names, &positions, &[]).unwrap();
        assert!((got.q_rad[0] - 1.1).abs() < 1e-12, "right_s0 at index 11");
        assert_eq!(got.qd_rad_s, [0.0; JOINTS], "no velocities: zero");
    }

    #[test]
    fn a_changed_order_is_noticed_not_reused() {
        let mut p = JointPicker::new(joint_names(Side::Left));
        let a = strings(&joint_names(Side::Left));
        let q: Vec<f64> = (0..JOINTS).map(|i| i as f64).collect();
        assert_eq!(p.pick(&a, &q, &[]).unwrap().q_rad[0], 0.0);
        let mut b = a.clone();
        b.reverse();
        assert_eq!(p.pick(&b, &q, &[]).unwrap().q_rad[0], 6.0);
    }

    #[test]
    fn bad_messages_are_named() {
        let mut p = JointPicker::new(joint_names(Side::Left));
        let names = strings(&joint_names(Side::Right));
        let q = vec![0.0; JOINTS];
        assert_eq!(
            p.pick(&names, &q, &[]),
            Err(PickError::Missing { joint: "left_s0" })
        );
        let names = strings(&joint_names(Side::Left));
        assert!(matches!(
            p.pick(&names, &q[..3], &[]),
            Err(PickError::Positions { .. })
        ));
        assert!(matches!(
            p.pick(&names, &q, &q[..2]),
            Err(PickError::Velocities { .. })
        ));
        let mut nan = q.clone();
        nan[3] = f64::NAN;
        assert_eq!(
            p.pick(&names, &nan, &[]),
            Err(PickError::NonFinite { joint: "left_e1" })
        );
    }
}
