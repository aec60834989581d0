//! Velocity feedforward of the task-space target: the lead that cancels CLIK's first-order
//! lag while commands keep coming, and is taken out once they fall silent.
//!
//! Its own module because it is the one part of the step with memory across commands (a
//! velocity estimate, the arrival gaps of the link), tested on its own below.

use nalgebra::Vector3;

/// Velocity feedforward of the task-space target.
///
/// CLIK as the paper writes it (`q̇ = K J⁺ e`) is a first-order loop: following a target that
/// moves at `v`, it lags by `v / K`. The classic remedy (Sciavicco & Siciliano) adds the
/// target's velocity, `q̇ = J⁺ (ẋ_d + K e)`, which is the same as aiming at `x_d + ẋ_d / K`.
/// The commanded velocity is estimated from consecutive commands on the master's clock (their
/// `sent_ns`), low-pass filtered; the arm's own position servo adds a lag of its own, which
/// `servo_lag_s` compensates the same way. The reported tracking error is always against
/// `x_d` itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedforwardConfig {
    /// Extra lead for the arm's position servo, seconds (0 for an ideal servo).
    pub servo_lag_s: f64,
    /// Cut-off of the velocity estimate's low-pass filter, Hz.
    pub cutoff_hz: f64,
    /// Largest lead, metres (a bad estimate never aims far off).
    pub max_lead_m: f64,
}

impl Default for FeedforwardConfig {
    fn default() -> Self {
        Self {
            servo_lag_s: 0.03,
            cutoff_hz: 8.0,
            max_lead_m: 0.03,
        }
    }
}

/// The commanded velocity, estimated from consecutive commands.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct Feedforward {
    last: Option<(u64, Vector3<f64>)>,
    velocity_m_s: Vector3<f64>,
    /// The interval between the last two commands (master clock), ns; 0 before two.
    period_ns: u64,
    /// When the last command arrived (slave clock), ns.
    last_recv_ns: Option<u64>,
    /// The longest recent gap between arrivals, ns, forgotten with a 1 s time constant: a
    /// jittery link bunches commands, and a gap it usually shows is not the master stopping.
    recent_gap_ns: f64,
    /// Whether the last target had a lead in it.
    leading: bool,
}

/// The lead of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Lead {
    pub(super) lead_m: Vector3<f64>,
    /// The commands fell silent since the last tick: the lead the target still carries is
    /// to be taken out at once.
    pub(super) fell_silent: bool,
}

/// Arrival gaps this long or longer are outages, not jitter; they do not widen the silence
/// threshold.
const OUTAGE_GAP_NS: u64 = 100_000_000;

impl Feedforward {
    /// Forgets the history (at every capture: a new anchor starts at rest).
    pub(super) fn reset(&mut self, sent_ns: u64, position_m: Vector3<f64>) {
        self.last = Some((sent_ns, position_m));
        self.velocity_m_s = Vector3::zeros();
        self.leading = false;
    }

    pub(super) fn observe(
        &mut self,
        cfg: &FeedforwardConfig,
        sent_ns: u64,
        recv_ns: u64,
        position_m: Vector3<f64>,
    ) {
        if let Some(r0) = self.last_recv_ns {
            let gap_ns = recv_ns.saturating_sub(r0);
            let forget = (-(gap_ns as f64) * 1e-9).exp();
            if gap_ns < OUTAGE_GAP_NS {
                self.recent_gap_ns = (self.recent_gap_ns * forget).max(gap_ns as f64);
            }
        }
        self.last_recv_ns = Some(recv_ns);
        if let Some((t0, p0)) = self.last {
            let dt_s = sent_ns.saturating_sub(t0) as f64 * 1e-9;
            if dt_s <= 0.0 {
                return;
            }
            if dt_s < 0.1 {
                self.period_ns = sent_ns - t0;
                let raw = (position_m - p0) / dt_s;
                let alpha = 1.0 - (-dt_s * core::f64::consts::TAU * cfg.cutoff_hz).exp();
                self.velocity_m_s += (raw - self.velocity_m_s) * alpha;
            } else {
                // A gap: the old velocity says nothing about now.
                self.velocity_m_s = Vector3::zeros();
            }
        }
        self.last = Some((sent_ns, position_m));
    }

    /// The lead while commands keep coming; none once no new command arrived for two command
    /// periods, or twice the longest recent arrival gap if the link bunches them (`silent_ns`
    /// since the last one): the velocity it extrapolates is the master's, and a master that
    /// fell silent is not moving the target any more.
    pub(super) fn lead_while_fresh(
        &mut self,
        cfg: &FeedforwardConfig,
        gain_per_s: f64,
        silent_ns: u64,
    ) -> Lead {
        let threshold_ns = (2 * self.period_ns).max((2.0 * self.recent_gap_ns) as u64);
        let lead_m = if self.period_ns == 0 || silent_ns > threshold_ns {
            Vector3::zeros()
        } else {
            self.lead_m(cfg, gain_per_s)
        };
        let leading = lead_m != Vector3::zeros();
        let fell_silent = self.leading && !leading;
        self.leading = leading;
        Lead {
            lead_m,
            fell_silent,
        }
    }

    /// Whether no command came for two command periods, however the link has bunched them:
    /// the brake's test (see `super::brake`). The lead's test widens with the recent arrival
    /// gaps, and one 80 ms loss burst widened it past the watchdog.
    pub(super) fn silent_for_brake(&self, silent_ns: u64) -> bool {
        self.period_ns != 0 && silent_ns > 2 * self.period_ns
    }

    fn lead_s(&self, cfg: &FeedforwardConfig, gain_per_s: f64) -> f64 {
        (if gain_per_s > 0.0 {
            1.0 / gain_per_s
        } else {
            0.0
        }) + cfg.servo_lag_s
    }

    fn lead_m(&self, cfg: &FeedforwardConfig, gain_per_s: f64) -> Vector3<f64> {
        let lead_s = self.lead_s(cfg, gain_per_s);
        let lead = self.velocity_m_s * lead_s;
        let n = lead.norm();
        if n > cfg.max_lead_m && n > 0.0 {
            lead * (cfg.max_lead_m / n)
        } else {
            lead
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_command_velocity_gives_the_lead_that_cancels_the_clik_lag() {
        let cfg = FeedforwardConfig::default();
        let mut ff = Feedforward::default();
        let v = Vector3::new(0.1, -0.05, 0.02);
        ff.reset(0, Vector3::zeros());
        for i in 1..=2000u64 {
            ff.observe(&cfg, i * 1_000_000, i * 1_000_000, v * (i as f64 * 1e-3));
        }
        assert!((ff.velocity_m_s - v).norm() < 1e-9, "{:?}", ff.velocity_m_s);
        let lead = ff.lead_m(&cfg, 20.0);
        let expected = v * (1.0 / 20.0 + cfg.servo_lag_s);
        assert!((lead - expected).norm() < 1e-9);
    }

    /// Commands every 1 ms: the lead holds through 2 ms of silence and is gone after 3 ms,
    /// once (the step that takes it out of the target happens at one tick only). A link that
    /// bunches commands into 8 ms gaps widens the threshold to 16 ms, and a second of
    /// regular arrivals narrows it again.
    #[test]
    fn silence_drops_the_lead_once_after_the_usual_gap() {
        let cfg = FeedforwardConfig::default();
        let mut ff = Feedforward::default();
        ff.reset(0, Vector3::zeros());
        let ms = 1_000_000u64;
        let mut t_ns = 0;
        let arrive = |ff: &mut Feedforward, t_ns: u64| {
            ff.observe(
                &cfg,
                t_ns,
                t_ns,
                Vector3::new(t_ns as f64 * 1e-10, 0.0, 0.0),
            );
        };
        for _ in 0..200 {
            t_ns += ms;
            arrive(&mut ff, t_ns);
        }
        let held = ff.lead_while_fresh(&cfg, 20.0, 2 * ms);
        assert!(held.lead_m.norm() > 0.0 && !held.fell_silent);
        let dropped = ff.lead_while_fresh(&cfg, 20.0, 3 * ms);
        assert_eq!(dropped.lead_m, Vector3::zeros());
        assert!(dropped.fell_silent);
        assert!(!ff.lead_while_fresh(&cfg, 20.0, 4 * ms).fell_silent);

        // Bunched: every 8th millisecond eight commands at once.
        for _ in 0..20 {
            t_ns += 8 * ms;
            for _ in 0..8 {
                arrive(&mut ff, t_ns);
            }
        }
        assert!(ff.lead_while_fresh(&cfg, 20.0, 12 * ms).lead_m.norm() > 0.0);
        assert_eq!(
            ff.lead_while_fresh(&cfg, 20.0, 17 * ms).lead_m,
            Vector3::zeros()
        );
        for _ in 0..3000 {
            t_ns += ms;
            arrive(&mut ff, t_ns);
        }
        assert_eq!(
            ff.lead_while_fresh(&cfg, 20.0, 3 * ms).lead_m,
            Vector3::zeros()
        );
    }

    #[test]
    fn the_lead_is_bounded_and_a_gap_forgets_the_velocity() {
        let cfg = FeedforwardConfig::default();
        let mut ff = Feedforward::default();
        ff.reset(0, Vector3::zeros());
        for i in 1..=500u64 {
            let t_ns = i * 1_000_000;
            ff.observe(&cfg, t_ns, t_ns, Vector3::new(i as f64 * 0.01, 0.0, 0.0));
        }
        assert!((ff.lead_m(&cfg, 20.0).norm() - cfg.max_lead_m).abs() < 1e-12);
        // Half a second without commands, then one: the old velocity is dropped.
        ff.observe(
            &cfg,
            1_000_000_000,
            1_000_000_000,
            Vector3::new(5.0, 0.0, 0.0),
        );
        assert_eq!(ff.velocity_m_s, Vector3::zeros());
    }

    /// The brake's silence test does not widen with the link's gaps: after an 80 ms loss
    /// burst, and after a command 20 ms late, it still fires at three periods of silence
    /// (the lead's test waits out twice the longest recent gap).
    #[test]
    fn the_brake_does_not_wait_out_the_links_gaps() {
        let cfg = FeedforwardConfig::default();
        let ms = 1_000_000u64;
        let arrive = |ff: &mut Feedforward, sent_ns: u64, recv_ns: u64| {
            ff.observe(&cfg, sent_ns, recv_ns, Vector3::zeros());
        };
        let mut ff = Feedforward::default();
        ff.reset(0, Vector3::zeros());
        for i in 1..=200 {
            arrive(&mut ff, i * ms, i * ms);
        }
        // 80 commands lost: the next arrives 80 ms after the last, sent 80 ms after it.
        arrive(&mut ff, 280 * ms, 280 * ms);
        arrive(&mut ff, 281 * ms, 281 * ms);
        assert!(!ff.silent_for_brake(2 * ms));
        assert!(ff.silent_for_brake(3 * ms));
        // One command 20 ms late, the next on time behind it.
        arrive(&mut ff, 282 * ms, 302 * ms);
        arrive(&mut ff, 283 * ms, 302 * ms);
        assert!(ff.silent_for_brake(3 * ms));
    }
}
