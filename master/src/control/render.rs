//! Force rendering: equation (10), gain shaping (ramp in, fade out), delay-scheduled
//! damping, clamping, then the passivity controller of the configured scheme: the one-port
//! observer ([`super::passivity`]) or the master's port of the two-port controller
//! ([`super::two_port`]). The master port's energy sums are kept in both schemes: the
//! commands report them.

use nalgebra::{Point3, Vector3};
use teleop_kinematics::frames::baxter_to_omni_vector;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_protocol::slave_to_master::State;

use super::config::{DampingConfig, DesiredVariant, ForceConfig, ECHOED_RESUME_FRACTION};
use super::contact_model::{ContactModel, ContactModelConfig};
use super::events::{ControlEvent, ControlEvents};
use super::history::TargetHistory;
use super::passivity::{PassivityObserver, PassivityScheme, PassivityStep};
use super::two_port::{MasterPort, PortSettings};

/// Damping chosen for a round trip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampingSchedule {
    /// Viscous damping at the stylus, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Factor applied to the spring (1 unless the damping hit its maximum).
    pub stiffness_scale: f64,
    /// True when the damping needed exceeded the maximum.
    pub saturated: bool,
}

impl DampingSchedule {
    /// `B = max(min, factor · K_dev · (τ + lag))`. When that exceeds `max`, `B = max` and the
    /// spring is scaled down by `max / B_needed`, so that `B ≥ factor · K_effective · (τ + lag)`
    /// holds in every case (the delayed spring stays passive).
    /// With scheduling disabled, `B = min` and the spring is left alone.
    pub fn schedule(cfg: &DampingConfig, k_dev_n_per_m: f64, rtt_s: f64) -> DampingSchedule {
        if !cfg.enabled {
            return DampingSchedule {
                damping_n_s_per_m: cfg.min_n_s_per_m,
                stiffness_scale: 1.0,
                saturated: false,
            };
        }
        let tau = rtt_s.max(0.0) + cfg.servo_lag_s;
        let needed = cfg.passivity_factor * k_dev_n_per_m * tau;
        if needed > cfg.max_n_s_per_m {
            DampingSchedule {
                damping_n_s_per_m: cfg.max_n_s_per_m,
                stiffness_scale: cfg.max_n_s_per_m / needed,
                saturated: true,
            }
        } else {
            DampingSchedule {
                damping_n_s_per_m: needed.max(cfg.min_n_s_per_m),
                stiffness_scale: 1.0,
                saturated: false,
            }
        }
    }
}

pub(crate) struct RenderInput<'a> {
    pub(crate) engaged: bool,
    /// The master is engaged (not merely fading after losing the link).
    pub(crate) pressing: bool,
    pub(crate) usable: bool,
    pub(crate) state: Option<&'a State>,
    pub(crate) current_target_m: Point3<f64>,
    pub(crate) stylus_device_m: Option<Point3<f64>>,
    pub(crate) now_ns: u64,
    pub(crate) device_stiffness_per_k_f: f64,
    pub(crate) mapping: &'a WorkspaceMapping,
    pub(crate) max_force_n: f64,
    /// Master → slave motion scale, slave metres per stylus metre, along the axis that moves
    /// the least (the coupling reported to the slave is then never below the true one).
    pub(crate) min_motion_scale: f64,
}

pub(crate) struct RenderOutput {
    pub(crate) force_n: Vector3<f64>,
    pub(crate) gain: f64,
    pub(crate) spring_force_n: Vector3<f64>,
    pub(crate) damping_force_n: Vector3<f64>,
    pub(crate) damping: DampingSchedule,
    pub(crate) velocity_m_s: Vector3<f64>,
    pub(crate) passivity: PassivityStep,
    /// The coupling stiffness rendered this tick, at the slave's side, N/m.
    pub(crate) coupling_n_per_m: f64,
}

#[derive(Debug, Clone)]
pub(crate) struct ForceRenderer {
    cfg: ForceConfig,
    gain: f64,
    last_now_ns: Option<u64>,
    last_stylus_m: Option<Point3<f64>>,
    velocity_m_s: Vector3<f64>,
    rtt_estimate_s: f64,
    rtt_seen: bool,
    spring_n: Vector3<f64>,
    observer: PassivityObserver,
    port: MasterPort,
    contact: ContactModel,
    echoed_suspended: bool,
    clearance_holding: bool,
}

impl ForceRenderer {
    pub(crate) fn new(cfg: &ForceConfig) -> ForceRenderer {
        ForceRenderer {
            cfg: *cfg,
            gain: 0.0,
            last_now_ns: None,
            last_stylus_m: None,
            velocity_m_s: Vector3::zeros(),
            rtt_estimate_s: 0.0,
            rtt_seen: false,
            spring_n: Vector3::zeros(),
            observer: PassivityObserver::new(cfg.passivity),
            port: MasterPort::default(),
            contact: ContactModel::new(ContactModelConfig::default()),
            echoed_suspended: false,
            clearance_holding: false,
        }
    }

    /// A new engagement: the gain ramps in from zero and the observer starts from zero
    /// stored energy.
    pub(crate) fn reset_gain(&mut self) {
        self.gain = 0.0;
        self.spring_n = Vector3::zeros();
        self.observer.reset();
        self.port.reset();
        self.contact.reset();
    }

    /// Moves the spring force toward `slave_force_n` (slave frame, before the stiffness
    /// scale) at most `max_rate_n_per_s`: a new state that moves it far is felt within tens
    /// of milliseconds, not as a knock.
    fn slew_spring_toward(
        &mut self,
        slave_force_n: &Vector3<f64>,
        mapping: &WorkspaceMapping,
        stiffness_scale: f64,
        dt_s: f64,
    ) {
        let master = mapping.rotate_slave_to_master(slave_force_n);
        let wanted = baxter_to_omni_vector(&master) * stiffness_scale;
        let step = wanted - self.spring_n;
        let max_step = self.cfg.max_rate_n_per_s * dt_s;
        self.spring_n += if step.norm() > max_step {
            step * (max_step / step.norm())
        } else {
            step
        };
    }

    /// The clearance cue in the slave's frame, N: along the direction that opens the gap,
    /// scaled by how far into the slow-down band the slave's guard found the arm (zero
    /// outside it, and on an arm without a guard).
    fn clearance_cue_n(&self, state: &State) -> Vector3<f64> {
        let c = &state.clearance;
        Vector3::from(c.away_f64()) * (self.cfg.clearance_cue_n * f64::from(c.closeness))
    }

    /// Whether the contact model holds a surface (the force felt is a contact's).
    pub(crate) fn in_contact(&self) -> bool {
        self.contact.surface().is_some()
    }

    /// The master's port of the channel (its sums are reported in every command).
    pub(crate) fn port(&self) -> &MasterPort {
        &self.port
    }

    pub(crate) fn observer(&self) -> &PassivityObserver {
        &self.observer
    }

    pub(crate) fn observer_mut(&mut self) -> &mut PassivityObserver {
        &mut self.observer
    }

    pub(crate) fn rtt_estimate_s(&self) -> f64 {
        self.rtt_estimate_s
    }

    /// The variant this tick renders: the configured one, except that an echoed variant is
    /// suspended above `echoed_max_rtt_s` of round trip (with hysteresis), and the events of
    /// a change.
    fn variant_now(&mut self, events: &mut ControlEvents) -> DesiredVariant {
        let DesiredVariant::Echoed = self.cfg.desired else {
            return self.cfg.desired;
        };
        let Some(limit_s) = self.cfg.echoed_max_rtt_s else {
            return DesiredVariant::Echoed;
        };
        if !self.echoed_suspended && self.rtt_estimate_s > limit_s {
            self.echoed_suspended = true;
            events.insert(ControlEvent::EchoedSuspended);
        } else if self.echoed_suspended && self.rtt_estimate_s < limit_s * ECHOED_RESUME_FRACTION {
            self.echoed_suspended = false;
            events.insert(ControlEvent::EchoedResumed);
        }
        if self.echoed_suspended {
            DesiredVariant::Current
        } else {
            DesiredVariant::Echoed
        }
    }

    /// Peak-hold estimate: a longer round trip is taken at once, a shorter one only slowly
    /// (time constant `rtt_decay_s`, per measurement of 1 ms), so one lucky echo never
    /// removes damping that a jittery link needs.
    pub(crate) fn observe_rtt(&mut self, rtt_s: f64) {
        if !rtt_s.is_finite() || rtt_s < 0.0 {
            return;
        }
        if !self.rtt_seen || rtt_s >= self.rtt_estimate_s {
            self.rtt_estimate_s = rtt_s;
            self.rtt_seen = true;
        } else {
            let w = (1e-3 / self.cfg.damping.rtt_decay_s).min(1.0);
            self.rtt_estimate_s += (rtt_s - self.rtt_estimate_s) * w;
        }
    }

    pub(crate) fn render(
        &mut self,
        input: &RenderInput<'_>,
        history: &TargetHistory,
        events: &mut ControlEvents,
    ) -> RenderOutput {
        let dt_s = self
            .last_now_ns
            .map_or(0.0, |t| input.now_ns.saturating_sub(t) as f64 * 1e-9)
            .min(0.05);
        self.last_now_ns = Some(input.now_ns);

        // Stylus velocity: finite difference (for the port energy), and its first-order
        // low-pass (for the scheduled damping).
        let mut raw_velocity_m_s = Vector3::zeros();
        match (input.stylus_device_m, self.last_stylus_m) {
            (Some(p), Some(prev)) if dt_s > 0.0 => {
                raw_velocity_m_s = (p - prev) / dt_s;
                let tc = 1.0 / (core::f64::consts::TAU * self.cfg.damping.velocity_cutoff_hz);
                let a = dt_s / (dt_s + tc);
                self.velocity_m_s += (raw_velocity_m_s - self.velocity_m_s) * a;
            }
            (None, _) => self.velocity_m_s = Vector3::zeros(),
            _ => {}
        }
        self.last_stylus_m = input.stylus_device_m;

        let k_dev = self.cfg.k_f_n_per_m * input.device_stiffness_per_k_f;
        let damping = DampingSchedule::schedule(&self.cfg.damping, k_dev, self.rtt_estimate_s);
        if damping.saturated && input.engaged {
            events.insert(ControlEvent::DampingSaturated);
        }

        if !input.engaged {
            // Disengaged (or clutched, handled by `usable` below): no force at once when the
            // deadman is released.
            self.gain = 0.0;
            self.spring_n = Vector3::zeros();
            self.port.reset();
            return RenderOutput {
                coupling_n_per_m: 0.0,
                force_n: Vector3::zeros(),
                gain: 0.0,
                spring_force_n: Vector3::zeros(),
                damping_force_n: Vector3::zeros(),
                damping,
                velocity_m_s: self.velocity_m_s,
                passivity: self.observer.idle(),
            };
        }

        // The force written last tick acted during the motion just measured.
        self.port.account(&(raw_velocity_m_s * dt_s));
        if let (true, Some(state)) = (input.usable, input.state) {
            self.port.observe_peer_input(state.energy.granted_j());
            let error = Vector3::from(state.position_error_m_f64());
            let slave_force = match self.variant_now(events) {
                DesiredVariant::Echoed => error * self.cfg.k_f_n_per_m,
                DesiredVariant::Model => match history.get(state.echo_seq) {
                    Some(echoed_target) => {
                        self.contact.observe(
                            state.seq,
                            state.slave_sent_ns,
                            echoed_target + error,
                            error,
                            input.current_target_m,
                        );
                        self.contact
                            .force_n(&input.current_target_m, self.cfg.k_f_n_per_m)
                    }
                    None => {
                        events.insert(ControlEvent::HistoryMiss);
                        Vector3::zeros()
                    }
                },
                DesiredVariant::Current => match history.get(state.echo_seq) {
                    Some(echoed_target) => {
                        (echoed_target.coords + error - input.current_target_m.coords)
                            * self.cfg.k_f_n_per_m
                    }
                    None => {
                        events.insert(ControlEvent::HistoryMiss);
                        error * self.cfg.k_f_n_per_m
                    }
                },
            };
            let slave_force = slave_force + self.clearance_cue_n(state);
            let holding = state.clearance.code.holds();
            if holding != self.clearance_holding {
                self.clearance_holding = holding;
                events.insert(if holding {
                    ControlEvent::ClearanceHolding
                } else {
                    ControlEvent::ClearanceFree
                });
            }
            self.slew_spring_toward(&slave_force, input.mapping, damping.stiffness_scale, dt_s);
        }
        // The contact model is local: while the states are stale or the slave holds (a
        // dropout, the watchdog), the surface the arm was last held by is still rendered
        // against the current target, so a hand pressing on it stays where it is through a
        // dropout of seconds and the same press goes on when the link is back. Every other
        // desired position keeps the last spring force and fades it with the gain.
        // Only while the press lasts: a master that lost its slave fades like any other.
        let local_model =
            input.pressing && !input.usable && self.cfg.desired == DesiredVariant::Model;
        if local_model {
            let slave_force = self
                .contact
                .force_n(&input.current_target_m, self.cfg.k_f_n_per_m);
            self.slew_spring_toward(&slave_force, input.mapping, damping.stiffness_scale, dt_s);
        }

        let target_gain = if input.usable || local_model {
            1.0
        } else {
            0.0
        };
        let rate = if target_gain > self.gain {
            if self.cfg.ramp_s > 0.0 {
                dt_s / self.cfg.ramp_s
            } else {
                1.0
            }
        } else {
            dt_s / self.cfg.fade_s
        };
        self.gain += (target_gain - self.gain).clamp(-rate, rate);

        let damping_n = -self.velocity_m_s * damping.damping_n_s_per_m;
        let mut force = (self.spring_n + damping_n) * self.gain;
        let norm = force.norm();
        if !norm.is_finite() {
            force = Vector3::zeros();
        } else if norm > input.max_force_n {
            force *= input.max_force_n / norm;
            events.insert(ControlEvent::ForceClamped);
        }
        self.observer
            .set_scheduled_damping(damping.damping_n_s_per_m * self.gain);
        let passivity = match self.cfg.passivity.scheme {
            PassivityScheme::OnePort => {
                let step = self
                    .observer
                    .step(&force, &raw_velocity_m_s, dt_s, input.max_force_n);
                self.port.record_written(&step.force_n);
                step
            }
            PassivityScheme::TwoPort => {
                let cfg = self.observer.config();
                let step = self.port.step(
                    &force,
                    &raw_velocity_m_s,
                    dt_s,
                    &PortSettings {
                        stiffness_n_per_m: k_dev * cfg.book_stiffness_ratio,
                        harvest_n_s_per_m: cfg.harvest_damping_n_s_per_m * self.gain,
                        reserve_j: cfg.reserve_j,
                        pool_time_constant_s: cfg.pool_time_constant_s,
                        max_force_n: input.max_force_n,
                    },
                );
                PassivityStep {
                    force_n: step.force_n,
                    energy_j: self.port.pool_j(),
                    damping_n_s_per_m: step.damping_n_s_per_m,
                    active: step.active,
                }
            }
        };
        let coupling_n_per_m = if input.min_motion_scale > 0.0 {
            self.cfg.k_f_n_per_m * damping.stiffness_scale * self.gain / input.min_motion_scale
        } else {
            0.0
        };
        RenderOutput {
            coupling_n_per_m,
            force_n: passivity.force_n,
            passivity,
            gain: self.gain,
            spring_force_n: self.spring_n,
            damping_force_n: damping_n,
            damping,
            velocity_m_s: self.velocity_m_s,
        }
    }
}
