//! The teleoperation protocol: what master and slave say to each other and how it travels.
//!
//! The crate is split so that the parts a peer in another language must agree on (the
//! messages and their bytes) stay separate from how they travel (the Zenoh [`link`]) and from
//! how the link is measured ([`stats`]):
//!
//! - [`master_to_slave`] and [`slave_to_master`]: one file per direction, every message a
//!   plain `Copy` struct except the handshake pair, which owns strings.
//! - [`slave_to_slave`]: the one message the two slaves of a robot tell each other, each
//!   arm's state for the guard between the arms.
//! - [`auth`]: the handshake's key agreement (X25519, HKDF) and the HMAC tag every later
//!   message carries, and the key files.
//! - [`codec`]: the one [`codec::encode`] and the one [`codec::decode`]; a version header is
//!   read before anything else so that a peer of another version is rejected by name. The
//!   wire forms of the fields both directions carry (pose, role) live there too, so that
//!   neither direction's file reads the other's.
//! - [`keys`]: every key expression, built in one place from robot and arm names.
//! - [`energy`]: the two-port passivity bookkeeping each end reports to the other.
//! - [`clearance`]: what the slave's guard between the arms did, the operator's reason.
//! - [`deadband`]: the perceptual deadband that keeps unnoticeable messages off the wire.
//! - [`mailbox`]: the lock-free latest-value slot between the network and a 1 kHz loop.
//! - [`queue`]: the bounded hand-over queue whose full pushes drop and are counted.
//! - [`time`]: the monotonic clock every `_ns` field is stamped with.
//! - [`throttle`]: the rate limit on log lines that a peer could otherwise cause once per
//!   message (the first at once, then one a second with the count).
//! - [`stats`]: RTT, clock offset, jitter, loss and state age in HDR histograms, and the
//!   lock-free histograms and sequence counters that real-time loops and zenoh's callbacks
//!   write, for both programs.
//! - [`link`]: the Zenoh session, typed publishers and subscribers, handshake, liveliness.
//!
//! The wire format is specified byte by byte in `PROTOCOL.md` next to this crate.
#![warn(missing_docs)]

pub mod auth;
pub mod clearance;
pub mod codec;
pub mod common;
pub mod deadband;
pub mod energy;
pub mod keys;
#[cfg(feature = "link")]
pub mod link;
pub mod mailbox;
pub mod master_to_slave;
pub mod program;
pub mod queue;
pub mod rt;
pub mod slave_to_master;
pub mod slave_to_slave;
pub mod stats;
pub mod throttle;
pub mod time;

pub use auth::{MacKey, PublicKey, SessionKeys};
pub use clearance::{ClearanceCode, ClearanceReport};
pub use codec::{
    decode, decode_with_tag, encode, encode_to_vec, DecodeError, EncodeError, WireMessage,
    PROTOCOL_VERSION,
};
pub use common::{
    Buttons, CommandCounters, ControlMode, FaultCode, JointInfo, Pose, Role, SessionId, SessionTag,
    SlaveMode, Verdict,
};
pub use energy::{EnergyReport, PortEnergy};
pub use master_to_slave::{Command, Hello, Probe, Release};
pub use slave_to_master::{ProbeReply, State, Welcome};
pub use slave_to_slave::SiblingState;
