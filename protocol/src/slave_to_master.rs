//! Messages from the slave (robot side) to the master (operator side).
//!
//! Wire layouts (after the header, see [`crate::codec`]) are listed on each type, in field
//! order; `PROTOCOL.md` has the byte-level details.

use crate::clearance::{read_clearance, write_clearance, ClearanceReport, CLEARANCE_MAX_LEN};
use crate::codec::{
    check_f64, check_position, check_symmetric, DecodeError, EncodeError, MessageKind, Reader,
    ValueError, WireMessage, Writer, HEADER_MAX_LEN, MAX_ANGLE_RAD, MAX_JOINTS, MAX_NAME_LEN,
    MAX_POSITION_M, MAX_VELOCITY_RAD_S,
};
use crate::common::{
    CommandCounters, FaultCode, JointInfo, Pose, Role, SessionId, SessionTag, SlaveMode, Verdict,
};
use crate::energy::{read_energy, write_energy, EnergyFields, EnergyReport};

const ENERGY_FIELDS: EnergyFields = EnergyFields {
    input: "State.energy.input_j",
    output: "State.energy.output_j",
    granted: "State.energy.granted_j",
};
use crate::codec::shared::{read_pose, read_role, write_pose, write_role};
use crate::codec::TAG_LEN;
use crate::common::{PublicKey, KEY_LEN};
use serde::{Deserialize, Serialize};

/// The slave's state, sent at the slave's control rate.
///
/// Wire body: `session_tag` varint, `seq`, `echo_seq`, `echo_sent_ns`, `slave_recv_ns`,
/// `slave_sent_ns` (varints), `q_rad` 7×f32, `qd_rad_s` 7×f32, `ee_pose.position_m` 3×f64,
/// `ee_pose.orientation_wxyz` 4×f64, `position_error_m` 3×f32, `tracking_error_m` f32,
/// `mode` tag, `fault` tag, `counters.stale`, `counters.reordered`, `counters.invalid`,
/// `counters.foreign`, `counters.unauthenticated` (varints), `energy.input_j`,
/// `energy.output_j`, `energy.granted_j` f32, `clearance.code` tag, `clearance.gap_m`,
/// `clearance.closeness` f32, `clearance.away` 3×f32, then the 16-byte tag. At most 266
/// bytes with this build's 2-byte header; joint, energy and clearance values are `f32` to
/// keep it small.
///
/// Timing rules: `echo_seq`/`echo_sent_ns` copy `seq`/`sent_ns` of the last command the slave
/// applied (0/0 before the first); `slave_recv_ns` is the slave's monotonic clock when that
/// command arrived, `slave_sent_ns` when this state was encoded. With the master's receive
/// time these are the four timestamps of an NTP exchange (see [`crate::stats`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// The public tag of the session whose commands the slave follows (see [`SessionTag`]);
    /// [`SessionTag::NONE`] while no master holds it. Echoes are of that session only.
    pub session_tag: SessionTag,
    /// Sequence number, one more than the previous state.
    pub seq: u64,
    /// `seq` of the last command applied.
    pub echo_seq: u64,
    /// `sent_ns` of the last command applied (master clock).
    pub echo_sent_ns: u64,
    /// Slave clock when that command was received, nanoseconds.
    pub slave_recv_ns: u64,
    /// Slave clock when this state was sent, nanoseconds.
    pub slave_sent_ns: u64,
    /// Measured joint positions, radians.
    pub q_rad: [f32; 7],
    /// Measured joint velocities, radians per second.
    pub qd_rad_s: [f32; 7],
    /// End-effector pose in the slave base frame.
    pub ee_pose: Pose,
    /// `x_slave − x_target` in the slave base frame, in the frame of the commands (the
    /// engage offset removed), metres. The master renders force from it.
    pub position_error_m: [f32; 3],
    /// The norm of `position_error_m`, metres.
    pub tracking_error_m: f32,
    /// The slave's mode.
    pub mode: SlaveMode,
    /// Why the slave is in `Fault` (or [`FaultCode::None`]).
    pub fault: FaultCode,
    /// What the slave counted about received commands.
    pub counters: CommandCounters,
    /// The energy the slave's port exchanged with the channel in this engagement (see
    /// [`crate::energy`]): the master's passivity controller gives out at most `input_j`.
    pub energy: EnergyReport,
    /// What the slave's clearance guard did at this tick (see [`crate::clearance`]):
    /// [`ClearanceReport::OFF`] on an arm without one.
    pub clearance: ClearanceReport,
}

impl Default for State {
    fn default() -> Self {
        State {
            session_tag: SessionTag::NONE,
            seq: 0,
            echo_seq: 0,
            echo_sent_ns: 0,
            slave_recv_ns: 0,
            slave_sent_ns: 0,
            q_rad: [0.0; 7],
            qd_rad_s: [0.0; 7],
            ee_pose: Pose::IDENTITY,
            position_error_m: [0.0; 3],
            tracking_error_m: 0.0,
            mode: SlaveMode::Disabled,
            fault: FaultCode::None,
            counters: CommandCounters::default(),
            energy: EnergyReport::ZERO,
            clearance: ClearanceReport::OFF,
        }
    }
}

impl State {
    /// `q_rad` widened to `f64`.
    pub fn q_rad_f64(&self) -> [f64; 7] {
        self.q_rad.map(f64::from)
    }

    /// `qd_rad_s` widened to `f64`.
    pub fn qd_rad_s_f64(&self) -> [f64; 7] {
        self.qd_rad_s.map(f64::from)
    }

    /// `position_error_m` widened to `f64`.
    pub fn position_error_m_f64(&self) -> [f64; 3] {
        self.position_error_m.map(f64::from)
    }

    /// Sets `position_error_m` and `tracking_error_m` (its norm) from an `f64` error.
    pub fn set_position_error_m(&mut self, error_m: [f64; 3]) {
        self.position_error_m = error_m.map(|x| x as f32);
        self.tracking_error_m =
            (error_m[0] * error_m[0] + error_m[1] * error_m[1] + error_m[2] * error_m[2]).sqrt()
                as f32;
    }
}

fn slave_mode(tag: u32) -> Result<SlaveMode, DecodeError> {
    Ok(match tag {
        0 => SlaveMode::Disabled,
        1 => SlaveMode::Holding,
        2 => SlaveMode::Engaged,
        3 => SlaveMode::Fault,
        tag => {
            return Err(DecodeError::UnknownTag {
                field: "State.mode",
                tag,
            })
        }
    })
}

fn fault_code(tag: u32) -> Result<FaultCode, DecodeError> {
    usize::try_from(tag)
        .ok()
        .and_then(|i| FaultCode::ALL.get(i).copied())
        .ok_or(DecodeError::UnknownTag {
            field: "State.fault",
            tag,
        })
}

fn check_state_values(
    q_rad: &[f32; 7],
    qd_rad_s: &[f32; 7],
    position_error_m: &[f32; 3],
    tracking_error_m: f32,
) -> Result<(), ValueError> {
    check_symmetric("State.q_rad", q_rad, MAX_ANGLE_RAD)?;
    check_symmetric("State.qd_rad_s", qd_rad_s, MAX_VELOCITY_RAD_S)?;
    check_position("State.position_error_m", position_error_m)?;
    check_f64(
        "State.tracking_error_m",
        None,
        f64::from(tracking_error_m),
        0.0,
        MAX_POSITION_M * 2.0,
    )?;
    Ok(())
}

impl WireMessage for State {
    const KIND: MessageKind = MessageKind::State;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN
        + 10
        + 5 * 10
        + 14 * 4
        + 7 * 8
        + 4 * 4
        + 2
        + 5 * 5
        + 3 * 4
        + CLEARANCE_MAX_LEN
        + TAG_LEN;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        check_state_values(
            &self.q_rad,
            &self.qd_rad_s,
            &self.position_error_m,
            self.tracking_error_m,
        )?;
        w.varint("State.session_tag", self.session_tag.0)?;
        w.varint("State.seq", self.seq)?;
        w.varint("State.echo_seq", self.echo_seq)?;
        w.varint("State.echo_sent_ns", self.echo_sent_ns)?;
        w.varint("State.slave_recv_ns", self.slave_recv_ns)?;
        w.varint("State.slave_sent_ns", self.slave_sent_ns)?;
        w.f32s("State.q_rad", &self.q_rad)?;
        w.f32s("State.qd_rad_s", &self.qd_rad_s)?;
        write_pose(
            w,
            &self.ee_pose,
            "State.ee_pose.position_m",
            "State.ee_pose.orientation_wxyz",
        )?;
        w.f32s("State.position_error_m", &self.position_error_m)?;
        w.f32("State.tracking_error_m", self.tracking_error_m)?;
        w.varint("State.mode", self.mode as u64)?;
        w.varint("State.fault", self.fault as u64)?;
        w.varint("State.counters.stale", u64::from(self.counters.stale))?;
        w.varint(
            "State.counters.reordered",
            u64::from(self.counters.reordered),
        )?;
        w.varint("State.counters.invalid", u64::from(self.counters.invalid))?;
        w.varint("State.counters.foreign", u64::from(self.counters.foreign))?;
        w.varint(
            "State.counters.unauthenticated",
            u64::from(self.counters.unauthenticated),
        )?;
        write_energy(w, &self.energy, &ENERGY_FIELDS)?;
        write_clearance(w, &self.clearance)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let session_tag = SessionTag(r.varint("State.session_tag")?);
        let seq = r.varint("State.seq")?;
        let echo_seq = r.varint("State.echo_seq")?;
        let echo_sent_ns = r.varint("State.echo_sent_ns")?;
        let slave_recv_ns = r.varint("State.slave_recv_ns")?;
        let slave_sent_ns = r.varint("State.slave_sent_ns")?;
        let q_rad = r.f32s::<7>("State.q_rad")?;
        let qd_rad_s = r.f32s::<7>("State.qd_rad_s")?;
        let ee_pose = read_pose(
            r,
            "State.ee_pose.position_m",
            "State.ee_pose.orientation_wxyz",
        )?;
        let position_error_m = r.f32s::<3>("State.position_error_m")?;
        let tracking_error_m = r.f32("State.tracking_error_m", None)?;
        check_state_values(&q_rad, &qd_rad_s, &position_error_m, tracking_error_m)?;
        let mode = slave_mode(r.tag("State.mode")?)?;
        let fault = fault_code(r.tag("State.fault")?)?;
        let counters = CommandCounters {
            stale: r.u32("State.counters.stale")?,
            reordered: r.u32("State.counters.reordered")?,
            invalid: r.u32("State.counters.invalid")?,
            foreign: r.u32("State.counters.foreign")?,
            unauthenticated: r.u32("State.counters.unauthenticated")?,
        };
        let energy = read_energy(r, &ENERGY_FIELDS)?;
        let clearance = read_clearance(r)?;
        Ok(State {
            session_tag,
            seq,
            echo_seq,
            echo_sent_ns,
            slave_recv_ns,
            slave_sent_ns,
            q_rad,
            qd_rad_s,
            ee_pose,
            position_error_m,
            tracking_error_m,
            mode,
            fault,
            counters,
            energy,
            clearance,
        })
    }
}

/// The slave's answer to a [`crate::Hello`]: who it is, whether the master may proceed, and
/// the arm's joints with their limits.
///
/// Wire body: `role` tag, `robot`, `arm`, `software_version` strings, `verdict` tag,
/// `joints` as a varint count then for each joint `name` string, `lower_rad`, `upper_rad`,
/// `max_velocity_rad_s` f64; then `session` 16 bytes, `session_tag` varint (both zero
/// unless `Accepted`), `holder_software`, `holder_zid` strings (empty unless `Busy`),
/// `holder_key`, `ephemeral_key`, `identity_key` 32 bytes each, then the 16-byte tag (all
/// zero unless `Accepted`: only an accepted hello has keys). A slave of another version
/// still answers with a `Welcome` in its own version, so the master's decode names both
/// versions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Welcome {
    /// The sender's role (a slave says [`Role::Slave`]).
    pub role: Role,
    /// The robot the slave drives.
    pub robot: String,
    /// The arm the slave drives.
    pub arm: String,
    /// The slave's software version (informative).
    pub software_version: String,
    /// Whether the hello was accepted, and why not.
    pub verdict: Verdict,
    /// The arm's joints, base to tip.
    pub joints: Vec<JointInfo>,
    /// The session granted ([`SessionId::NONE`] unless `Accepted`): the master's capability.
    pub session: SessionId,
    /// The session's public tag, which its states carry ([`SessionTag::NONE`] unless
    /// `Accepted`).
    pub session_tag: SessionTag,
    /// When `Busy`: the program of the master holding the session (its hello's
    /// `software_name`); empty otherwise.
    pub holder_software: String,
    /// When `Busy`: that master's zenoh id; empty otherwise.
    pub holder_zid: String,
    /// When `Busy`: the holding operator's identity key ([`PublicKey::NONE`] if it has
    /// none, and otherwise).
    pub holder_key: PublicKey,
    /// When `Accepted`: the slave's ephemeral X25519 public key for this handshake.
    pub ephemeral_key: PublicKey,
    /// The robot's long-term X25519 public key ([`PublicKey::NONE`]: the slave has no
    /// identity); the master pins it.
    pub identity_key: PublicKey,
}

fn verdict(tag: u32) -> Result<Verdict, DecodeError> {
    Ok(match tag {
        0 => Verdict::Accepted,
        1 => Verdict::VersionMismatch,
        2 => Verdict::WrongRole,
        3 => Verdict::WrongRobot,
        4 => Verdict::WrongArm,
        5 => Verdict::Malformed,
        6 => Verdict::Busy,
        7 => Verdict::Unauthorized,
        tag => {
            return Err(DecodeError::UnknownTag {
                field: "Welcome.verdict",
                tag,
            })
        }
    })
}

fn check_joint(j: &JointInfo, index: usize) -> Result<(), ValueError> {
    let lower = check_f64(
        "Welcome.joints.lower_rad",
        Some(index),
        j.lower_rad,
        -MAX_ANGLE_RAD,
        MAX_ANGLE_RAD,
    )?;
    check_f64(
        "Welcome.joints.upper_rad",
        Some(index),
        j.upper_rad,
        lower,
        MAX_ANGLE_RAD,
    )?;
    check_f64(
        "Welcome.joints.max_velocity_rad_s",
        Some(index),
        j.max_velocity_rad_s,
        0.0,
        MAX_VELOCITY_RAD_S,
    )?;
    Ok(())
}

impl WireMessage for Welcome {
    const KIND: MessageKind = MessageKind::Welcome;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN
        + 5
        + 3 * (2 + MAX_NAME_LEN)
        + 5
        + 1
        + MAX_JOINTS * (2 + MAX_NAME_LEN + 24)
        + 16
        + 10
        + 2 * (2 + MAX_NAME_LEN)
        + 3 * KEY_LEN
        + TAG_LEN;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        write_role(w, "Welcome.role", self.role)?;
        w.str("Welcome.robot", &self.robot, MAX_NAME_LEN)?;
        w.str("Welcome.arm", &self.arm, MAX_NAME_LEN)?;
        w.str(
            "Welcome.software_version",
            &self.software_version,
            MAX_NAME_LEN,
        )?;
        w.varint("Welcome.verdict", self.verdict as u64)?;
        w.len("Welcome.joints", self.joints.len(), MAX_JOINTS)?;
        for (i, j) in self.joints.iter().enumerate() {
            check_joint(j, i)?;
            w.str("Welcome.joints.name", &j.name, MAX_NAME_LEN)?;
            w.f64("Welcome.joints.lower_rad", j.lower_rad)?;
            w.f64("Welcome.joints.upper_rad", j.upper_rad)?;
            w.f64("Welcome.joints.max_velocity_rad_s", j.max_velocity_rad_s)?;
        }
        w.bytes("Welcome.session", &self.session.0)?;
        w.varint("Welcome.session_tag", self.session_tag.0)?;
        w.str(
            "Welcome.holder_software",
            &self.holder_software,
            MAX_NAME_LEN,
        )?;
        w.str("Welcome.holder_zid", &self.holder_zid, MAX_NAME_LEN)?;
        w.bytes("Welcome.holder_key", &self.holder_key.0)?;
        w.bytes("Welcome.ephemeral_key", &self.ephemeral_key.0)?;
        w.bytes("Welcome.identity_key", &self.identity_key.0)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let role = read_role(r, "Welcome.role")?;
        let robot = r.str("Welcome.robot", MAX_NAME_LEN)?.to_owned();
        let arm = r.str("Welcome.arm", MAX_NAME_LEN)?.to_owned();
        let software_version = r.str("Welcome.software_version", MAX_NAME_LEN)?.to_owned();
        let verdict = verdict(r.tag("Welcome.verdict")?)?;
        let n = r.len("Welcome.joints", MAX_JOINTS)?;
        let mut joints = Vec::with_capacity(n);
        for i in 0..n {
            let name = r.str("Welcome.joints.name", MAX_NAME_LEN)?.to_owned();
            let lower_rad = r.f64("Welcome.joints.lower_rad", Some(i))?;
            let upper_rad = r.f64("Welcome.joints.upper_rad", Some(i))?;
            let max_velocity_rad_s = r.f64("Welcome.joints.max_velocity_rad_s", Some(i))?;
            let joint = JointInfo {
                name,
                lower_rad,
                upper_rad,
                max_velocity_rad_s,
            };
            check_joint(&joint, i)?;
            joints.push(joint);
        }
        let session = SessionId(r.bytes::<16>("Welcome.session")?);
        let session_tag = SessionTag(r.varint("Welcome.session_tag")?);
        let holder_software = r.str("Welcome.holder_software", MAX_NAME_LEN)?.to_owned();
        let holder_zid = r.str("Welcome.holder_zid", MAX_NAME_LEN)?.to_owned();
        let holder_key = PublicKey(r.bytes::<KEY_LEN>("Welcome.holder_key")?);
        let ephemeral_key = PublicKey(r.bytes::<KEY_LEN>("Welcome.ephemeral_key")?);
        let identity_key = PublicKey(r.bytes::<KEY_LEN>("Welcome.identity_key")?);
        Ok(Welcome {
            role,
            robot,
            arm,
            software_version,
            verdict,
            joints,
            session,
            session_tag,
            holder_software,
            holder_zid,
            holder_key,
            ephemeral_key,
            identity_key,
        })
    }
}

/// The slave's immediate answer to a [`crate::Probe`].
///
/// Wire body: `session_tag`, `seq`, `echo_sent_ns`, `recv_ns`, `sent_ns` (varints), the tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ProbeReply {
    /// The public tag of the session the probe belonged to.
    pub session_tag: SessionTag,
    /// `seq` of the probe answered.
    pub seq: u64,
    /// `sent_ns` of the probe answered (master clock).
    pub echo_sent_ns: u64,
    /// Slave clock when the probe arrived, nanoseconds.
    pub recv_ns: u64,
    /// Slave clock when this reply was sent, nanoseconds.
    pub sent_ns: u64,
}

impl WireMessage for ProbeReply {
    const KIND: MessageKind = MessageKind::ProbeReply;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + 5 * 10 + TAG_LEN;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        w.varint("ProbeReply.session_tag", self.session_tag.0)?;
        w.varint("ProbeReply.seq", self.seq)?;
        w.varint("ProbeReply.echo_sent_ns", self.echo_sent_ns)?;
        w.varint("ProbeReply.recv_ns", self.recv_ns)?;
        w.varint("ProbeReply.sent_ns", self.sent_ns)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(ProbeReply {
            session_tag: SessionTag(r.varint("ProbeReply.session_tag")?),
            seq: r.varint("ProbeReply.seq")?,
            echo_sent_ns: r.varint("ProbeReply.echo_sent_ns")?,
            recv_ns: r.varint("ProbeReply.recv_ns")?,
            sent_ns: r.varint("ProbeReply.sent_ns")?,
        })
    }
}
