//! The simulated operator: geometry against the kinematics crate, the hand model through
//! the device interface, determinism, and the whole chain sim → controller.

mod common;

use approx::assert_relative_eq;
use common::MS;
use nalgebra::Vector3;
use teleop_kinematics::omni::geometry::{
    wrist_ik_device, wrist_position_device_m, POSITION_LIMITS_RAD,
};
use teleop_kinematics::omni::{omni_chain, raw_to_dh, OmniCalibration};
use teleop_master::control::{ControlConfig, ControlInput, Controller};
use teleop_master::device::sim::buttons::ButtonScript;
use teleop_master::device::sim::hand::HandParams;
use teleop_master::device::sim::script::{Motion, Script, SCRIPT_NAMES};
use teleop_master::device::sim::{SimConfig, SimDevice};
use teleop_master::device::{ForceCommand, HapticDevice};

#[test]
fn closed_form_position_kinematics_agree_with_the_dh_chain_and_invert() {
    let chain = omni_chain();
    let n = 12;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let f =
                    |(lo, hi): (f64, f64), t: usize| lo + (hi - lo) * (t as f64 + 0.5) / n as f64;
                let q = [
                    f(POSITION_LIMITS_RAD[0], i),
                    f(POSITION_LIMITS_RAD[1], j),
                    f(POSITION_LIMITS_RAD[2], k),
                ];
                let fk = chain.fk(&[q[0], q[1], q[2], 0.3, -0.2, 0.1]);
                let p = wrist_position_device_m(&q);
                assert_relative_eq!(fk.translation.vector, p.coords, epsilon = 1e-12);
                let ik = wrist_ik_device(&p);
                assert!(!ik.clamped, "{q:?}");
                // Near the limits two branches may both be inside them: compare positions.
                assert_relative_eq!(wrist_position_device_m(&ik.q_rad), p, epsilon = 1e-9);
                let r = q[1].cos() + (q[1] + q[2]).sin();
                let beta = q[2] - std::f64::consts::FRAC_PI_2;
                if r > 1e-6 && beta < -1e-6 && beta > -std::f64::consts::PI + 1e-6 {
                    // The usual workspace: the solution is the one we started from.
                    assert_relative_eq!(ik.q_rad[..], q[..], epsilon = 1e-9);
                }
            }
        }
    }
    // Beyond reach: pulled onto the shell, finite, flagged.
    let far = wrist_ik_device(&nalgebra::Point3::new(0.0, 0.0, 1.0));
    assert!(far.clamped && far.q_rad.iter().all(|v| v.is_finite()));
}

#[test]
fn constant_rendered_force_deflects_the_stylus_by_force_over_hand_stiffness() {
    let hand = HandParams::default();
    let mut dev = SimDevice::new(Script::named("hold").unwrap(), SimConfig::default()).unwrap();
    let start = 5 * MS;
    let s0 = dev.read(start).unwrap();
    let p0 = dev.stylus_position_m();
    let force = Vector3::new(0.6, -0.9, 0.3);
    dev.write_force(&ForceCommand { force_n: force }, start)
        .unwrap();
    let mut now = start;
    for _ in 0..4000 {
        now += MS;
        dev.read(now).unwrap();
    }
    let deflection = dev.stylus_position_m() - p0;
    let expected = force / hand.stiffness_n_per_m;
    assert_relative_eq!(deflection, expected, epsilon = 1e-7);
    assert_relative_eq!(expected.norm(), 1.1225 / 300.0, epsilon = 1e-4);
    // What the device reports (raw angles) decodes to the deflected position.
    let s = dev.read(now).unwrap();
    let q = raw_to_dh(&s.raw_angles(), &OmniCalibration::default());
    let p = omni_chain().fk(&q).translation.vector;
    assert_relative_eq!(p, dev.stylus_position_m().coords, epsilon = 1e-9);
    assert_ne!(s.joints_rad, s0.joints_rad);
    // Removing the force lets the hand return.
    dev.write_force(&ForceCommand::ZERO, now).unwrap();
    for _ in 0..4000 {
        now += MS;
        dev.read(now).unwrap();
    }
    assert!((dev.stylus_position_m() - p0).norm() < 1e-7);
}

#[test]
fn forces_beyond_the_device_peak_are_clamped_like_the_driver_does() {
    let mut dev = SimDevice::named("hold").unwrap();
    dev.read(0).unwrap();
    dev.write_force(
        &ForceCommand {
            force_n: Vector3::new(10.0, 0.0, 0.0),
        },
        0,
    )
    .unwrap();
    assert_relative_eq!(dev.applied_force_n().norm(), 3.3);
    let err = dev
        .write_force(
            &ForceCommand {
                force_n: Vector3::new(f64::INFINITY, 0.0, 0.0),
            },
            0,
        )
        .unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
}

#[test]
fn the_stylus_follows_every_script_and_the_buttons_follow_theirs() {
    for name in SCRIPT_NAMES {
        let mut dev = SimDevice::named(name).unwrap();
        let mut now = 0;
        let mut worst = 0.0f64;
        while !dev.finished() {
            dev.read(now).unwrap();
            worst = worst.max((dev.stylus_position_m() - dev.target().position_m).norm());
            assert!(
                !dev.at_mechanical_stop(),
                "{name} hits a stop at {}",
                dev.script_time_s()
            );
            now += MS;
        }
        // Slow motions: the unloaded hand stays within a few millimetres of the script.
        assert!(worst < 0.005, "{name}: {worst}");
        assert!(dev.buttons().button1, "{name}: operator present at the end");
    }
    let mut dev = SimDevice::named("hold").unwrap();
    dev.set_buttons(ButtonScript::present_from(0.2).with_clutch(0.5, 0.7));
    assert!(!dev.read(0).unwrap().buttons.button1);
    assert!(dev.read(300 * MS).unwrap().buttons.button1);
    assert!(dev.read(600 * MS).unwrap().buttons.button2);
    assert!(!dev.read(800 * MS).unwrap().buttons.button2);
}

#[test]
fn tremor_is_seeded_and_deterministic() {
    let run = |seed: u64| {
        let cfg = SimConfig {
            tremor_force_n: 0.2,
            seed,
            ..SimConfig::default()
        };
        let mut dev = SimDevice::new(Script::named("circle").unwrap(), cfg).unwrap();
        (0..3000u64)
            .map(|k| dev.read(k * MS).unwrap().joints_rad)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn bad_sim_parameters_are_refused_with_the_field_named() {
    let cfg = SimConfig {
        hand: HandParams {
            stiffness_n_per_m: -1.0,
            ..HandParams::default()
        },
        ..SimConfig::default()
    };
    let err = SimDevice::new(Script::named("hold").unwrap(), cfg).unwrap_err();
    assert!(err.to_string().contains("stiffness"), "{err}");
    let mut script = Script::named("hold").unwrap();
    script.motion = Motion::PushDown {
        depth_m: 0.0,
        move_s: 1.0,
        hold_s: 0.0,
    };
    let err = SimDevice::new(script, SimConfig::default()).unwrap_err();
    assert!(err.to_string().contains("depth_m"), "{err}");
}

#[test]
fn the_controller_recovers_the_simulated_stylus_from_raw_angles() {
    let mut dev = SimDevice::named("figure-eight").unwrap();
    let ctl = Controller::new(ControlConfig::default(), dev.info().max_force_n).unwrap();
    for k in 0..12_000u64 {
        let s = dev.read(k * MS).unwrap();
        if k % 500 == 0 {
            let m = ctl.map_sample(&s);
            assert_relative_eq!(
                m.stylus_device.translation.vector,
                dev.stylus_position_m().coords,
                epsilon = 1e-9
            );
            assert_relative_eq!(m.q_dh_rad[..], dev.dh_angles_rad()[..], epsilon = 1e-9);
        }
    }
    // And a closed loop (no slave) runs deterministically.
    let run = || {
        let mut dev = SimDevice::named("experiment-a").unwrap();
        let mut ctl = Controller::new(ControlConfig::default(), dev.info().max_force_n).unwrap();
        let mut poses = Vec::new();
        for k in 0..3000u64 {
            let now = k * MS;
            let s = dev.read(now).unwrap();
            let out = ctl.step(&ControlInput {
                sample: s,
                state: None,
                peer_ready: true,
                peer_session: 0,
                now_ns: now,
            });
            dev.write_force(&out.force, now).unwrap();
            poses.push(out.command.map(|c| c.pose));
        }
        poses
    };
    assert_eq!(run(), run());
}
