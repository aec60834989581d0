//! The recorded forms of the protocol's messages and of the master's force output. Flat,
//! named, unit-suffixed fields, so that Foxglove plots them as they are. Each struct is declared
//! once, in [`recorded!`](crate::schema), which derives its JSON Schema from the fields (type
//! from the Rust type, description from the doc comment).

use crate::schema::{recorded, FieldSchema, FieldType};
use serde::{Deserialize, Serialize};
use teleop_protocol::{ClearanceCode, Command, ControlMode, SlaveMode, State};

/// Topic of commands (master → slave).
pub const TOPIC_COMMAND: &str = "/teleop/command";
/// Topic of states (slave → master).
pub const TOPIC_STATE: &str = "/teleop/state";
/// Topic of rendered forces (master).
pub const TOPIC_FORCE: &str = "/teleop/force";

recorded! {
    /// A command as recorded.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct CommandRecord as "teleop.Command" {
        /// Sequence number.
        pub seq: u64,
        /// Master send time, ns (master clock).
        pub sent_ns: u64,
        /// `true` in task space (CLIK), `false` in joint space.
        pub task_space: bool,
        /// Desired position, slave base frame, m.
        pub position_m: [f64; 3],
        /// Desired orientation, `[w, x, y, z]`.
        pub orientation_wxyz: [f64; 4],
        /// Omni DH angles, rad.
        pub omni_angles_rad: [f64; 6],
        /// Operator-present button.
        pub operator_present: bool,
        /// Clutch button.
        pub clutch: bool,
        /// Engage epoch.
        pub engage_epoch: u32,
        /// The master port's energy into the channel since its session began, J (protocol
        /// version 3; 0 in older recordings).
        #[serde(default)]
        pub energy_input_j: f64,
        /// The master port's energy out of the channel, J (0 in older recordings).
        #[serde(default)]
        pub energy_output_j: f64,
        /// Energy the master has granted the slave's port, J (protocol version 4; 0 in older
        /// recordings).
        #[serde(default)]
        pub energy_granted_j: f64,
        /// Stiffness the slave's port may render against, N/m (0 in older recordings).
        #[serde(default)]
        pub coupling_n_per_m: f64,
    }
}

impl From<&Command> for CommandRecord {
    fn from(c: &Command) -> Self {
        Self {
            seq: c.seq,
            sent_ns: c.sent_ns,
            task_space: c.mode == ControlMode::TaskSpace,
            position_m: c.pose.position_m,
            orientation_wxyz: c.pose.orientation_wxyz,
            omni_angles_rad: c.omni_angles_rad,
            operator_present: c.buttons.operator_present,
            clutch: c.buttons.clutch,
            engage_epoch: c.engage_epoch,
            energy_input_j: c.energy.input_j(),
            energy_output_j: c.energy.output_j(),
            energy_granted_j: c.energy.granted_j(),
            coupling_n_per_m: f64::from(c.coupling_n_per_m),
        }
    }
}

recorded! {
    /// A state as recorded, declared once for both sides: the programs write a
    /// [`StateRecord`] (the mode a static name, so the value is `Copy`), readers read back a
    /// [`StateRecordOwned`] (the mode a `String`). Fields an older recording lacks read as
    /// zero (the orientation as the identity).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct StateRecordOf<M> as "teleop.State" {
        /// Slave sequence number.
        pub seq: u64,
        /// Sequence of the command it answers.
        pub echo_seq: u64,
        /// That command's master send time, ns (master clock).
        pub echo_sent_ns: u64,
        /// Slave receive time of that command, ns (slave clock).
        #[serde(default)]
        pub slave_recv_ns: u64,
        /// Slave send time, ns (slave clock).
        #[serde(default)]
        pub slave_sent_ns: u64,
        /// Joint positions s0..w2, rad.
        #[serde(default)]
        pub q_rad: [f64; 7],
        /// Joint velocities, rad/s.
        #[serde(default)]
        pub qd_rad_s: [f64; 7],
        /// End-effector position, slave base frame, m.
        pub ee_position_m: [f64; 3],
        /// End-effector orientation `[w, x, y, z]`.
        #[serde(default = "identity_wxyz")]
        pub ee_orientation_wxyz: [f64; 4],
        /// Actual minus target position, slave base frame, m.
        pub position_error_m: [f64; 3],
        /// Norm of the tracking error, m.
        pub tracking_error_m: f64,
        /// `disabled`, `holding`, `engaged` or `fault`.
        pub mode: M,
        /// The slave port's energy into the channel since its session began, J (protocol
        /// version 3).
        #[serde(default)]
        pub energy_input_j: f64,
        /// The slave port's energy out of the channel, J.
        #[serde(default)]
        pub energy_output_j: f64,
        /// Energy the slave has granted the master's port, J (protocol version 4).
        #[serde(default)]
        pub energy_granted_j: f64,
        /// What the clearance guard between the arms did: `off`, `free`, `slowed`, `held`,
        /// `sibling_stale` or `sibling_unknown` (protocol version 6; empty in older
        /// recordings).
        #[serde(default)]
        pub clearance: M,
        /// The gap to the nearer of the other arm and the body, m (0: unknown).
        #[serde(default)]
        pub clearance_gap_m: f64,
        /// How far into the guard's slow-down band the arm is, 0 to 1.
        #[serde(default)]
        pub clearance_closeness: f64,
        /// The direction that opens the gap, slave base frame (zero: unknown).
        #[serde(default)]
        pub clearance_away: [f64; 3],
    }
}

/// A state as the programs record it.
pub type StateRecord = StateRecordOf<&'static str>;

/// A state as read back from a recording (the mode as a string).
pub type StateRecordOwned = StateRecordOf<String>;

fn identity_wxyz() -> [f64; 4] {
    [1.0, 0.0, 0.0, 0.0]
}

fn clearance_name(c: ClearanceCode) -> &'static str {
    match c {
        ClearanceCode::Off => "off",
        ClearanceCode::Free => "free",
        ClearanceCode::Slowed => "slowed",
        ClearanceCode::Held => "held",
        ClearanceCode::SiblingStale => "sibling_stale",
        ClearanceCode::SiblingUnknown => "sibling_unknown",
    }
}

fn mode_name(m: SlaveMode) -> &'static str {
    match m {
        SlaveMode::Disabled => "disabled",
        SlaveMode::Holding => "holding",
        SlaveMode::Engaged => "engaged",
        SlaveMode::Fault => "fault",
    }
}

impl From<&State> for StateRecord {
    fn from(s: &State) -> Self {
        Self {
            seq: s.seq,
            echo_seq: s.echo_seq,
            echo_sent_ns: s.echo_sent_ns,
            slave_recv_ns: s.slave_recv_ns,
            slave_sent_ns: s.slave_sent_ns,
            q_rad: s.q_rad.map(f64::from),
            qd_rad_s: s.qd_rad_s.map(f64::from),
            ee_position_m: s.ee_pose.position_m,
            ee_orientation_wxyz: s.ee_pose.orientation_wxyz,
            position_error_m: s.position_error_m.map(f64::from),
            tracking_error_m: f64::from(s.tracking_error_m),
            mode: mode_name(s.mode),
            energy_input_j: s.energy.input_j(),
            energy_output_j: s.energy.output_j(),
            energy_granted_j: s.energy.granted_j(),
            clearance: clearance_name(s.clearance.code),
            clearance_gap_m: f64::from(s.clearance.gap_m),
            clearance_closeness: f64::from(s.clearance.closeness),
            clearance_away: s.clearance.away_f64(),
        }
    }
}

impl<M> StateRecordOf<M> {
    /// Where the slave was asked to be: actual minus error, m.
    pub fn target_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.ee_position_m[i] - self.position_error_m[i])
    }
}

recorded! {
    /// A force the master rendered. Fields missing from an older recording read as zero.
    #[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
    #[serde(default)]
    pub struct ForceRecord as "teleop.Force" {
        /// Force written to the device, device axes, N.
        pub force_n: [f64; 3],
        /// Its norm, N.
        pub norm_n: f64,
        /// Ramp/fade gain, 0..1.
        pub gain: f64,
        /// Damping in use, N·s/m.
        pub damping_n_s_per_m: f64,
        /// Round-trip estimate, s.
        pub rtt_s: f64,
        /// Age of the slave state rendered from, s (−1 before any state arrived).
        pub state_age_s: f64,
        /// Energy the device port absorbed since the engagement began (passivity observer), J.
        pub observed_energy_j: f64,
        /// Damping the passivity controller injected, N·s/m.
        pub injected_damping_n_s_per_m: f64,
        /// Whether the passivity controller injected damping this tick.
        pub passivity_active: bool,
    }
}

/// Topic of the master's device samples (every servo tick).
pub const TOPIC_DEVICE: &str = "/teleop/device";
/// Topic of the master's engagement, recorded when it changes.
pub const TOPIC_ENGAGEMENT: &str = "/teleop/master/engagement";
/// Topic of the master's link statistics (periodic).
pub const TOPIC_LINK: &str = "/teleop/link";
/// Topic of the commands the slave's controller applied.
pub const TOPIC_COMMAND_APPLIED: &str = "/teleop/slave/applied";
/// Topic of the slave's control ticks (period, targets).
pub const TOPIC_SLAVE_TICK: &str = "/teleop/slave/tick";
/// Topic of the slave's counters (periodic).
pub const TOPIC_SLAVE_STATS: &str = "/teleop/slave/stats";

recorded! {
    /// One servo frame of the master's haptic device, in the vendor's terms (the columns of the
    /// replay device's raw-angle CSV).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct DeviceRecord as "teleop.Device" {
        /// Actuator angles as the device reports them, rad.
        pub joints_rad: [f64; 3],
        /// Gimbal angles, rad.
        pub gimbal_rad: [f64; 3],
        /// Button 1 (operator present).
        pub button1: bool,
        /// Button 2 (clutch).
        pub button2: bool,
        /// Encoders calibrated.
        pub calibrated: bool,
    }
}

/// The master's engagement cycle, as recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EngagementName {
    /// Not driving the slave.
    Disengaged,
    /// Driving the slave and rendering force.
    Engaged,
    /// Clutch held: the slave holds, the force fades.
    Clutched,
}

impl FieldSchema for EngagementName {
    const FIELD_TYPE: FieldType = FieldType::String;
}

recorded! {
    /// The master's engagement, recorded at every change (of engagement, epoch or link).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct EngagementRecord as "teleop.Engagement" {
        /// Engagement after the tick: `disengaged`, `engaged` or `clutched`.
        pub engagement: EngagementName,
        /// Engage epoch.
        pub engage_epoch: u32,
        /// Handshake done and the slave's liveliness token present.
        pub peer_ready: bool,
    }
}

recorded! {
    /// The master's link statistics, sampled periodically (counters since the start).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct LinkRecord as "teleop.Link" {
        /// Handshake done and the slave alive.
        pub ready: bool,
        /// Accepted handshakes.
        pub handshakes: u64,
        /// Commands published.
        pub commands_sent: u64,
        /// States decoded.
        pub states_received: u64,
        /// States missing by sequence number.
        pub states_lost: u64,
        /// States older than one already seen.
        pub states_reordered: u64,
        /// Round trip p50 (command echoed by a state), ms.
        pub rtt_p50_ms: f64,
        /// Round trip p99, ms.
        pub rtt_p99_ms: f64,
        /// Round trip minus the slave's hold time, p50, ms.
        pub network_rtt_p50_ms: f64,
        /// Same, p99, ms.
        pub network_rtt_p99_ms: f64,
    }
}

recorded! {
    /// One tick of the slave's control loop.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct SlaveTickRecord as "teleop.SlaveTick" {
        /// Time since the previous tick, ns.
        pub period_ns: u64,
        /// A new command was taken from the mailbox this tick.
        pub new_command: bool,
        /// Sequence of the last command applied (0 before the first).
        pub echo_seq: u64,
        /// Joint targets were sent to the arm this tick.
        pub has_target: bool,
        /// Those targets, rad (the last ones when none were sent).
        pub target_rad: [f64; 7],
    }
}

recorded! {
    /// The slave's counters, sampled periodically (since the start).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct SlaveStatsRecord as "teleop.SlaveStats" {
        /// Control ticks run.
        pub ticks: u64,
        /// Tick period p50 since the start, µs.
        pub period_p50_us: f64,
        /// Tick period p99 since the start, µs.
        pub period_p99_us: f64,
        /// Longest tick period, µs.
        pub period_max_us: f64,
        /// Commands decoded and passed to the controller.
        pub commands_accepted: u64,
        /// Commands decoded but dropped before the controller (older sequence in this session).
        pub commands_filtered: u64,
        /// Payloads that did not decode.
        pub decode_errors: u64,
        /// The master's liveliness token is present.
        pub master_alive: bool,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::Recordable;

    /// The schema names exactly the fields the value serialises to, with the JSON type each
    /// serialises to and a description, so Foxglove shows them all as what they are.
    fn schema_matches<T: Recordable>(value: T) {
        let json = serde_json::to_value(value).unwrap();
        let mut fields: Vec<&String> = json.as_object().unwrap().keys().collect();
        fields.sort();
        let schema = T::json_schema();
        let mut props: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        props.sort();
        assert_eq!(fields, props, "{}", T::SCHEMA_NAME);
        for (name, value) in json.as_object().unwrap() {
            let field = &schema["properties"][name];
            let typed = match field["type"].as_str().unwrap() {
                "integer" => value.is_u64(),
                "number" => value.is_number(),
                "boolean" => value.is_boolean(),
                "string" => value.is_string(),
                "array" => {
                    value.as_array().map(Vec::len) == field["maxItems"].as_u64().map(|n| n as usize)
                }
                other => panic!("{}: {name}: type {other}", T::SCHEMA_NAME),
            };
            assert!(
                typed,
                "{}: {name} is {value}, schema {field}",
                T::SCHEMA_NAME
            );
            assert!(
                !field["description"].as_str().unwrap().is_empty(),
                "{}: {name} undescribed",
                T::SCHEMA_NAME
            );
        }
    }

    #[test]
    fn every_schema_lists_its_fields() {
        schema_matches(CommandRecord::from(&Command::default()));
        schema_matches(StateRecord::from(&State::default()));
        schema_matches(ForceRecord::default());
        schema_matches(DeviceRecord {
            joints_rad: [0.0; 3],
            gimbal_rad: [0.0; 3],
            button1: true,
            button2: false,
            calibrated: true,
        });
        schema_matches(EngagementRecord {
            engagement: EngagementName::Clutched,
            engage_epoch: 2,
            peer_ready: true,
        });
        schema_matches(LinkRecord {
            ready: true,
            handshakes: 1,
            commands_sent: 2,
            states_received: 3,
            states_lost: 0,
            states_reordered: 0,
            rtt_p50_ms: 0.3,
            rtt_p99_ms: 1.0,
            network_rtt_p50_ms: 0.2,
            network_rtt_p99_ms: 0.9,
        });
        schema_matches(SlaveTickRecord {
            period_ns: 2_000_000,
            new_command: true,
            echo_seq: 4,
            has_target: true,
            target_rad: [0.0; 7],
        });
        schema_matches(SlaveStatsRecord {
            ticks: 1,
            period_p50_us: 2000.0,
            period_p99_us: 2100.0,
            period_max_us: 2500.0,
            commands_accepted: 1,
            commands_filtered: 0,
            decode_errors: 0,
            master_alive: true,
        });
    }

    #[test]
    fn the_energy_sums_are_recorded_and_older_recordings_read_them_as_zero() {
        let c = Command {
            energy: teleop_protocol::EnergyReport {
                input_j: 0.5,
                output_j: 0.25,
                granted_j: 0.0,
            },
            coupling_n_per_m: 120.0,
            ..Command::default()
        };
        let r = CommandRecord::from(&c);
        assert_eq!(
            (r.energy_input_j, r.energy_output_j, r.coupling_n_per_m),
            (0.5, 0.25, 120.0)
        );
        let s = State {
            energy: teleop_protocol::EnergyReport {
                input_j: 0.125,
                output_j: 2.0,
                granted_j: 0.0,
            },
            ..State::default()
        };
        let json = serde_json::to_value(StateRecord::from(&s)).unwrap();
        let back: StateRecordOwned = serde_json::from_value(json.clone()).unwrap();
        assert_eq!((back.energy_input_j, back.energy_output_j), (0.125, 2.0));
        let mut old = json;
        let o = old.as_object_mut().unwrap();
        o.remove("energy_input_j");
        o.remove("energy_output_j");
        let back: StateRecordOwned = serde_json::from_value(old).unwrap();
        assert_eq!(back.energy_input_j, 0.0);
        let mut old = serde_json::to_value(r).unwrap();
        let o = old.as_object_mut().unwrap();
        for k in ["energy_input_j", "energy_output_j", "coupling_n_per_m"] {
            o.remove(k);
        }
        let back: CommandRecord = serde_json::from_value(old).unwrap();
        assert_eq!(back.coupling_n_per_m, 0.0);
    }

    #[test]
    fn engagement_reads_back_from_its_name() {
        let r: EngagementRecord =
            serde_json::from_str(r#"{"engagement":"engaged","engage_epoch":3,"peer_ready":false}"#)
                .unwrap();
        assert_eq!(r.engagement, EngagementName::Engaged);
    }
}
