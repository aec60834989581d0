//! Helpers shared by the master's integration tests.
#![allow(dead_code, unreachable_pub)]

pub mod peer;

use teleop_kinematics::omni::{dh_to_raw, OmniCalibration};
use teleop_master::device::{DeviceButtons, DeviceSample};
use teleop_protocol::common::SlaveMode;
use teleop_protocol::slave_to_master::State;

pub const MS: u64 = 1_000_000;

/// A calibrated sample at DH angles `q` with buttons.
pub fn sample(q: [f64; 6], button1: bool, button2: bool) -> DeviceSample {
    let raw = dh_to_raw(&q, &OmniCalibration::default());
    DeviceSample {
        joints_rad: raw.joints_rad,
        gimbal_rad: raw.gimbal_rad,
        buttons: DeviceButtons { button1, button2 },
        calibrated: true,
    }
}

pub const HOME_Q: [f64; 6] = [0.1, 0.7, 0.1, 0.2, -0.1, 0.3];

/// An engaged slave state answering `echo_seq` sent at `echo_sent_ns`, with error `e`.
pub fn state(echo_seq: u64, echo_sent_ns: u64, error_m: [f64; 3]) -> State {
    let mut s = State {
        seq: echo_seq,
        echo_seq,
        echo_sent_ns,
        mode: SlaveMode::Engaged,
        ..State::default()
    };
    s.set_position_error_m(error_m);
    s
}
