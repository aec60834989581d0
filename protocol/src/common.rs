//! Types both directions share: poses, modes, buttons, fault codes, counters, roles, and the
//! public keys the handshake carries.
//!
//! They are plain `Copy` values (no heap) so that the messages built from them fit in a
//! [`crate::mailbox::Mailbox`]. Every enum has explicit wire tags; the tags are part of the
//! protocol and never change within a protocol version.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// A rigid pose: position in metres and orientation as a unit quaternion `[w, x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position in metres.
    pub position_m: [f64; 3],
    /// Orientation as a unit quaternion, scalar first: `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
}

impl Pose {
    /// The identity pose: origin, no rotation.
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
    };
}

impl Pose {
    /// The pose as an isometry (the quaternion is normalised).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [w, x, y, z] = self.orientation_wxyz;
        Isometry3::from_parts(
            Translation3::new(self.position_m[0], self.position_m[1], self.position_m[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        )
    }

    /// An isometry as a wire pose.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Pose {
        let q = iso.rotation.quaternion();
        Pose {
            position_m: [iso.translation.x, iso.translation.y, iso.translation.z],
            orientation_wxyz: [q.w, q.i, q.j, q.k],
        }
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

/// How the slave should interpret a [`crate::Command`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[repr(u8)]
pub enum ControlMode {
    /// Track `Command.pose` with the slave's own inverse kinematics (wire tag 0).
    #[default]
    TaskSpace = 0,
    /// Map `Command.omni_angles_rad` joint by joint (wire tag 1).
    JointSpace = 1,
}

/// The stylus buttons as the master interprets them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct Buttons {
    /// The operator holds the dead-man button: motion is allowed.
    pub operator_present: bool,
    /// The clutch is pressed: the slave holds while the operator repositions the stylus.
    pub clutch: bool,
}

/// The slave's safety state machine, `Disabled → Holding → Engaged`, and `Fault`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[repr(u8)]
pub enum SlaveMode {
    /// Motors off or not commanded (wire tag 0).
    #[default]
    Disabled = 0,
    /// Enabled and holding position; waiting for an operator action (wire tag 1).
    Holding = 1,
    /// Tracking the master's commands (wire tag 2).
    Engaged = 2,
    /// Stopped by a fault; see [`FaultCode`] (wire tag 3).
    Fault = 3,
}

/// Why the slave is in [`SlaveMode::Fault`] (or why it last left `Engaged`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[repr(u8)]
#[non_exhaustive]
pub enum FaultCode {
    /// No fault (wire tag 0).
    #[default]
    None = 0,
    /// The arm backend reported an error (wire tag 1).
    ArmFault = 1,
    /// An emergency stop is pressed (wire tag 2).
    EmergencyStop = 2,
    /// The tracking error exceeded its limit (wire tag 3).
    TrackingErrorLimit = 3,
    /// A command carried a value the slave cannot execute (wire tag 4).
    InvalidCommand = 4,
    /// Inverse kinematics failed to converge (wire tag 5).
    IkFailure = 5,
    /// The master's liveliness token disappeared (wire tag 6).
    PeerLost = 6,
    /// The handshake failed (wire tag 7).
    HandshakeRejected = 7,
    /// No valid command within the command timeout (wire tag 8).
    CommandTimeout = 8,
    /// An internal error of the slave program (wire tag 9).
    Internal = 9,
}

impl FaultCode {
    /// Every code, in wire-tag order (tag = index).
    pub const ALL: [FaultCode; 10] = [
        FaultCode::None,
        FaultCode::ArmFault,
        FaultCode::EmergencyStop,
        FaultCode::TrackingErrorLimit,
        FaultCode::InvalidCommand,
        FaultCode::IkFailure,
        FaultCode::PeerLost,
        FaultCode::HandshakeRejected,
        FaultCode::CommandTimeout,
        FaultCode::Internal,
    ];
}

/// The session a slave grants one master at an accepted handshake: 128 random bits from the
/// operating system's RNG, new for every accepted handshake.
///
/// It is the master's capability: every `Command`, `Probe` and `Release` carries it, and the
/// slave acts only on those of its current session. It travels only from the slave to the
/// master that asked (in the `Welcome`, a query reply) and from that master to the slave;
/// states and probe replies carry the public [`SessionTag`] instead, so that a peer allowed
/// to read states cannot learn it. All zero ([`SessionId::NONE`]) means "no session".
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct SessionId(pub [u8; 16]);

impl SessionId {
    /// No session (a rejected `Welcome`, a slave nobody holds).
    pub const NONE: SessionId = SessionId([0; 16]);

    /// Whether this is [`SessionId::NONE`].
    pub fn is_none(&self) -> bool {
        *self == SessionId::NONE
    }
}

impl core::fmt::Debug for SessionId {
    // Never printed whole: logs are read by more people than should hold the capability.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.is_none() {
            f.write_str("SessionId(none)")
        } else {
            write!(f, "SessionId({:02x}{:02x}…)", self.0[0], self.0[1])
        }
    }
}

/// The public name of a session: 64 random bits drawn with its [`SessionId`], sent in the
/// `Welcome` and carried by every `State` and `ProbeReply` so that a master can tell its own
/// session's messages from any other's. 0 means "no session".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct SessionTag(pub u64);

impl SessionTag {
    /// No session.
    pub const NONE: SessionTag = SessionTag(0);
}

/// What the slave counted about the commands it received (since it started).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct CommandCounters {
    /// Commands dropped because they were too old when read.
    pub stale: u32,
    /// Commands dropped because their sequence number was not newer than the last applied.
    pub reordered: u32,
    /// Payloads on the command key that failed to decode or validate.
    pub invalid: u32,
    /// Commands and probes of another session than the current one (or of none): dropped
    /// before they reach the controller, so they change nothing.
    pub foreign: u32,
    /// Commands, probes and releases of the current session whose tag did not verify (a
    /// forgery, or bytes altered on the way): dropped before anything reads them.
    pub unauthenticated: u32,
}

/// Which program a peer is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Role {
    /// The operator side, next to the haptic device (wire tag 0).
    Master = 0,
    /// The robot side, next to the arm (wire tag 1).
    Slave = 1,
}

impl Role {
    /// The lower-case name used in key expressions (`master`, `slave`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Role::Master => "master",
            Role::Slave => "slave",
        }
    }

    /// The other side.
    pub const fn peer(self) -> Role {
        match self {
            Role::Master => Role::Slave,
            Role::Slave => Role::Master,
        }
    }
}

impl core::fmt::Display for Role {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The slave's answer to a [`crate::Hello`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
#[non_exhaustive]
pub enum Verdict {
    /// The hello matched: the master may start sending commands (wire tag 0).
    Accepted = 0,
    /// The hello carried another protocol version (wire tag 1).
    VersionMismatch = 1,
    /// The hello did not come from a master (wire tag 2).
    WrongRole = 2,
    /// The hello named another robot (wire tag 3).
    WrongRobot = 3,
    /// The hello named another arm (wire tag 4).
    WrongArm = 4,
    /// The hello did not decode (wire tag 5). A hello whose version varint is itself
    /// invalid is `Malformed`, not a version mismatch.
    Malformed = 5,
    /// Another master holds the session and is still there (wire tag 6); the `Welcome`
    /// names it.
    Busy = 6,
    /// The hello's operator key is not among the slave's authorised operators, or it has
    /// none while the slave requires one (wire tag 7).
    Unauthorized = 7,
}

/// One joint of the slave's arm as announced in [`crate::Welcome`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointInfo {
    /// The joint's name on the robot (`left_s0`, ...).
    pub name: String,
    /// Lower position limit, radians.
    pub lower_rad: f64,
    /// Upper position limit, radians.
    pub upper_rad: f64,
    /// Velocity limit, radians per second.
    pub max_velocity_rad_s: f64,
}

/// Bytes of an X25519 key (public or secret) and of a session key.
pub const KEY_LEN: usize = 32;

/// An X25519 public key as it travels in the handshake; all zero means "none" (the Hello of
/// a master without an identity, the ephemeral key of a rejecting Welcome).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub struct PublicKey(pub [u8; KEY_LEN]);

impl PublicKey {
    /// No key.
    pub const NONE: PublicKey = PublicKey([0; KEY_LEN]);

    /// Whether this is [`PublicKey::NONE`].
    pub fn is_none(&self) -> bool {
        self.0 == [0; KEY_LEN]
    }

    /// The key in lower-case hex (64 characters), as key files and logs write it.
    pub fn to_hex(&self) -> String {
        hex(&self.0)
    }

    /// The first 8 bytes in hex: enough to tell keys apart in a log line.
    pub fn fingerprint(&self) -> String {
        if self.is_none() {
            "none".to_owned()
        } else {
            hex(&self.0[..8])
        }
    }
}

impl core::fmt::Debug for PublicKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "PublicKey({})", self.fingerprint())
    }
}

impl core::fmt::Display for PublicKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.to_hex())
    }
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
