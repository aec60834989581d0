//! The realistic control messages both benches measure (a full Command and State).
use core::f64::consts::FRAC_1_SQRT_2;
use teleop_protocol::{
    Buttons, Command, CommandCounters, ControlMode, EnergyReport, FaultCode, Pose, SessionId,
    SessionTag, SlaveMode, State,
};

pub(crate) fn command() -> Command {
    Command {
        session: SessionId([0xa5; 16]),
        seq: 1_234_567,
        sent_ns: 98_765_432_100,
        mode: ControlMode::TaskSpace,
        pose: Pose {
            position_m: [0.61, 0.23, 0.12],
            orientation_wxyz: [FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2, 0.0],
        },
        omni_angles_rad: [0.1, 0.5, -0.3, 0.2, -0.1, 0.05],
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 4,
        energy: EnergyReport {
            input_j: 0.0123,
            output_j: 0.0045,
            granted_j: 0.0,
        },
        coupling_n_per_m: 12.5,
    }
}

pub(crate) fn state() -> State {
    State {
        session_tag: SessionTag(0x1234_5678_9abc),
        seq: 1_234_000,
        echo_seq: 1_234_567,
        echo_sent_ns: 98_765_432_100,
        slave_recv_ns: 55_000_000_000,
        slave_sent_ns: 55_000_100_000,
        q_rad: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0],
        qd_rad_s: [0.01, -0.02, 0.0, 0.03, 0.0, 0.1, 0.0],
        ee_pose: Pose {
            position_m: [0.6, 0.25, 0.1],
            orientation_wxyz: [0.0, 1.0, 0.0, 0.0],
        },
        position_error_m: [0.001, -0.002, 0.0005],
        tracking_error_m: 0.002_29,
        mode: SlaveMode::Engaged,
        fault: FaultCode::None,
        counters: CommandCounters {
            stale: 3,
            reordered: 1,
            invalid: 0,
            foreign: 0,
            unauthenticated: 0,
        },
        energy: EnergyReport {
            input_j: 0.0067,
            output_j: 0.0012,
            granted_j: 0.0,
        },
        clearance: teleop_protocol::ClearanceReport::OFF,
    }
}
