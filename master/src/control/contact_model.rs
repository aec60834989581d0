//! A local model of what the arm touches, rendered at the stylus with no delay in the loop.
//!
//! Over a long link, eq. 10 with either desired position closes a loop through the network:
//! the force depends on where the arm was a round trip ago, and the operator's hand moves
//! the arm that later moves the force. Passivity controllers keep that loop from growing,
//! but they do it by taking the force away or by letting it creep for seconds after the hand
//! stops. Model-mediated teleoperation (Mitra & Niemeyer 2008; Willaert et al. 2012; Xu,
//! Cizmeci, Schuwerk & Steinbach 2016) cuts the loop instead: the slave's states say *where
//! the arm is blocked*, and the master renders that constraint locally, at 1 kHz, against the
//! stylus's current target. In free space there is nothing to render (the arm follows, the
//! force is zero, and the stylus comes to rest as the hand does); in contact the force is the
//! constraint's spring, `K_f · n · max(0, n · (x_surface − x_target))`, the same as eq. 10
//! at rest, whatever the delay.
//!
//! The model is one half-space: a surface point and its normal (out of the obstacle, toward
//! free space). A state shows a contact when the arm stands still along its error while the
//! error (`x_arm − x_commanded`, the reported `position_error_m`) is larger than a servo lag
//! leaves: the arm is held where it is by something, and the error's direction is the
//! normal. The contact ends when the states show the arm off it (the error below the release
//! threshold, or the arm moved back along the normal) *and* the target sent now no longer
//! presses into it. A state answers a command a round trip old: a hand the contact's onset
//! pushed back for a moment shows a small error a round trip later while it already presses
//! again, and an arm whose press the slave's pool eases rises a few millimetres off the
//! table with the command still deep in it. Releasing there (as a first version did) dropped
//! the force, found the surface again, paid its onset once more and knocked the hand back:
//! a firm hand kept a fifth of the force at 1 s of round trip. The model changes only when a state
//! arrives; a change of force it causes is paid by the master's port like any other
//! ([`super::two_port`]), so a surface that appears a round trip late is felt as fast as the
//! channel's energy allows, never as a jump the channel did not pay for.
//!
//! Everything is fixed-size and allocation-free; the update is a handful of operations per
//! state.

use nalgebra::{Point3, Vector3};

/// Cosine of the largest turn of the error's direction while a contact is confirmed (25°).
const HELD_DIRECTION_COS: f64 = 0.906;

/// Smallest upward part of a surface's normal for the arm to press down onto it: a table, or
/// a slope up to 60° from level.
const SUPPORT_NORMAL_MIN_Z: f64 = 0.5;

/// Most downward part of a held direction that is still a contact (a normal pointing down
/// more than 30° below level, the underside of something, is not rendered; see `observe`).
const CEILING_NORMAL_MAX_DOWN: f64 = -0.5;

/// Fraction of the way the surface's normal turns toward a state's error direction.
const NORMAL_SMOOTHING: f64 = 0.02;

/// Settings of the contact model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactModelConfig {
    /// Error above which a still arm is taken to be in contact, m (slave frame).
    pub contact_error_m: f64,
    /// Error below which the contact ends, m.
    pub release_error_m: f64,
    /// Speed of the arm along the error below which it counts as still, m/s.
    pub still_speed_m_s: f64,
    /// Height of the arm above the surface at which the contact ends, m (a bounce or the
    /// table's own give stays below it).
    pub lift_off_m: f64,
    /// How long (slave time) the states must keep showing the arm held, along one
    /// direction, before it is a contact, s: an arm that starts to move, or rings after a
    /// fast stop, stands still along its error only for moments.
    pub confirm_s: f64,
    /// Time constant of the arm's velocity estimate, s.
    pub velocity_time_constant_s: f64,
}

impl Default for ContactModelConfig {
    /// 3 mm on, 1.5 mm off, still below 20 mm/s along the error, velocity filtered over 20 ms.
    fn default() -> Self {
        ContactModelConfig {
            contact_error_m: 0.003,
            release_error_m: 0.0015,
            still_speed_m_s: 0.02,
            confirm_s: 0.06,
            lift_off_m: 0.003,
            velocity_time_constant_s: 0.02,
        }
    }
}

/// The surface the arm is held by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// A point on it (the arm's position at the last state in contact), command frame, m.
    pub point_m: Point3<f64>,
    /// Unit normal, out of the obstacle.
    pub normal: Vector3<f64>,
}

impl Surface {
    /// The constraint's spring at `target_m` for stiffness `k`, N (zero outside).
    pub fn force_n(&self, target_m: &Point3<f64>, k_n_per_m: f64) -> Vector3<f64> {
        let depth_m = self.normal.dot(&(self.point_m - target_m));
        if depth_m > 0.0 {
            self.normal * (k_n_per_m * depth_m)
        } else {
            Vector3::zeros()
        }
    }
}

/// The master's model of the arm's contact.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactModel {
    cfg: Option<ContactModelConfig>,
    last_seq: u64,
    last_arm_m: Option<(u64, Point3<f64>)>,
    velocity_m_s: Vector3<f64>,
    surface: Option<Surface>,
    /// Slave time since which the states show the arm held, ns, and the error's direction
    /// then.
    held_since: Option<(u64, Vector3<f64>)>,
    contacts: u64,
}

impl ContactModel {
    /// An empty model with these settings.
    pub fn new(cfg: ContactModelConfig) -> ContactModel {
        ContactModel {
            cfg: Some(cfg),
            ..ContactModel::default()
        }
    }

    /// Forgets the arm and the surface (a new engagement).
    pub fn reset(&mut self) {
        *self = ContactModel {
            cfg: self.cfg,
            contacts: self.contacts,
            ..ContactModel::default()
        };
    }

    /// The surface in the model, if any.
    pub fn surface(&self) -> Option<&Surface> {
        self.surface.as_ref()
    }

    /// Contacts found since the controller started.
    pub fn contacts(&self) -> u64 {
        self.contacts
    }

    /// The arm's velocity estimate, command frame, m/s.
    pub fn arm_velocity_m_s(&self) -> Vector3<f64> {
        self.velocity_m_s
    }

    /// Takes in a state: its sequence number (a repeated one changes nothing), the slave's
    /// send time, the arm's position in the command frame and its error from the command it
    /// answered (`x_arm − x_commanded`), m; and the target the master sends now, m.
    pub fn observe(
        &mut self,
        seq: u64,
        slave_sent_ns: u64,
        arm_m: Point3<f64>,
        error_m: Vector3<f64>,
        target_now_m: Point3<f64>,
    ) {
        let cfg = self.cfg.unwrap_or_default();
        if seq == self.last_seq
            || !arm_m
                .coords
                .iter()
                .chain(error_m.iter())
                .all(|v| v.is_finite())
        {
            return;
        }
        self.last_seq = seq;
        if let Some((t0, p0)) = self.last_arm_m {
            if slave_sent_ns > t0 {
                let dt_s = (slave_sent_ns - t0) as f64 * 1e-9;
                let v = (arm_m - p0) / dt_s;
                let a = dt_s / (dt_s + cfg.velocity_time_constant_s.max(0.0));
                self.velocity_m_s += (v - self.velocity_m_s) * a.min(1.0);
            }
        }
        self.last_arm_m = Some((slave_sent_ns, arm_m));
        let e = error_m.norm();
        match self.surface {
            None => {
                // Held: a large error, and the arm still along it (a following arm moves
                // along −n, toward its command), in one direction for `confirm_s`.
                let n = error_m / e.max(f64::MIN_POSITIVE);
                // Not a ceiling: from the master an arm that the slave's pool holds below a
                // target that moved up (it lags a fast move away from the table, and its
                // target is held back until energy comes) is indistinguishable from one held
                // by something above it, and rendering that "ceiling" kicked the stylus down
                // again and again after every press in the fault campaign. Until the slave
                // says in its states that its port holds the target back, surfaces above the
                // arm are not rendered (the arm is still stopped by them, and the slave's
                // pool still bounds how hard it presses).
                let held = e >= cfg.contact_error_m
                    && n.z >= CEILING_NORMAL_MAX_DOWN
                    && self.velocity_m_s.dot(&n).abs() < cfg.still_speed_m_s
                    && self
                        .held_since
                        .is_none_or(|(_, n0)| n0.dot(&n) > HELD_DIRECTION_COS);
                if !held {
                    self.held_since = None;
                } else {
                    let (since, _) = *self.held_since.get_or_insert((slave_sent_ns, n));
                    if slave_sent_ns.saturating_sub(since) as f64 * 1e-9 >= cfg.confirm_s {
                        self.surface = Some(Surface {
                            point_m: arm_m,
                            normal: n,
                        });
                        self.held_since = None;
                        self.contacts += 1;
                    }
                }
            }
            Some(ref mut s) => {
                // The plane stays where the arm found it while the arm presses it or slides on
                // it; it follows an arm that sinks in (a surface that yields), and it is gone
                // once the arm stands clear of it or reaches its command.
                let height_m = s.normal.dot(&(arm_m - s.point_m));
                // While the target sent now still presses into the surface the operator
                // is on it, whatever a state a round trip old shows: a small error (the hand
                // was pushed back for a moment) or the arm a few millimetres up (the slave's
                // pool eases its press and the table pushes the arm back).
                // Only for a surface the arm presses down onto (its normal has an upward
                // part; the command frame is the base's, z up): an arm that lags a fast move
                // away from the table while the slave's pool holds its target back looks,
                // from the master, like an arm held by a ceiling, and a force that pushes
                // the stylus into that ceiling would keep the target pressing it forever.
                let pressed_now_m = s.normal.dot(&(s.point_m - target_now_m));
                let supported = s.normal.z > SUPPORT_NORMAL_MIN_Z;
                let left = e < cfg.release_error_m || height_m > cfg.lift_off_m;
                if left && !(supported && pressed_now_m >= cfg.release_error_m) {
                    self.surface = None;
                } else {
                    let n = error_m / e;
                    let tangential = (arm_m - s.point_m) - s.normal * height_m;
                    // Along the normal the plane only sinks with the arm: a plane that rose
                    // with an arm the table pushes back up as the press eases would push the
                    // stylus up, which eases the press further — a loop through the network
                    // that a campaign saw ring at 0.2 m/s.
                    s.point_m += tangential + s.normal * height_m.min(0.0);
                    // The normal turns toward the error's direction, slowly: a bounce of the
                    // arm does not tilt the surface.
                    if n.dot(&s.normal) > HELD_DIRECTION_COS {
                        let turned = s.normal + (n - s.normal) * NORMAL_SMOOTHING;
                        s.normal = turned.normalize();
                    }
                }
            }
        }
    }

    /// The force the model renders at `target_m` with stiffness `k`, N (command frame).
    pub fn force_n(&self, target_m: &Point3<f64>, k_n_per_m: f64) -> Vector3<f64> {
        self.surface
            .map_or_else(Vector3::zeros, |s| s.force_n(target_m, k_n_per_m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    /// State `k` (500 Hz), the target sent now being the one the state answered.
    fn observe(m: &mut ContactModel, k: u64, arm_m: Point3<f64>, error_m: Vector3<f64>) {
        m.observe(k, k * 2 * MS, arm_m, error_m, arm_m - error_m);
    }

    #[test]
    fn a_small_error_a_round_trip_old_does_not_end_a_press_that_goes_on_now() {
        let mut m = ContactModel::new(ContactModelConfig::default());
        let up = Vector3::new(0.0, 0.0, 0.01);
        for k in 1..=40 {
            observe(&mut m, k, p(0.0, 0.0, 0.0), up);
        }
        assert!(m.surface().is_some());
        // The state answers a command from when the hand was pushed back (1 mm in), but the
        // target now is 8 mm in: the surface stays, and with it the force.
        m.observe(
            41,
            82 * MS,
            p(0.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, 0.001),
            p(0.0, 0.0, -0.008),
        );
        assert!(m.surface().is_some());
        assert!((m.force_n(&p(0.0, 0.0, -0.008), 100.0).z - 0.8).abs() < 1e-9);
        // A ceiling (normal down) is never a contact: from the master an arm held back by the
        // slave's pool below a target that moved up looks the same.
        let mut c = ContactModel::new(ContactModelConfig::default());
        let down = Vector3::new(0.0, 0.0, -0.01);
        for k in 1..=40 {
            observe(&mut c, k, p(0.0, 0.0, 0.0), down);
        }
        assert!(c.surface().is_none());
        // A wall leaning a little down is one, and is left on the states alone.
        let wall = Vector3::new(0.01, 0.0, -0.002);
        for k in 1..=40 {
            observe(&mut c, k + 100, p(0.0, 0.0, 0.0), wall);
        }
        assert!(c.surface().is_some());
        c.observe(
            141,
            282 * MS,
            p(0.0, 0.0, 0.0),
            Vector3::new(0.001, 0.0, 0.0),
            p(-0.008, 0.0, 0.0),
        );
        assert!(c.surface().is_none());
        // Once the target too is out of it, the contact ends.
        m.observe(
            42,
            84 * MS,
            p(0.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, 0.001),
            p(0.0, 0.0, -0.001),
        );
        assert!(m.surface().is_none());
    }

    #[test]
    fn a_still_arm_short_of_its_command_is_a_surface_and_its_force_is_eq_10_at_rest() {
        let mut m = ContactModel::new(ContactModelConfig::default());
        // The arm stands on a table at z = 0; the command is 10 mm below it (held for 60 ms
        // of states at 500 Hz confirms it).
        for k in 1..=10 {
            observe(&mut m, k, p(0.5, 0.1, 0.0), Vector3::new(0.0, 0.0, 0.01));
            assert!(m.surface().is_none());
        }
        for k in 11..=40 {
            observe(&mut m, k, p(0.5, 0.1, 0.0), Vector3::new(0.0, 0.0, 0.01));
        }
        let s = m.surface().expect("a surface");
        assert_eq!(s.normal, Vector3::z());
        let f = m.force_n(&p(0.5, 0.1, -0.01), 50.0);
        assert!((f - Vector3::new(0.0, 0.0, 0.5)).norm() < 1e-12, "{f}");
        // Above the surface nothing is rendered; sliding along it, nothing changes.
        assert_eq!(m.force_n(&p(0.5, 0.1, 0.001), 50.0), Vector3::zeros());
        assert_eq!(m.force_n(&p(0.6, 0.0, -0.01), 50.0), f);
        assert_eq!(m.contacts(), 1);
    }

    #[test]
    fn an_arm_catching_up_with_its_command_is_no_contact() {
        let mut m = ContactModel::new(ContactModelConfig::default());
        // The arm lags 20 mm behind a command and closes in at 0.2 m/s.
        for k in 1..=50u64 {
            let x = 0.2 * (k as f64) * 0.002;
            observe(&mut m, k, p(x, 0.0, 0.0), Vector3::new(-0.02, 0.0, 0.0));
            assert!(m.surface().is_none(), "state {k}");
        }
    }

    #[test]
    fn the_contact_ends_when_the_error_goes_or_the_arm_leaves_the_surface() {
        let mut m = ContactModel::new(ContactModelConfig::default());
        let up = Vector3::new(0.0, 0.0, 0.01);
        for k in 1..=40 {
            observe(&mut m, k, p(0.0, 0.0, 0.0), up);
        }
        assert!(m.surface().is_some());
        observe(&mut m, 41, p(0.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.001));
        assert!(m.surface().is_none());
        for k in 42..=80 {
            observe(&mut m, k, p(0.0, 0.0, 0.0), up);
        }
        assert!(m.surface().is_some());
        // A bounce of 2 mm keeps it; lifted 4 mm with the target still 6 mm into it, it stays
        // (the press eased, the table pushed the arm back); lifted with the target out of it,
        // it is gone.
        observe(&mut m, 81, p(0.0, 0.0, 0.002), up);
        assert!(m.surface().is_some());
        observe(&mut m, 82, p(0.0, 0.0, 0.004), up);
        assert!(m.surface().is_some());
        m.observe(83, 166 * MS, p(0.0, 0.0, 0.004), up, p(0.0, 0.0, 0.001));
        assert!(m.surface().is_none());
        // A repeated or non-finite state changes nothing.
        let before = m;
        m.observe(
            83,
            168 * MS,
            p(1.0, 1.0, 1.0),
            Vector3::new(0.0, 0.0, 0.05),
            p(1.0, 1.0, 0.95),
        );
        m.observe(
            84,
            170 * MS,
            p(f64::NAN, 0.0, 0.0),
            Vector3::zeros(),
            p(0.0, 0.0, 0.0),
        );
        assert_eq!(m, before);
    }
}
