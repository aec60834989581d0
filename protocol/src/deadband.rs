//! Perceptual deadband (Hinterseer, Steinbach, Hirche; Kammerl et al. 2010): a sender puts a
//! message on the wire only when it differs from the last one sent by more than the operator
//! could notice, plus a keep-alive at a floor rate; the receiver holds the last message it got.
//!
//! Why here: both programs send every message their loop produces (1 kHz of commands, 500 Hz
//! of states) whatever it carries, and a stylus at rest or an arm holding a contact says the
//! same thing a thousand times a second. The gate sits between a program's loop and its
//! publisher thread, so the loops are untouched and the receivers need no change: they
//! already hold the latest value, watch its age, and treat a sequence gap as nothing more
//! than a gap.
//!
//! What counts as a change, per component group (Weber's law: the just-noticeable difference
//! grows with the magnitude):
//!
//! - the force the master renders (`State.position_error_m`, the error it is proportional to):
//!   `|Δe| > k(v) · |e_sent| + force_floor_m`, with `k(v) = k · (1 + α · |v|)` widened with
//!   the end effector's speed `v` (Kammerl et al.'s velocity-adaptive deadband: force changes
//!   are harder to notice while moving);
//! - positions (the command's target, the state's end effector): `|Δx| > position_floor_m`;
//!   orientations: the angle between them `> angle_floor_rad`; the state's joint angles: any
//!   joint `> angle_floor_rad` (for viewers);
//! - the command's coupling stiffness: Weber, `|Δκ| > k · κ_sent`;
//! - anything discrete (session, mode, buttons, engage epoch, fault, counters, the state's
//!   clearance code): any change; the clearance's closeness, which scales the master's
//!   clearance cue: a change above 0.1.
//!
//! The energy sums of the two-port controller are not gated: a receiver holding an older sum
//! holds a smaller input, which only lowers the budget it grants (the bookkeeping stays exact
//! at each end; skipping messages makes the peer's view of it older, never larger).
//!
//! The keep-alive (`keepalive_hz`, at least [`MIN_KEEPALIVE_HZ`]) sends the latest message
//! whatever it says, so the receivers' watchdogs (100 ms by default) and the round-trip
//! estimate stay meaningful. The gate allocates nothing and does a few dozen floating-point
//! operations per message.

use crate::common::Pose;
use crate::master_to_slave::Command;
use crate::slave_to_master::State;

/// The lowest keep-alive rate a configuration may ask for, Hz: five messages inside the
/// programs' default 100 ms watchdog.
pub const MIN_KEEPALIVE_HZ: f64 = 20.0;

/// Settings of the perceptual deadband (the `[deadband]` table of both programs' files).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeadbandConfig {
    /// Gate the messages (default false: every message is sent).
    pub enabled: bool,
    /// Weber fraction `k` of the force and stiffness groups (default 0.1).
    pub weber_fraction: f64,
    /// How much faster the force group's fraction grows with the end effector's speed, s/m:
    /// `k(v) = k · (1 + α · v)` (default 2: at 0.25 m/s the fraction is half as large again).
    pub velocity_gain_s_per_m: f64,
    /// Smallest change of the error the force is rendered from that is sent, m (default
    /// 0.5 mm: 0.025 N at the default 50 N/m).
    pub force_floor_m: f64,
    /// Smallest change of a position that is sent, m (default 1 mm).
    pub position_floor_m: f64,
    /// Smallest change of an orientation or a joint angle that is sent, rad (default 0.01).
    pub angle_floor_rad: f64,
    /// The keep-alive: the latest message is sent at least this often, Hz (default 25: a
    /// message every 40 ms, two and a half inside a 100 ms watchdog).
    pub keepalive_hz: f64,
}

impl Default for DeadbandConfig {
    fn default() -> Self {
        DeadbandConfig {
            enabled: false,
            weber_fraction: 0.1,
            velocity_gain_s_per_m: 2.0,
            force_floor_m: 5e-4,
            position_floor_m: 1e-3,
            angle_floor_rad: 0.01,
            keepalive_hz: 25.0,
        }
    }
}

/// A deadband setting that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is invalid: {reason}")]
pub struct DeadbandConfigError {
    /// The field, as the programs' files name it (`deadband.…`).
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// Why.
    pub reason: &'static str,
}

impl DeadbandConfig {
    /// The same settings, switched on (tests, experiments).
    pub fn on() -> DeadbandConfig {
        DeadbandConfig {
            enabled: true,
            ..DeadbandConfig::default()
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), DeadbandConfigError> {
        let non_negative = [
            ("deadband.weber_fraction", self.weber_fraction),
            ("deadband.velocity_gain_s_per_m", self.velocity_gain_s_per_m),
            ("deadband.force_floor_m", self.force_floor_m),
            ("deadband.position_floor_m", self.position_floor_m),
            ("deadband.angle_floor_rad", self.angle_floor_rad),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DeadbandConfigError {
                    field,
                    value,
                    reason: "must be a finite number, zero or more",
                });
            }
        }
        if !(self.keepalive_hz.is_finite() && self.keepalive_hz >= MIN_KEEPALIVE_HZ) {
            return Err(DeadbandConfigError {
                field: "deadband.keepalive_hz",
                value: self.keepalive_hz,
                reason: "must be at least 20 Hz, or the receivers' 100 ms watchdogs would fire",
            });
        }
        Ok(())
    }
}

/// A message the deadband can gate.
pub trait Perceptual: Copy {
    /// Whether `self` differs noticeably from `sent`, the last message sent; `speed_m_s` is the
    /// sender's estimate of the end effector's speed (for the velocity-adaptive fraction).
    fn differs(&self, sent: &Self, cfg: &DeadbandConfig, speed_m_s: f64) -> bool;

    /// The position the speed estimate follows, m.
    fn position_m(&self) -> [f64; 3];
}

/// The sender's side of the deadband for one kind of message.
#[derive(Debug, Clone, Copy)]
pub struct Deadband<T: Perceptual> {
    cfg: DeadbandConfig,
    keepalive_ns: u64,
    sent: Option<(T, u64)>,
    last_seen: Option<([f64; 3], u64)>,
    speed_m_s: f64,
    offered: u64,
    admitted: u64,
}

impl<T: Perceptual> Deadband<T> {
    /// A gate with `cfg` (a disabled one admits everything).
    pub fn new(cfg: DeadbandConfig) -> Deadband<T> {
        let keepalive_ns = if cfg.keepalive_hz > 0.0 {
            (1e9 / cfg.keepalive_hz.max(MIN_KEEPALIVE_HZ)) as u64
        } else {
            (1e9 / MIN_KEEPALIVE_HZ) as u64
        };
        Deadband {
            cfg,
            keepalive_ns,
            sent: None,
            last_seen: None,
            speed_m_s: 0.0,
            offered: 0,
            admitted: 0,
        }
    }

    /// Whether to send `msg` now (`now_ns`, the sender's monotonic clock). Remembers it as
    /// sent when the answer is yes.
    pub fn admit(&mut self, msg: &T, now_ns: u64) -> bool {
        self.offered += 1;
        let p = msg.position_m();
        if let Some((q, t)) = self.last_seen {
            let dt_s = now_ns.saturating_sub(t) as f64 * 1e-9;
            if dt_s > 0.0 {
                let d =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                // A light low-pass: one noisy sample must not open the deadband wide.
                let v = d / dt_s;
                if v.is_finite() {
                    self.speed_m_s += (v - self.speed_m_s) * 0.2;
                }
            }
        }
        self.last_seen = Some((p, now_ns));
        let send = match (self.cfg.enabled, &self.sent) {
            (false, _) | (_, None) => true,
            (true, Some((sent, t))) => {
                now_ns.saturating_sub(*t) >= self.keepalive_ns
                    || msg.differs(sent, &self.cfg, self.speed_m_s)
            }
        };
        if send {
            self.sent = Some((*msg, now_ns));
            self.admitted += 1;
        }
        send
    }

    /// Messages offered and sent so far.
    pub fn counts(&self) -> (u64, u64) {
        (self.offered, self.admitted)
    }
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The angle between two unit quaternions, rad.
fn angle_between(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
        .abs()
        .min(1.0);
    2.0 * dot.acos()
}

fn pose_differs(a: &Pose, b: &Pose, cfg: &DeadbandConfig) -> bool {
    distance(&a.position_m, &b.position_m) > cfg.position_floor_m
        || angle_between(&a.orientation_wxyz, &b.orientation_wxyz) > cfg.angle_floor_rad
}

impl Perceptual for Command {
    fn differs(&self, sent: &Command, cfg: &DeadbandConfig, _speed_m_s: f64) -> bool {
        let k_sent = f64::from(sent.coupling_n_per_m);
        self.session != sent.session
            || self.mode != sent.mode
            || self.buttons != sent.buttons
            || self.engage_epoch != sent.engage_epoch
            || pose_differs(&self.pose, &sent.pose, cfg)
            || (f64::from(self.coupling_n_per_m) - k_sent).abs() > cfg.weber_fraction * k_sent
    }

    fn position_m(&self) -> [f64; 3] {
        self.pose.position_m
    }
}

impl Perceptual for State {
    fn differs(&self, sent: &State, cfg: &DeadbandConfig, speed_m_s: f64) -> bool {
        let e = self.position_error_m.map(f64::from);
        let e_sent = sent.position_error_m.map(f64::from);
        let k = cfg.weber_fraction * (1.0 + cfg.velocity_gain_s_per_m * speed_m_s.max(0.0));
        let force_changed =
            distance(&e, &e_sent) > k * distance(&e_sent, &[0.0; 3]) + cfg.force_floor_m;
        let joints_changed = self
            .q_rad
            .iter()
            .zip(&sent.q_rad)
            .any(|(a, b)| f64::from((a - b).abs()) > cfg.angle_floor_rad);
        // The clearance cue is a force too: a new reason at once, its strength by steps
        // of a tenth of the band.
        let clearance_changed = self.clearance.code != sent.clearance.code
            || (self.clearance.closeness - sent.clearance.closeness).abs() > 0.1;
        self.session_tag != sent.session_tag
            || self.mode != sent.mode
            || self.fault != sent.fault
            || self.counters != sent.counters
            || clearance_changed
            || force_changed
            || joints_changed
            || pose_differs(&self.ee_pose, &sent.ee_pose, cfg)
    }

    fn position_m(&self) -> [f64; 3] {
        self.ee_pose.position_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn state(e: [f32; 3]) -> State {
        State {
            position_error_m: e,
            ..State::default()
        }
    }

    #[test]
    fn a_disabled_gate_sends_everything() {
        let mut g = Deadband::<State>::new(DeadbandConfig::default());
        for i in 0..100 {
            assert!(g.admit(&state([0.0; 3]), i * MS));
        }
        assert_eq!(g.counts(), (100, 100));
    }

    #[test]
    fn the_force_group_follows_webers_law() {
        let cfg = DeadbandConfig {
            velocity_gain_s_per_m: 0.0,
            ..DeadbandConfig::on()
        };
        let mut g = Deadband::<State>::new(cfg);
        assert!(g.admit(&state([0.02, 0.0, 0.0]), 0));
        // 10 % of 20 mm plus the 0.5 mm floor: 2.5 mm. 2.4 mm is held, 2.6 mm is sent.
        assert!(!g.admit(&state([0.0224, 0.0, 0.0]), MS));
        assert!(g.admit(&state([0.0226, 0.0, 0.0]), 2 * MS));
        // The same change near zero force is well above the threshold.
        let mut g = Deadband::<State>::new(cfg);
        assert!(g.admit(&state([0.0; 3]), 0));
        assert!(!g.admit(&state([0.0004, 0.0, 0.0]), MS));
        assert!(g.admit(&state([0.0006, 0.0, 0.0]), 2 * MS));
    }

    #[test]
    fn the_fraction_widens_with_the_end_effectors_speed() {
        let cfg = DeadbandConfig::on();
        let moving = |x: f64| State {
            position_error_m: [0.02, 0.0, 0.0],
            ee_pose: Pose {
                position_m: [x, 0.0, 0.0],
                ..Pose::default()
            },
            ..State::default()
        };
        // Moving at 0.5 m/s (0.5 mm a millisecond) the fraction doubles (1 + 2 · 0.5):
        // a 3 mm change of a 20 mm error, sent when still, is held while moving.
        let mut g = Deadband::<State>::new(DeadbandConfig {
            position_floor_m: 1.0,
            angle_floor_rad: 1.0,
            ..cfg
        });
        for i in 0..50u64 {
            g.admit(&moving(i as f64 * 5e-4), i * MS);
        }
        let mut s = moving(50.0 * 5e-4);
        s.position_error_m[0] = 0.023;
        assert!(!g.admit(&s, 50 * MS));
        let mut still = Deadband::<State>::new(DeadbandConfig {
            position_floor_m: 1.0,
            angle_floor_rad: 1.0,
            ..cfg
        });
        assert!(still.admit(&moving(0.0), 0));
        let mut s = moving(0.0);
        s.position_error_m[0] = 0.023;
        assert!(still.admit(&s, MS));
    }

    #[test]
    fn the_keepalive_sends_an_unchanged_message_at_its_rate() {
        let mut g = Deadband::<State>::new(DeadbandConfig::on());
        let sent: Vec<u64> = (0..1000u64)
            .filter(|&i| g.admit(&state([0.0; 3]), i * MS))
            .collect();
        // 25 Hz over one second: the first message, then one every 40 ms.
        assert_eq!(sent.len(), 25);
        assert!(sent.windows(2).all(|w| w[1] - w[0] == 40));
    }

    #[test]
    fn a_discrete_change_is_always_sent() {
        let mut g = Deadband::<Command>::new(DeadbandConfig::on());
        let c = Command::default();
        assert!(g.admit(&c, 0));
        assert!(!g.admit(&c, MS));
        let mut pressed = c;
        pressed.buttons.clutch = true;
        assert!(g.admit(&pressed, 2 * MS));
        let mut epoch = pressed;
        epoch.engage_epoch += 1;
        assert!(g.admit(&epoch, 3 * MS));
        // A position 1.1 mm away is sent, 0.9 mm is held.
        let mut moved = epoch;
        moved.pose.position_m[1] += 0.9e-3;
        assert!(!g.admit(&moved, 4 * MS));
        moved.pose.position_m[1] += 0.2e-3;
        assert!(g.admit(&moved, 5 * MS));
    }

    #[test]
    fn a_new_clearance_reason_is_always_sent_and_its_closeness_by_tenths() {
        use crate::clearance::{ClearanceCode, ClearanceReport};
        let mut g = Deadband::<State>::new(DeadbandConfig::on());
        let mut s = State::default();
        assert!(g.admit(&s, 0));
        assert!(!g.admit(&s, MS));
        s.clearance = ClearanceReport::new(ClearanceCode::Slowed, 0.09, 0.2, [0.0, 1.0, 0.0]);
        assert!(g.admit(&s, 2 * MS), "a new code");
        s.clearance.closeness = 0.28;
        assert!(!g.admit(&s, 3 * MS), "0.08 closer is held");
        s.clearance.closeness = 0.35;
        assert!(g.admit(&s, 4 * MS), "0.15 closer is sent");
    }

    #[test]
    fn a_keepalive_below_the_floor_is_refused_by_name() {
        let e = DeadbandConfig {
            keepalive_hz: 5.0,
            ..DeadbandConfig::on()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "deadband.keepalive_hz");
        assert!(e.to_string().contains("20 Hz"), "{e}");
        let e = DeadbandConfig {
            weber_fraction: -0.1,
            ..DeadbandConfig::on()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "deadband.weber_fraction");
    }
}
