//! Pure-core tests of the master controller: the mapping chain, engagement and clutch,
//! and every stage of the force rendering, on an explicit clock.

mod common;

use approx::assert_relative_eq;
use common::{sample, state, HOME_Q, MS};
use nalgebra::{Point3, Vector3};
use teleop_kinematics::frames::baxter_to_omni_vector;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::geometry::wrist_position_device_m;
use teleop_master::control::{
    device_stiffness_per_k_f, ControlConfig, ControlEvent, ControlInput, ControlOutput, Controller,
    DampingSchedule, DesiredVariant, Engagement,
};
use teleop_master::device::DeviceSample;
use teleop_protocol::common::SlaveMode;
use teleop_protocol::slave_to_master::State;

/// Drives a controller tick by tick at 1 kHz and answers each command with a slave state.
struct Rig {
    ctl: Controller,
    now_ns: u64,
    version: u64,
    last: Option<(u64, State)>,
}

impl Rig {
    fn new(config: ControlConfig) -> Rig {
        Rig {
            ctl: Controller::new(config, None).unwrap(),
            now_ns: 1_000 * MS,
            version: 0,
            last: None,
        }
    }

    fn tick(&mut self, sample: DeviceSample) -> ControlOutput {
        self.now_ns += MS;
        self.ctl.step(&ControlInput {
            sample,
            state: self.last,
            peer_ready: true,
            peer_session: 0,
            now_ns: self.now_ns,
        })
    }

    /// A state arrives before the next tick.
    fn deliver(&mut self, s: State) {
        self.version += 1;
        self.last = Some((self.version, s));
    }

    /// Ticks with the deadman released, then pressed: engaged.
    fn engage(&mut self) -> ControlOutput {
        self.tick(sample(HOME_Q, false, false));
        let out = self.tick(sample(HOME_Q, true, false));
        assert!(out.events.contains(ControlEvent::Engaged));
        out
    }

    /// Ticks `n` times holding `q`, each command answered at once with error `e`.
    fn run_answered(&mut self, n: usize, q: [f64; 6], e: [f64; 3]) -> ControlOutput {
        let mut out = None;
        for _ in 0..n {
            let o = self.tick(sample(q, true, false));
            let cmd = o.command.unwrap();
            self.deliver(state(cmd.seq, cmd.sent_ns, e));
            out = Some(o);
        }
        out.unwrap()
    }
}

/// The force the controller should render for a slave-frame error, before gain and clamp.
fn expected_spring(cfg: &ControlConfig, e: [f64; 3]) -> Vector3<f64> {
    let f_slave = Vector3::from(e) * cfg.force.k_f_n_per_m;
    baxter_to_omni_vector(&cfg.mapping.rotate_slave_to_master(&f_slave))
}

#[test]
fn mapping_chain_matches_hand_computed_values() {
    let ctl = Controller::new(ControlConfig::eq10_one_port(), None).unwrap();
    // All DH angles zero: wrist centre at (L, 0, -L) in DH frame 0 = (0, -L, L) in device
    // axes; eq. 3 gives (L, 0, -L) in Baxter axes, 133.35 mm each.
    let m = ctl.map_sample(&sample([0.0; 6], false, false));
    let l = 0.13335;
    assert_relative_eq!(
        m.stylus_device.translation.vector,
        Vector3::new(0.0, -l, l),
        epsilon = 1e-12
    );
    // Eq. 5 with the paper's left-arm values: S ⊙ p + T, then 45° about z.
    let x = 0.0041 * 133.35 + 0.701;
    let y = 0.210;
    let z = 0.0041 * -133.35 + 0.129;
    let c = std::f64::consts::FRAC_1_SQRT_2;
    let expected = Vector3::new(c * (x - y), c * (x + y), z);
    assert_relative_eq!(m.mapped_slave.translation.vector, expected, epsilon = 1e-12);
    assert_relative_eq!(
        expected,
        Vector3::new(0.733789, 1.030774, -0.417735),
        epsilon = 1e-6
    );

    // Raw angles: the waist sign is flipped and the elbow is relative to ground.
    let s = sample([0.3, 0.5, 0.2, 0.0, 0.0, 0.0], false, false);
    assert_relative_eq!(s.joints_rad[0], -0.3);
    assert_relative_eq!(s.joints_rad[2], 0.7);
    let m = ctl.map_sample(&s);
    assert_relative_eq!(m.q_dh_rad[..3], [0.3, 0.5, 0.2][..], epsilon = 1e-12);
    // FK of the kinematics crate agrees with the closed form used by the simulator.
    let closed = wrist_position_device_m(&[0.3, 0.5, 0.2]);
    assert_relative_eq!(
        m.stylus_device.translation.vector,
        closed.coords,
        epsilon = 1e-12
    );
}

#[test]
fn commands_carry_the_mapped_pose_mode_and_angles() {
    let mut rig = Rig::new(ControlConfig::eq10_one_port());
    let out = rig.engage();
    let cmd = out.command.unwrap();
    let mapped = out.telemetry.mapped.unwrap();
    assert_eq!(cmd.engage_epoch, 1);
    assert!(cmd.buttons.operator_present && !cmd.buttons.clutch);
    assert_relative_eq!(
        Vector3::from(cmd.pose.position_m),
        mapped.mapped_slave.translation.vector,
        epsilon = 1e-12
    );
    assert_relative_eq!(cmd.omni_angles_rad[..], HOME_Q[..], epsilon = 1e-12);
    let q = nalgebra::Quaternion::from(nalgebra::Vector4::new(
        cmd.pose.orientation_wxyz[1],
        cmd.pose.orientation_wxyz[2],
        cmd.pose.orientation_wxyz[3],
        cmd.pose.orientation_wxyz[0],
    ));
    assert_relative_eq!(q.norm(), 1.0, epsilon = 1e-12);
    assert_eq!(cmd.sent_ns, rig.now_ns);
    // Sequence numbers increase by one per tick.
    let next = rig.tick(sample(HOME_Q, true, false)).command.unwrap();
    assert_eq!(next.seq, cmd.seq + 1);
}

#[test]
fn engagement_needs_the_link_a_calibrated_device_and_a_fresh_press() {
    let mut ctl = Controller::new(ControlConfig::eq10_one_port(), None).unwrap();
    let mut now = 0;
    let mut step = |ctl: &mut Controller, s: DeviceSample, ready: bool| {
        now += MS;
        ctl.step(&ControlInput {
            sample: s,
            state: None,
            peer_ready: ready,
            peer_session: 0,
            now_ns: now,
        })
    };
    // Deadman held from the start, link not ready: refused.
    let out = step(&mut ctl, sample(HOME_Q, true, false), false);
    assert!(out.events.contains(ControlEvent::PeerNotReady));
    assert_eq!(ctl.engagement(), Engagement::Disengaged);
    // Link ready, but the deadman was held before: press again.
    let out = step(&mut ctl, sample(HOME_Q, true, false), true);
    assert!(out.events.contains(ControlEvent::PressAgain));
    assert_eq!(ctl.engagement(), Engagement::Disengaged);
    assert!(!out.command.unwrap().buttons.operator_present);
    // Uncalibrated device: no engagement.
    step(&mut ctl, sample(HOME_Q, false, false), true);
    let mut uncal = sample(HOME_Q, true, false);
    uncal.calibrated = false;
    let out = step(&mut ctl, uncal, true);
    assert!(out.events.contains(ControlEvent::NotCalibrated));
    assert_eq!(ctl.engagement(), Engagement::Disengaged);
    // Calibrated, released once, pressed: engaged.
    step(&mut ctl, sample(HOME_Q, false, false), true);
    let out = step(&mut ctl, sample(HOME_Q, true, false), true);
    assert!(out.events.contains(ControlEvent::Engaged));
    // Losing the link disengages; it does not re-engage while the deadman stays held.
    let out = step(&mut ctl, sample(HOME_Q, true, false), false);
    assert!(out.events.contains(ControlEvent::Disengaged));
    let out = step(&mut ctl, sample(HOME_Q, true, false), true);
    assert_eq!(ctl.engagement(), Engagement::Disengaged, "{:?}", out.events);
    // Non-finite sample: no command at all.
    let mut bad = sample(HOME_Q, false, false);
    bad.joints_rad[1] = f64::NAN;
    let out = step(&mut ctl, bad, true);
    assert!(out.command.is_none() && out.events.contains(ControlEvent::InvalidSample));
    assert_eq!(out.force.force_n, Vector3::zeros());
}

/// Re-pairing (`teleop_master::pairing`): a new session of the network side wants a fresh
/// press, even when the servo never saw the link go down in between, and a press that
/// began before the new session was ready (during the switch) does not engage it.
#[test]
fn a_deadman_held_across_a_new_session_does_not_engage_it() {
    let mut ctl = Controller::new(ControlConfig::eq10_one_port(), None).unwrap();
    let mut now = 0;
    let mut step = |ctl: &mut Controller, deadman: bool, clutch: bool, ready: bool, session| {
        now += MS;
        ctl.step(&ControlInput {
            sample: sample(HOME_Q, deadman, clutch),
            state: None,
            peer_ready: ready,
            peer_session: session,
            now_ns: now,
        })
    };
    // Session 1: released, pressed, engaged.
    step(&mut ctl, false, false, true, 1);
    let out = step(&mut ctl, true, false, true, 1);
    assert!(out.events.contains(ControlEvent::Engaged));
    // Session 2 without a tick that saw the link down: disengaged, and the held deadman
    // does not engage it.
    let out = step(&mut ctl, true, false, true, 2);
    assert!(
        out.events.contains(ControlEvent::Disengaged),
        "{:?}",
        out.events
    );
    for _ in 0..5 {
        let out = step(&mut ctl, true, false, true, 2);
        assert_eq!(ctl.engagement(), Engagement::Disengaged);
        assert!(!out.command.unwrap().buttons.operator_present);
    }
    // Released and pressed in session 2: engaged.
    step(&mut ctl, false, false, true, 2);
    assert!(step(&mut ctl, true, false, true, 2)
        .events
        .contains(ControlEvent::Engaged));
    // A switch: disengaged by the operator, then the link down (switching) while the
    // operator presses, and the new session ready with the press still held.
    step(&mut ctl, false, false, true, 2);
    let out = step(&mut ctl, true, false, false, 2);
    assert!(out.events.contains(ControlEvent::PeerNotReady));
    let out = step(&mut ctl, true, false, true, 3);
    assert_eq!(ctl.engagement(), Engagement::Disengaged, "{:?}", out.events);
    let out = step(&mut ctl, true, false, true, 3);
    assert!(
        out.events.contains(ControlEvent::PressAgain),
        "{:?}",
        out.events
    );
    assert_eq!(ctl.engagement(), Engagement::Disengaged);
    step(&mut ctl, false, false, true, 3);
    assert!(step(&mut ctl, true, false, true, 3)
        .events
        .contains(ControlEvent::Engaged));
}

/// The device's request for the next target: the clutch held alone for 1 s while
/// disengaged, once per hold; never while engaged (there the clutch is the clutch), and the
/// deadman pressed meanwhile cancels it.
#[test]
fn the_clutch_held_alone_while_disengaged_asks_once_for_the_next_target() {
    let mut ctl = Controller::new(ControlConfig::eq10_one_port(), None).unwrap();
    let mut now = 0;
    let mut hold = |ctl: &mut Controller, deadman: bool, clutch: bool, ticks: usize| {
        let mut asks = 0;
        for _ in 0..ticks {
            now += MS;
            let out = ctl.step(&ControlInput {
                sample: sample(HOME_Q, deadman, clutch),
                state: None,
                peer_ready: true,
                peer_session: 1,
                now_ns: now,
            });
            asks += usize::from(out.events.contains(ControlEvent::NextTarget));
        }
        asks
    };
    assert_eq!(hold(&mut ctl, false, false, 10), 0);
    assert_eq!(hold(&mut ctl, false, true, 990), 0, "not before 1 s");
    assert_eq!(hold(&mut ctl, false, true, 2000), 1, "once per hold");
    assert_eq!(hold(&mut ctl, false, false, 10), 0);
    // The deadman pressed during the hold cancels it (and engages: the clutch then clutches).
    assert_eq!(hold(&mut ctl, false, true, 500), 0);
    assert_eq!(hold(&mut ctl, true, true, 1500), 0);
    assert_ne!(ctl.engagement(), Engagement::Disengaged);
    // Engaged, the clutch held long: clutching, no request.
    hold(&mut ctl, true, false, 10);
    assert_eq!(hold(&mut ctl, true, true, 2000), 0);
    assert_eq!(ctl.engagement(), Engagement::Clutched);
}

#[test]
fn force_is_zero_while_disengaged_and_drops_at_once_on_release() {
    let cfg = ControlConfig::eq10_one_port();
    let mut rig = Rig::new(cfg);
    let e = [0.02, -0.01, 0.005];
    // Disengaged, slave reporting a large error: no force.
    for _ in 0..50 {
        let out = rig.tick(sample(HOME_Q, false, false));
        let cmd = out.command.unwrap();
        rig.deliver(state(cmd.seq, cmd.sent_ns, e));
        assert_eq!(out.force.force_n, Vector3::zeros());
    }
    rig.engage();
    let out = rig.run_answered(1000, HOME_Q, e);
    assert!(out.force.force_n.norm() > 0.5);
    // Release: zero in the same tick.
    let out = rig.tick(sample(HOME_Q, false, false));
    assert!(out.events.contains(ControlEvent::Disengaged));
    assert_eq!(out.force.force_n, Vector3::zeros());
}

#[test]
fn force_ramps_in_after_engaging_and_points_toward_the_slave() {
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.damping.min_n_s_per_m = 0.0;
    let mut rig = Rig::new(cfg);
    let e = [0.01, 0.0, 0.0];
    rig.engage();
    // Every state answered within the tick: rtt 1 ms. Half way through the 0.5 s ramp the
    // gain is about one half.
    let out = rig.run_answered(250, HOME_Q, e);
    assert!(
        (out.telemetry.gain - 0.5).abs() < 0.01,
        "{}",
        out.telemetry.gain
    );
    let out = rig.run_answered(300, HOME_Q, e);
    assert_eq!(out.telemetry.gain, 1.0);
    let expected = expected_spring(&cfg, e);
    // Stylus at rest: no damping force.
    assert_relative_eq!(out.force.force_n, expected, epsilon = 1e-6);
    assert_relative_eq!(out.force.force_n.norm(), 50.0 * 0.01, epsilon = 1e-6);
    // Toward the slave: the slave is ahead along +x of the slave frame, so the stylus is
    // pulled along the direction that moves the target along +x.
    let ctl = &rig.ctl;
    let m0 = ctl.map_sample(&sample(HOME_Q, false, false));
    let dir = out.force.force_n.normalize() * 1e-4;
    let p_moved = m0.stylus_device.translation.vector + dir;
    let aligned = teleop_kinematics::frames::omni_to_baxter() * p_moved * 1000.0;
    let target_moved = cfg.mapping.master_to_slave(&Point3::from(aligned));
    let delta = target_moved.coords - m0.mapped_slave.translation.vector;
    assert!(delta.normalize().dot(&Vector3::x()) > 0.999, "{delta}");
}

#[test]
fn force_is_clamped_to_the_lower_of_config_and_device_limits() {
    let mut rig = Rig::new(ControlConfig::eq10_one_port());
    rig.engage();
    let out = rig.run_answered(600, HOME_Q, [0.5, 0.0, 0.0]);
    assert!(out.events.contains(ControlEvent::ForceClamped));
    assert_relative_eq!(out.force.force_n.norm(), 3.3, epsilon = 1e-9);

    let mut rig = Rig::new(ControlConfig::eq10_one_port());
    rig.ctl = Controller::new(ControlConfig::eq10_one_port(), Some(2.0)).unwrap();
    assert_eq!(rig.ctl.max_force_n(), 2.0);
    rig.engage();
    let out = rig.run_answered(600, HOME_Q, [0.5, 0.0, 0.0]);
    assert_relative_eq!(out.force.force_n.norm(), 2.0, epsilon = 1e-9);
}

#[test]
fn force_fades_within_50_ms_when_the_state_goes_stale() {
    let cfg = ControlConfig::eq10_one_port();
    let mut rig = Rig::new(cfg);
    rig.engage();
    let e = [0.02, 0.01, 0.0];
    let full = rig.run_answered(700, HOME_Q, e).force.force_n.norm();
    assert!(full > 1.0);
    // No state for 100 ms: still full force (the timeout is 100 ms).
    let mut stale_at = None;
    for k in 1..=200u64 {
        let out = rig.tick(sample(HOME_Q, true, false));
        if out.events.contains(ControlEvent::StateStale) {
            stale_at = Some(k);
        }
        match stale_at {
            None => assert_relative_eq!(out.force.force_n.norm(), full, epsilon = 1e-9),
            Some(s) if k == s + 25 => {
                let ratio = out.force.force_n.norm() / full;
                assert!((ratio - 0.5).abs() < 0.05, "half way: {ratio}");
            }
            Some(s) if k >= s + 50 => assert_eq!(out.force.force_n.norm(), 0.0, "tick {k}"),
            _ => {}
        }
    }
    // The last state was taken in at the first tick above: stale once older than 100 ms.
    assert_eq!(stale_at, Some(102));
    // A fresh state again: the force ramps back in, it does not jump.
    let out = rig.run_answered(1, HOME_Q, e);
    let out2 = rig.run_answered(1, HOME_Q, e);
    assert!(
        out.events.contains(ControlEvent::StateFresh) || out2.force.force_n.norm() < 0.1 * full
    );
    assert!(out2.force.force_n.norm() < 0.1 * full);
}

#[test]
fn the_contact_model_is_felt_through_a_dropout_and_a_hold_and_stops_at_a_release() {
    // The default: the contact model. The arm is held 10 mm short of its command (a
    // surface); every command answered at once, the slave's clock running with the master's.
    let mut rig = Rig::new(ControlConfig::default());
    rig.engage();
    let e = [0.0, 0.0, 0.01];
    let answered = |rig: &mut Rig, n: usize, mode: SlaveMode| {
        let mut out = None;
        for _ in 0..n {
            let o = rig.tick(sample(HOME_Q, true, false));
            let cmd = o.command.unwrap();
            let mut s = state(cmd.seq, cmd.sent_ns, e);
            s.slave_sent_ns = cmd.sent_ns;
            s.mode = mode;
            // The slave grants the energy a still stylus cannot harvest.
            s.energy.granted_j = 0.05;
            rig.deliver(s);
            out = Some(o);
        }
        out.unwrap()
    };
    let held = answered(&mut rig, 700, SlaveMode::Engaged).force.force_n;
    assert!(held.norm() > 0.3, "the surface is rendered: {held}");
    // A dropout of 3 s: no state at all. The surface stays (the stylus has not moved).
    for k in 0..3000 {
        let out = rig.tick(sample(HOME_Q, true, false));
        // Stale after the state timeout (100 ms), rendered locally all the same.
        assert!(k < 105 || !out.telemetry.state_usable, "tick {k}");
        assert!(
            (out.force.force_n - held).norm() < 1e-9,
            "tick {k}: {} vs {held}",
            out.force.force_n
        );
    }
    // The slave holds (its watchdog fired): still the surface.
    let out = answered(&mut rig, 100, SlaveMode::Holding);
    assert!((out.force.force_n - held).norm() < 1e-9);
    // The deadman released: nothing, at once.
    let out = rig.tick(sample(HOME_Q, false, false));
    assert_eq!(out.force.force_n, Vector3::zeros());
}

#[test]
fn force_fades_when_the_slave_is_not_engaged_and_ignores_echoes_of_an_old_epoch() {
    let mut rig = Rig::new(ControlConfig::eq10_one_port());
    rig.engage();
    let e = [0.02, 0.0, 0.0];
    let full = rig.run_answered(700, HOME_Q, e).force.force_n.norm();
    // The slave drops to Holding.
    let mut faded_by = None;
    for k in 1..=100 {
        let out = rig.tick(sample(HOME_Q, true, false));
        let cmd = out.command.unwrap();
        let mut s = state(cmd.seq, cmd.sent_ns, e);
        s.mode = SlaveMode::Holding;
        rig.deliver(s);
        if k == 1 {
            assert!(out.force.force_n.norm() > 0.9 * full);
        }
        if faded_by.is_none() && out.force.force_n.norm() == 0.0 {
            faded_by = Some(k);
        }
    }
    assert!(faded_by.unwrap() <= 52, "{faded_by:?}");
    // Re-engage (release, press): a state that still answers the old epoch gives no force.
    rig.tick(sample(HOME_Q, false, false));
    let out = rig.tick(sample(HOME_Q, true, false));
    assert_eq!(out.telemetry.engage_epoch, 2);
    let old = state(5, rig.now_ns - 10 * MS, [0.05, 0.0, 0.0]);
    for _ in 0..300 {
        rig.deliver(old);
        let out = rig.tick(sample(HOME_Q, true, false));
        assert!(!out.telemetry.state_usable);
        assert_eq!(out.force.force_n, Vector3::zeros());
    }
}

#[test]
fn clutch_re_indexes_without_a_jump() {
    let mut rig = Rig::new(ControlConfig::eq10_one_port());
    rig.engage();
    let e = [0.0; 3];
    let before = rig.run_answered(10, HOME_Q, e).command.unwrap();
    // Clutch pressed: the target freezes while the stylus moves away.
    let out = rig.tick(sample(HOME_Q, true, true));
    assert!(out.events.contains(ControlEvent::ClutchPressed));
    assert_eq!(rig.ctl.engagement(), Engagement::Clutched);
    let moved = [0.4, 0.9, -0.2, 0.5, 0.1, 0.0];
    for _ in 0..200 {
        let out = rig.tick(sample(moved, true, true));
        let cmd = out.command.unwrap();
        assert!(cmd.buttons.clutch && cmd.buttons.operator_present);
        assert_eq!(cmd.pose, before.pose, "target frozen while clutched");
    }
    // Motion scale may change now.
    rig.ctl.set_motion_scale(0.5).unwrap();
    // Release: the target continues from where it stopped.
    let out = rig.tick(sample(moved, true, false));
    assert!(out.events.contains(ControlEvent::ClutchReleased));
    let cmd = out.command.unwrap();
    assert_eq!(cmd.engage_epoch, before.engage_epoch + 1);
    for i in 0..3 {
        assert!((cmd.pose.position_m[i] - before.pose.position_m[i]).abs() < 1e-12);
    }
    for i in 0..4 {
        assert!((cmd.pose.orientation_wxyz[i] - before.pose.orientation_wxyz[i]).abs() < 1e-9);
    }
    // Further motion moves the target relatively, at the new scale.
    let moved2 = [0.45, 0.9, -0.2, 0.5, 0.1, 0.0];
    let out = rig.tick(sample(moved2, true, false));
    let cmd2 = out.command.unwrap();
    let m1 = rig
        .ctl
        .map_sample(&sample(moved, false, false))
        .mapped_slave
        .translation
        .vector;
    let m2 = rig
        .ctl
        .map_sample(&sample(moved2, false, false))
        .mapped_slave
        .translation
        .vector;
    let d_cmd = Vector3::from(cmd2.pose.position_m) - Vector3::from(cmd.pose.position_m);
    assert_relative_eq!(d_cmd, (m2 - m1) * 0.5, epsilon = 1e-12);
    // Scale changes are refused while engaged.
    assert!(rig.ctl.set_motion_scale(2.0).is_err());
}

#[test]
fn damping_is_scheduled_from_the_measured_round_trip() {
    let cfg = ControlConfig::eq10_one_port();
    let mut rig = Rig::new(cfg);
    rig.engage();
    // States answer the command sent 40 ms earlier.
    let mut sent: Vec<(u64, u64)> = Vec::new();
    let mut out = None;
    for _ in 0..600 {
        let o = rig.tick(sample(HOME_Q, true, false));
        let c = o.command.unwrap();
        sent.push((c.seq, c.sent_ns));
        if sent.len() > 40 {
            let (seq, t) = sent[sent.len() - 41];
            rig.deliver(state(seq, t, [0.0; 3]));
        }
        out = Some(o);
    }
    let t = out.unwrap().telemetry;
    assert_relative_eq!(t.rtt_estimate_s, 0.041, epsilon = 1e-9);
    let k_dev = cfg.force.k_f_n_per_m * device_stiffness_per_k_f(&cfg.mapping, 1.0);
    let tau = t.rtt_estimate_s + cfg.force.damping.servo_lag_s;
    assert!(t.damping_n_s_per_m >= 0.22 * k_dev * tau * t.stiffness_scale - 1e-12);
    assert_relative_eq!(t.damping_n_s_per_m, 0.22 * k_dev * tau, epsilon = 1e-9);
    assert_eq!(t.stiffness_scale, 1.0);

    // Long delays saturate the damping: the stiffness is lowered so passivity still holds.
    let d = cfg.force.damping;
    for rtt in [0.0, 0.01, 0.05, 0.1, 0.3, 1.0] {
        let s = DampingSchedule::schedule(&d, k_dev, rtt);
        assert!(s.damping_n_s_per_m <= d.max_n_s_per_m + 1e-12);
        let needed = 0.22 * k_dev * s.stiffness_scale * (rtt + d.servo_lag_s);
        assert!(s.damping_n_s_per_m >= needed - 1e-12, "rtt {rtt}: {s:?}");
        assert_eq!(s.saturated, s.stiffness_scale < 1.0);
    }
    assert!(DampingSchedule::schedule(&d, k_dev, 0.3).saturated);
}

#[test]
fn damping_opposes_stylus_motion() {
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.k_f_n_per_m = 0.0; // only damping
    cfg.force.damping.min_n_s_per_m = 2.0;
    let mut rig = Rig::new(cfg);
    rig.engage();
    rig.run_answered(600, HOME_Q, [0.0; 3]);
    let mut q = HOME_Q;
    let mut out = None;
    for _ in 0..100 {
        q[0] += 1e-4; // waist turning: the stylus moves sideways
        let o = rig.tick(sample(q, true, false));
        let c = o.command.unwrap();
        rig.deliver(state(c.seq, c.sent_ns, [0.0; 3]));
        out = Some(o);
    }
    let o = out.unwrap();
    let v = o.telemetry.stylus_velocity_m_s;
    assert!(v.norm() > 0.01);
    assert!(o.force.force_n.dot(&v) < 0.0);
    assert_relative_eq!(o.force.force_n, -v * 2.0, epsilon = 1e-9);
}

#[test]
fn echoed_and_current_desired_variants_differ_by_the_motion_during_the_round_trip() {
    for variant in [DesiredVariant::Echoed, DesiredVariant::Current] {
        let mut cfg = ControlConfig::eq10_one_port();
        cfg.force.desired = variant;
        // The formula of one tick, without the rate guard that spreads a change over ticks.
        cfg.force.max_rate_n_per_s = f64::MAX;
        let mut rig = Rig::new(cfg);
        rig.engage();
        let e = [0.001, 0.0, 0.0];
        rig.run_answered(600, HOME_Q, e);
        // Echo the command of this tick, then move and render with that (older) echo.
        let o = rig.tick(sample(HOME_Q, true, false));
        let c = o.command.unwrap();
        rig.deliver(state(c.seq, c.sent_ns, e));
        let moved = [
            HOME_Q[0] + 0.01,
            HOME_Q[1],
            HOME_Q[2],
            HOME_Q[3],
            HOME_Q[4],
            HOME_Q[5],
        ];
        let o2 = rig.tick(sample(moved, true, false));
        let x_then = Vector3::from(c.pose.position_m);
        let x_now = Vector3::from(o2.command.unwrap().pose.position_m);
        let slave_err = match variant {
            DesiredVariant::Echoed => Vector3::from(e),
            DesiredVariant::Current => x_then + Vector3::from(e) - x_now,
            DesiredVariant::Model => unreachable!("not in this test"),
        };
        let expected = baxter_to_omni_vector(
            &cfg.mapping
                .rotate_slave_to_master(&(slave_err * cfg.force.k_f_n_per_m)),
        );
        // The error travels as f32.
        assert_relative_eq!(o2.telemetry.spring_force_n, expected, epsilon = 1e-7);
    }
}

/// The echoed variant is a damper delayed by the round trip: above `echoed_max_rtt_s` the
/// controller renders the current variant instead, says so once, and goes back to echoed when
/// the round trip has fallen below 80 % of the limit.
#[test]
fn the_echoed_variant_is_suspended_over_a_long_round_trip() {
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.desired = DesiredVariant::Echoed;
    assert_eq!(cfg.force.echoed_max_rtt_s, Some(0.005));
    let mut rig = Rig::new(cfg);
    rig.engage();
    let e = [0.001, 0.0, 0.0];
    // Each state answers the command of `lag` ticks ago; the stylus moves all along, so the
    // two variants differ by the motion made during the round trip.
    let mut sent = std::collections::VecDeque::new();
    let mut run = |rig: &mut Rig, n: usize, lag: usize, k0: usize| {
        let mut suspended = 0;
        let mut resumed = 0;
        let mut last = None;
        for k in k0..k0 + n {
            let mut q = HOME_Q;
            q[0] += 0.05 * (k as f64 * 0.004).sin();
            // The state this tick renders answers the command delivered after the last tick.
            let rendered_answer = sent.front().copied();
            let o = rig.tick(sample(q, true, false));
            suspended += usize::from(o.events.contains(ControlEvent::EchoedSuspended));
            resumed += usize::from(o.events.contains(ControlEvent::EchoedResumed));
            sent.push_back(o.command.unwrap());
            while sent.len() > lag + 1 {
                sent.pop_front();
            }
            let answered = sent.front().unwrap();
            rig.deliver(state(answered.seq, answered.sent_ns, e));
            last = rendered_answer.map(|a| (o, a));
        }
        (suspended, resumed, last.unwrap())
    };
    // The spring before the gain, with the stiffness the damping schedule left.
    let echoed_spring = |o: &ControlOutput| expected_spring(&cfg, e) * o.telemetry.stiffness_scale;
    // 2 ms: echoed.
    let (s, r, (o, _)) = run(&mut rig, 800, 2, 0);
    assert_eq!((s, r), (0, 0));
    assert_relative_eq!(
        o.telemetry.spring_force_n,
        echoed_spring(&o),
        epsilon = 1e-7
    );
    // 40 ms: suspended once, then the current variant.
    let (s, r, (o, answered)) = run(&mut rig, 800, 40, 800);
    assert_eq!((s, r), (1, 0));
    let x_now = Vector3::from(o.command.unwrap().pose.position_m);
    let current = x_then_plus_error(&answered, e) - x_now;
    let expected = baxter_to_omni_vector(
        &cfg.mapping
            .rotate_slave_to_master(&(current * cfg.force.k_f_n_per_m)),
    ) * o.telemetry.stiffness_scale;
    assert_relative_eq!(o.telemetry.spring_force_n, expected, epsilon = 1e-7);
    assert!(
        (o.telemetry.spring_force_n - echoed_spring(&o)).norm() > 1e-3,
        "the stylus moved during the round trip, so the variants differ"
    );
    // 2 ms again: the estimate decays (1 s time constant), and echoed resumes once.
    let (s, r, (o, _)) = run(&mut rig, 6000, 2, 1600);
    assert_eq!((s, r), (0, 1));
    assert_relative_eq!(
        o.telemetry.spring_force_n,
        echoed_spring(&o),
        epsilon = 1e-7
    );
}

/// The answered command's target plus the slave's reported error, slave frame.
fn x_then_plus_error(
    answered: &teleop_protocol::master_to_slave::Command,
    e: [f64; 3],
) -> Vector3<f64> {
    Vector3::from(answered.pose.position_m) + Vector3::from(e)
}

#[test]
fn the_controller_is_deterministic() {
    let run = || {
        let mut rig = Rig::new(ControlConfig::eq10_one_port());
        rig.engage();
        let mut log = Vec::new();
        for k in 0..500 {
            let mut q = HOME_Q;
            q[0] += 1e-3 * (k as f64 * 0.01).sin();
            let o = rig.tick(sample(q, true, k % 200 > 150));
            if let Some(c) = o.command {
                rig.deliver(state(c.seq, c.sent_ns, [0.003, -0.002, 0.001]));
            }
            log.push((o.force.force_n, o.command.map(|c| c.pose)));
        }
        log
    };
    assert_eq!(run(), run());
}

#[test]
fn configs_out_of_range_name_the_field() {
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.fade_s = 0.2;
    let err = Controller::new(cfg, None).unwrap_err();
    assert!(err.to_string().contains("force.fade_s"), "{err}");
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.damping.passivity_factor = 0.1;
    let err = Controller::new(cfg, None).unwrap_err();
    assert!(err.to_string().contains("passivity_factor"), "{err}");
    let cfg = ControlConfig {
        mapping: WorkspaceMapping {
            scale_m_per_mm: Vector3::new(0.0, 1.0, 1.0),
            ..WorkspaceMapping::paper_left()
        },
        ..ControlConfig::eq10_one_port()
    };
    let err = Controller::new(cfg, None).unwrap_err();
    assert!(err.to_string().contains("mapping"), "{err}");
}

/// A waist motion of the stylus and a slave error whose eq. 10 force points along (`+1`) or
/// against (`−1`) it: the master is then an energy source (or sink) for the operator.
struct PortRig {
    rig: Rig,
    q: [f64; 6],
    error_m: [f64; 3],
}

const WAIST_STEP_RAD: f64 = 1e-4;

impl PortRig {
    fn new(cfg: ControlConfig, sign: f64) -> PortRig {
        let ctl = Controller::new(cfg, None).unwrap();
        let mut q1 = HOME_Q;
        q1[0] += WAIST_STEP_RAD;
        let p0 = ctl.map_sample(&sample(HOME_Q, true, false)).stylus_device;
        let p1 = ctl.map_sample(&sample(q1, true, false)).stylus_device;
        let dir_device = (p1.translation.vector - p0.translation.vector).normalize();
        // 10 mm of slave error, in the slave frame, whose force in the device axes is along
        // the motion.
        let device_to_slave = cfg.mapping.rotation() * teleop_kinematics::frames::omni_to_baxter();
        let e: Vector3<f64> = device_to_slave * dir_device * (0.01 * sign);
        let spring = expected_spring(&cfg, e.into());
        assert_relative_eq!(
            spring.normalize(),
            dir_device * sign.signum(),
            epsilon = 1e-9
        );
        let mut rig = Rig::new(cfg);
        rig.engage();
        rig.run_answered(600, HOME_Q, e.into());
        PortRig {
            rig,
            q: HOME_Q,
            error_m: e.into(),
        }
    }

    /// One tick with the waist turning, answered at once.
    fn step(&mut self) -> ControlOutput {
        self.q[0] += WAIST_STEP_RAD;
        let o = self.rig.tick(sample(self.q, true, false));
        let c = o.command.unwrap();
        self.rig.deliver(state(c.seq, c.sent_ns, self.error_m));
        o
    }
}

/// Eq. 10 alone, the passivity controller on or off, and its ceiling. The force is the
/// reported error itself (the echoed variant), so a constant error gives a constant force
/// while the stylus moves.
fn port_config(observer: bool, max_damping_n_s_per_m: f64) -> ControlConfig {
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.desired = DesiredVariant::Echoed;
    cfg.force.damping.enabled = false;
    cfg.force.passivity.enabled = observer;
    cfg.force.passivity.max_damping_n_s_per_m = max_damping_n_s_per_m;
    cfg
}

#[test]
fn the_observer_counts_the_energy_the_master_gives_out() {
    let mut pr = PortRig::new(port_config(false, 3.0), 1.0);
    let first = pr.step();
    let mut prev = pr
        .rig
        .ctl
        .map_sample(&sample(pr.q, true, false))
        .stylus_device;
    let mut expected_j = first.telemetry.observed_energy_j;
    let mut last = first;
    for _ in 0..300 {
        let o = pr.step();
        let now = pr
            .rig
            .ctl
            .map_sample(&sample(pr.q, true, false))
            .stylus_device;
        // The force of this tick times the displacement that led to it.
        expected_j -= o
            .force
            .force_n
            .dot(&(now.translation.vector - prev.translation.vector));
        prev = now;
        assert!(!o.telemetry.passivity_active);
        assert_eq!(o.telemetry.injected_damping_n_s_per_m, 0.0);
        last = o;
    }
    let t = last.telemetry;
    assert_relative_eq!(t.observed_energy_j, expected_j, epsilon = 1e-12);
    // 0.5 N along the motion for 0.3 s: the master gave the operator energy.
    assert!(t.observed_energy_j < -1e-3, "{}", t.observed_energy_j);
    // The force was not touched.
    assert_relative_eq!(last.force.force_n.norm(), 0.5, epsilon = 1e-6);
}

#[test]
fn the_controller_damps_just_enough_when_the_energy_goes_negative() {
    // With a ceiling high enough, the energy never goes below zero and the force along the
    // motion is removed once the credit is spent.
    let mut pr = PortRig::new(port_config(true, 1000.0), 1.0);
    let mut injected = 0;
    let mut last = None;
    for _ in 0..300 {
        let o = pr.step();
        assert!(
            o.telemetry.observed_energy_j >= -1e-12,
            "{}",
            o.telemetry.observed_energy_j
        );
        if o.telemetry.passivity_active {
            injected += 1;
            assert!(o.telemetry.injected_damping_n_s_per_m > 0.0);
            assert!(o.telemetry.injected_damping_n_s_per_m <= 1000.0);
        }
        last = Some(o);
    }
    assert!(injected > 250, "active in {injected} ticks of 300");
    let o = last.unwrap();
    let v = o.telemetry.stylus_velocity_m_s;
    assert!(
        o.force.force_n.dot(&v.normalize()).abs() < 0.05,
        "force along the motion {} N",
        o.force.force_n.dot(&v.normalize())
    );

    // With the default ceiling the damping saturates at it: the energy stays negative.
    let mut pr = PortRig::new(port_config(true, 3.0), 1.0);
    let mut max_injected: f64 = 0.0;
    for _ in 0..300 {
        let o = pr.step();
        max_injected = max_injected.max(o.telemetry.injected_damping_n_s_per_m);
    }
    assert_eq!(max_injected, 3.0);
    // A device that reports a lower ceiling lowers it.
    pr.rig.ctl.limit_max_damping(1.5);
    assert_eq!(pr.rig.ctl.max_injected_damping_n_s_per_m(), 1.5);
    assert_eq!(pr.step().telemetry.injected_damping_n_s_per_m, 1.5);
}

#[test]
fn a_master_that_absorbs_energy_is_left_alone() {
    let cfg = port_config(true, 3.0);
    let mut pr = PortRig::new(cfg, -1.0);
    // 0.5 N against about 20 mm/s for 2 s: some 20 mJ, twice the cap.
    for _ in 0..2000 {
        let o = pr.step();
        assert!(!o.telemetry.passivity_active);
        assert_eq!(o.telemetry.injected_damping_n_s_per_m, 0.0);
        assert!(o.telemetry.observed_energy_j > 0.0);
    }
    let o = pr.step();
    // Credited up to the cap, and the force is eq. 10 untouched.
    assert_relative_eq!(
        o.telemetry.observed_energy_j,
        cfg.force.passivity.max_stored_energy_j
    );
    assert_relative_eq!(o.force.force_n.norm(), 0.5, epsilon = 1e-6);
}

#[test]
fn the_observer_is_idle_while_disengaged_and_restarts_at_each_engagement() {
    let cfg = port_config(true, 3.0);
    let mut pr = PortRig::new(cfg, 1.0);
    for _ in 0..100 {
        pr.step();
    }
    // Released: no force, nothing observed, nothing injected.
    let o = pr.rig.tick(sample(pr.q, false, false));
    assert!(o.events.contains(ControlEvent::Disengaged));
    assert_eq!(o.force.force_n, Vector3::zeros());
    assert_eq!(o.telemetry.observed_energy_j, 0.0);
    assert_eq!(o.telemetry.injected_damping_n_s_per_m, 0.0);
    assert!(!o.telemetry.passivity_active);
    // Moving while disengaged changes nothing.
    for k in 0..50 {
        let mut q = pr.q;
        q[0] += k as f64 * 1e-3;
        let o = pr.rig.tick(sample(q, false, false));
        assert_eq!(o.telemetry.observed_energy_j, 0.0);
        assert!(!o.telemetry.passivity_active);
    }
    // Engaged again: the gain starts at zero and the energy at the initial credit.
    let o = pr.rig.tick(sample(pr.q, true, false));
    assert!(o.events.contains(ControlEvent::Engaged));
    assert_eq!(
        o.telemetry.observed_energy_j,
        cfg.force.passivity.initial_energy_j
    );
}

#[test]
fn plain_eq10_is_selectable() {
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.damping.enabled = false;
    cfg.force.passivity.enabled = false;
    let mut rig = Rig::new(cfg);
    rig.engage();
    // A 200 ms round trip that the scheduled damping would answer with its maximum.
    let mut sent: Vec<(u64, u64)> = Vec::new();
    let mut out = None;
    for _ in 0..800 {
        let o = rig.tick(sample(HOME_Q, true, false));
        assert!(!o.events.contains(ControlEvent::DampingSaturated));
        let c = o.command.unwrap();
        sent.push((c.seq, c.sent_ns));
        if sent.len() > 200 {
            let (seq, t) = sent[sent.len() - 201];
            rig.deliver(state(seq, t, [0.002, 0.0, 0.0]));
        }
        out = Some(o);
    }
    let t = out.unwrap().telemetry;
    assert!(t.rtt_estimate_s > 0.2);
    assert_eq!(t.damping_n_s_per_m, 0.0);
    assert_eq!(t.stiffness_scale, 1.0);
    assert_eq!(t.injected_damping_n_s_per_m, 0.0);
    let k_dev = cfg.force.k_f_n_per_m * device_stiffness_per_k_f(&cfg.mapping, 1.0);
    let s = DampingSchedule::schedule(&cfg.force.damping, k_dev, 0.2);
    assert_eq!(
        (s.damping_n_s_per_m, s.stiffness_scale, s.saturated),
        (0.0, 1.0, false)
    );
    // The same link with the schedule on saturates it.
    cfg.force.damping.enabled = true;
    assert!(DampingSchedule::schedule(&cfg.force.damping, k_dev, 0.2).saturated);
}

/// On a two-armed robot the slave's guard reports how close the arm is to the other arm or
/// the body and which way opens the gap: the stylus is pushed that way, in proportion to the
/// closeness, on top of the tracking error's spring; the master says once that the arm is
/// held, and once that it is free again.
#[test]
fn the_clearance_guard_pushes_the_stylus_the_way_that_opens_the_gap() {
    use teleop_protocol::{ClearanceCode, ClearanceReport};
    let mut cfg = ControlConfig::eq10_one_port();
    cfg.force.desired = DesiredVariant::Echoed;
    cfg.force.max_rate_n_per_s = f64::MAX;
    assert_eq!(cfg.force.clearance_cue_n, 1.0, "the default cue");
    let mut rig = Rig::new(cfg);
    rig.engage();
    let e = [0.002, 0.0, 0.0];
    rig.run_answered(600, HOME_Q, e);
    let answered = |rig: &mut Rig, report: ClearanceReport| {
        let o = rig.tick(sample(HOME_Q, true, false));
        let c = o.command.unwrap();
        let mut s = state(c.seq, c.sent_ns, e);
        s.clearance = report;
        rig.deliver(s);
        rig.tick(sample(HOME_Q, true, false))
    };
    let away = [0.0, 0.6, 0.8];
    let held = answered(
        &mut rig,
        ClearanceReport::new(ClearanceCode::Held, 0.05, 1.0, away),
    );
    let cue_slave = Vector3::from(away) * 1.0;
    let expected = expected_spring(&cfg, e)
        + baxter_to_omni_vector(&cfg.mapping.rotate_slave_to_master(&cue_slave));
    // The report travels as f32.
    assert_relative_eq!(held.telemetry.spring_force_n, expected, epsilon = 1e-6);
    assert!(held.events.contains(ControlEvent::ClearanceHolding));
    // Halfway into the band: half the cue; still held, so no second event.
    let half = answered(
        &mut rig,
        ClearanceReport::new(ClearanceCode::Held, 0.075, 0.5, away),
    );
    let expected_half = expected_spring(&cfg, e)
        + baxter_to_omni_vector(&cfg.mapping.rotate_slave_to_master(&(cue_slave * 0.5)));
    assert_relative_eq!(half.telemetry.spring_force_n, expected_half, epsilon = 1e-6);
    assert!(!half.events.contains(ControlEvent::ClearanceHolding));
    // Out of the band: the tracking error's spring alone, and the arm is free again.
    let free = answered(
        &mut rig,
        ClearanceReport::new(ClearanceCode::Free, 0.2, 0.0, away),
    );
    assert_relative_eq!(
        free.telemetry.spring_force_n,
        expected_spring(&cfg, e),
        epsilon = 1e-6
    );
    assert!(free.events.contains(ControlEvent::ClearanceFree));
}
