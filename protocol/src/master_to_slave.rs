//! Messages from the master (operator side) to the slave (robot side).
//!
//! Wire layouts (after the header, see [`crate::codec`]) are listed on each type, in field
//! order; `PROTOCOL.md` has the byte-level details.

use crate::codec::shared::{read_pose, read_role, write_pose, write_role};
use crate::codec::{
    check_f64, check_symmetric, DecodeError, EncodeError, MessageKind, Reader, WireMessage, Writer,
    HEADER_MAX_LEN, MAX_ANGLE_RAD, MAX_NAME_LEN, TAG_LEN,
};
use crate::common::{Buttons, ControlMode, Pose, PublicKey, Role, SessionId, KEY_LEN};
use crate::energy::{read_energy, write_energy, EnergyFields, EnergyReport};

const ENERGY_FIELDS: EnergyFields = EnergyFields {
    input: "Command.energy.input_j",
    output: "Command.energy.output_j",
    granted: "Command.energy.granted_j",
};
use serde::{Deserialize, Serialize};

/// The master's command, sent at the haptic rate (1 kHz) while the link is up.
///
/// Wire body: `session` 16 bytes, `seq` varint, `sent_ns` varint, `mode` tag,
/// `pose.position_m` 3×f64, `pose.orientation_wxyz` 4×f64, `omni_angles_rad` 6×f64,
/// `buttons.operator_present` bool, `buttons.clutch` bool, `engage_epoch` varint,
/// `energy.input_j`, `energy.output_j`, `energy.granted_j` f32, `coupling_n_per_m` f32, then
/// the 16-byte tag ([`crate::auth`]). At most 182 bytes with this build's 2-byte header.
///
/// Timing rules: `seq` grows by one per command sent; `sent_ns` is the master's
/// [`crate::time::monotonic_ns`] when it was encoded. The slave drops a command of another
/// session than its current one (counted as foreign) or whose `seq` is not above the last one
/// it applied, and holds when none arrived within its timeout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// The session the slave granted this master (see [`SessionId`]); the command is acted
    /// on only in that session.
    pub session: SessionId,
    /// Sequence number, one more than the previous command.
    pub seq: u64,
    /// The master's monotonic clock when sent, nanoseconds.
    pub sent_ns: u64,
    /// Which part of the command the slave tracks.
    pub mode: ControlMode,
    /// Absolute desired pose in the slave's base frame (metres, unit quaternion).
    pub pose: Pose,
    /// The Omni's six DH joint angles, radians (for joint-space mode and recording).
    pub omni_angles_rad: [f64; 6],
    /// The stylus buttons.
    pub buttons: Buttons,
    /// Changes at every new engagement; the slave re-captures its offsets when it changes.
    pub engage_epoch: u32,
    /// The energy the master's port exchanged with the channel in this engagement (see
    /// [`crate::energy`]): the slave's passivity controller gives out at most `input_j`.
    pub energy: EnergyReport,
    /// The coupling stiffness the master renders this tick, expressed at the slave's side,
    /// N/m: the force felt per metre of the arm's error divided by the master→slave motion
    /// scale (and times the force gain of the tick). The slave's port energy is the target's
    /// motion against `coupling_n_per_m · (target − arm)`; 0 while no force is rendered.
    pub coupling_n_per_m: f32,
}

impl Default for Command {
    fn default() -> Self {
        Command {
            session: SessionId::NONE,
            seq: 0,
            sent_ns: 0,
            mode: ControlMode::TaskSpace,
            pose: Pose::IDENTITY,
            omni_angles_rad: [0.0; 6],
            buttons: Buttons::default(),
            engage_epoch: 0,
            energy: EnergyReport::ZERO,
            coupling_n_per_m: 0.0,
        }
    }
}

impl WireMessage for Command {
    const KIND: MessageKind = MessageKind::Command;
    const MAX_ENCODED_LEN: usize =
        HEADER_MAX_LEN + 16 + 10 + 10 + 1 + 7 * 8 + 6 * 8 + 2 + 5 + 4 * 4 + TAG_LEN;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        check_symmetric(
            "Command.omni_angles_rad",
            &self.omni_angles_rad,
            MAX_ANGLE_RAD,
        )?;
        w.bytes("Command.session", &self.session.0)?;
        w.varint("Command.seq", self.seq)?;
        w.varint("Command.sent_ns", self.sent_ns)?;
        w.varint("Command.mode", self.mode as u64)?;
        write_pose(
            w,
            &self.pose,
            "Command.pose.position_m",
            "Command.pose.orientation_wxyz",
        )?;
        w.f64s("Command.omni_angles_rad", &self.omni_angles_rad)?;
        w.bool(
            "Command.buttons.operator_present",
            self.buttons.operator_present,
        )?;
        w.bool("Command.buttons.clutch", self.buttons.clutch)?;
        w.varint("Command.engage_epoch", u64::from(self.engage_epoch))?;
        write_energy(w, &self.energy, &ENERGY_FIELDS)?;
        check_f64(
            "Command.coupling_n_per_m",
            None,
            f64::from(self.coupling_n_per_m),
            0.0,
            MAX_COUPLING_N_PER_M,
        )?;
        w.f32("Command.coupling_n_per_m", self.coupling_n_per_m)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let session = SessionId(r.bytes::<16>("Command.session")?);
        let seq = r.varint("Command.seq")?;
        let sent_ns = r.varint("Command.sent_ns")?;
        let mode = match r.tag("Command.mode")? {
            0 => ControlMode::TaskSpace,
            1 => ControlMode::JointSpace,
            tag => {
                return Err(DecodeError::UnknownTag {
                    field: "Command.mode",
                    tag,
                })
            }
        };
        let pose = read_pose(
            r,
            "Command.pose.position_m",
            "Command.pose.orientation_wxyz",
        )?;
        let omni_angles_rad = r.f64s::<6>("Command.omni_angles_rad")?;
        check_symmetric("Command.omni_angles_rad", &omni_angles_rad, MAX_ANGLE_RAD)?;
        let operator_present = r.bool("Command.buttons.operator_present")?;
        let clutch = r.bool("Command.buttons.clutch")?;
        let engage_epoch = r.u32("Command.engage_epoch")?;
        let energy = read_energy(r, &ENERGY_FIELDS)?;
        let coupling_n_per_m = r.f32("Command.coupling_n_per_m", None)?;
        check_f64(
            "Command.coupling_n_per_m",
            None,
            f64::from(coupling_n_per_m),
            0.0,
            MAX_COUPLING_N_PER_M,
        )?;
        Ok(Command {
            session,
            seq,
            sent_ns,
            mode,
            pose,
            omni_angles_rad,
            buttons: Buttons {
                operator_present,
                clutch,
            },
            engage_epoch,
            energy,
            coupling_n_per_m,
        })
    }
}

/// Largest coupling stiffness a command may carry, N/m (a haptic device renders a few
/// thousand at most; the slave side's value is smaller still).
pub const MAX_COUPLING_N_PER_M: f64 = 1.0e5;

/// The master's handshake request, sent as a query on the `hello` key before any command.
///
/// Wire body: `role` tag, `robot` string, `arm` string, `software_version` string,
/// `software_name` string, `zid` string (each at most [`MAX_NAME_LEN`] bytes),
/// `ephemeral_key` 32 bytes, `identity_key` 32 bytes (zero: none). The protocol version is
/// the header's. The one message without a tag: no key exists yet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    /// The sender's role (a master says [`Role::Master`]).
    pub role: Role,
    /// The robot the master wants to drive (`baxter`).
    pub robot: String,
    /// The arm the master wants to drive (`left`).
    pub arm: String,
    /// The sender's software version (informative, e.g. the crate version).
    pub software_version: String,
    /// The sender's program (`teleop-master`): named to another master that is told `Busy`.
    pub software_name: String,
    /// The sender's zenoh id, as zenoh prints it (lower-case hex). The master declares its
    /// liveliness token under it ([`crate::keys::KeySpace::alive_master`]); the slave watches
    /// that token to know whether the master holding its session is still there.
    pub zid: String,
    /// The master's ephemeral X25519 public key for this handshake ([`crate::auth`]).
    pub ephemeral_key: PublicKey,
    /// The operator's long-term X25519 public key ([`PublicKey::NONE`]: the master has no
    /// identity); the slave authorises operators by it.
    pub identity_key: PublicKey,
}

impl WireMessage for Hello {
    const KIND: MessageKind = MessageKind::Hello;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + 5 + 5 * (2 + MAX_NAME_LEN) + 2 * KEY_LEN;
    const SEALED: bool = false;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        write_role(w, "Hello.role", self.role)?;
        w.str("Hello.robot", &self.robot, MAX_NAME_LEN)?;
        w.str("Hello.arm", &self.arm, MAX_NAME_LEN)?;
        w.str(
            "Hello.software_version",
            &self.software_version,
            MAX_NAME_LEN,
        )?;
        w.str("Hello.software_name", &self.software_name, MAX_NAME_LEN)?;
        w.str("Hello.zid", &self.zid, MAX_NAME_LEN)?;
        w.bytes("Hello.ephemeral_key", &self.ephemeral_key.0)?;
        w.bytes("Hello.identity_key", &self.identity_key.0)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let role = read_role(r, "Hello.role")?;
        let robot = r.str("Hello.robot", MAX_NAME_LEN)?.to_owned();
        let arm = r.str("Hello.arm", MAX_NAME_LEN)?.to_owned();
        let software_version = r.str("Hello.software_version", MAX_NAME_LEN)?.to_owned();
        let software_name = r.str("Hello.software_name", MAX_NAME_LEN)?.to_owned();
        let zid = r.str("Hello.zid", MAX_NAME_LEN)?.to_owned();
        let ephemeral_key = PublicKey(r.bytes::<KEY_LEN>("Hello.ephemeral_key")?);
        let identity_key = PublicKey(r.bytes::<KEY_LEN>("Hello.identity_key")?);
        Ok(Hello {
            role,
            robot,
            arm,
            software_version,
            software_name,
            zid,
            ephemeral_key,
            identity_key,
        })
    }
}

/// A link probe: measures the raw round trip without the control loop. The slave answers
/// each one at once with a [`crate::ProbeReply`].
///
/// Wire body: `session` 16 bytes, `seq` varint, `sent_ns` varint, the tag. The slave answers
/// only probes of its current session whose tag verifies and whose `seq` is new.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Probe {
    /// The session the slave granted this master.
    pub session: SessionId,
    /// Sequence number of the probe.
    pub seq: u64,
    /// The master's monotonic clock when sent, nanoseconds.
    pub sent_ns: u64,
}

impl WireMessage for Probe {
    const KIND: MessageKind = MessageKind::Probe;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + 16 + 2 * 10 + TAG_LEN;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        w.bytes("Probe.session", &self.session.0)?;
        w.varint("Probe.seq", self.seq)?;
        w.varint("Probe.sent_ns", self.sent_ns)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Probe {
            session: SessionId(r.bytes::<16>("Probe.session")?),
            seq: r.varint("Probe.seq")?,
            sent_ns: r.varint("Probe.sent_ns")?,
        })
    }
}

/// The master gives its session back: when it exits, or when the operator hands over to
/// another master. The slave holds, forgets the session, and answers the next hello.
///
/// Wire body: `session` 16 bytes, the tag. A release of another session than the current
/// one is counted as foreign, one whose tag does not verify as unauthenticated; neither
/// changes anything.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Release {
    /// The session released.
    pub session: SessionId,
}

impl WireMessage for Release {
    const KIND: MessageKind = MessageKind::Release;
    const MAX_ENCODED_LEN: usize = HEADER_MAX_LEN + 16 + TAG_LEN;

    fn encode_body(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        w.bytes("Release.session", &self.session.0)
    }

    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Release {
            session: SessionId(r.bytes::<16>("Release.session")?),
        })
    }
}
