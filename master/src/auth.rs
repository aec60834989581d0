//! Who the master is and which robot it will accept: its identity and the robot key trust.
//!
//! Why it exists: since protocol version 5 the handshake is a key agreement
//! ([`teleop_protocol::auth`]). The master names its operator identity in its hello (the
//! slave's `[auth] authorized_operators` lists the keys it accepts) and checks the robot's
//! key in the Welcome: pinned in the configuration, or trusted on first use and recorded in a
//! known-robots file (a changed key is then an error naming both keys, as ssh's
//! `known_hosts`). With neither, the master still agrees on session keys with whatever slave
//! answers, and says so at start: a reader of the wire cannot move the arm, but an active
//! man-in-the-middle can stand in for the robot.

use teleop_protocol::auth::files::{KnownRobots, Trust};
use teleop_protocol::auth::{AuthError, Identity, Initiator};
use teleop_protocol::{Hello, PublicKey, Welcome};

/// How the robot's key is trusted.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum RobotTrust {
    /// Any robot key (or none) is accepted: ephemeral keys only.
    #[default]
    Unpinned,
    /// Only this robot key (`[auth] robot_key`).
    Pinned(PublicKey),
    /// The key recorded in this file for the robot arm; recorded at first contact.
    FirstUse(KnownRobots),
}

/// The master's side of authentication (`[auth]`).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MasterAuth {
    /// The operator's identity (`[auth] identity_key_file`).
    pub identity: Option<Identity>,
    /// How the robot's key is trusted.
    pub robot: RobotTrust,
}

/// Why the robot's key was not accepted, or the known-robots file is unusable.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrustError {
    /// The known-robots file says otherwise, or cannot be read or written.
    #[error(transparent)]
    KnownRobots(#[from] teleop_protocol::auth::files::KeyFileError),
    /// The key agreement could not start.
    #[error(transparent)]
    Auth(#[from] AuthError),
}

impl MasterAuth {
    /// Logs, once at start, what this configuration protects against (at `info`: the demo's
    /// keyless setup is a choice, not a fault).
    pub fn log_setup(&self) {
        match &self.identity {
            Some(id) => tracing::info!(operator_key = %id.public(), "the operator's identity"),
            None => tracing::info!(
                "no operator identity ([auth] identity_key_file): a slave that authorises operators will refuse this master"
            ),
        }
        match &self.robot {
            RobotTrust::Unpinned => tracing::info!(
                "the robot's key is not pinned ([auth] robot_key or known_robots_file): the session keys protect the link from readers, but an active man-in-the-middle could answer for the robot"
            ),
            RobotTrust::Pinned(key) => {
                tracing::info!(robot_key = %key.fingerprint(), "the robot's key is pinned")
            }
            RobotTrust::FirstUse(file) => tracing::info!(
                file = %file.path().display(),
                "the robot's key is trusted on first use and recorded"
            ),
        }
    }

    /// A new handshake for `hello` (a fresh ephemeral key), with the pin of `robot_arm`.
    pub fn initiator(&self, hello: Hello, robot_arm: &str) -> Result<Initiator, TrustError> {
        let pin = match &self.robot {
            RobotTrust::Unpinned => None,
            RobotTrust::Pinned(key) => Some(*key),
            RobotTrust::FirstUse(file) => file.lookup(robot_arm)?,
        };
        Ok(Initiator::new(hello, self.identity.clone(), pin)?)
    }

    /// After an authentic Welcome: records the robot's key on first use (with a clear line
    /// in the log), or checks it against the record.
    pub fn accepted(&self, welcome: &Welcome, robot_arm: &str) -> Result<(), TrustError> {
        let RobotTrust::FirstUse(file) = &self.robot else {
            return Ok(());
        };
        if welcome.identity_key.is_none() {
            tracing::warn!(
                robot = robot_arm,
                "the slave has no identity key: nothing to record, nothing pinned"
            );
            return Ok(());
        }
        if file.check_or_record(robot_arm, &welcome.identity_key)? == Trust::Recorded {
            tracing::warn!(
                robot = robot_arm,
                robot_key = %welcome.identity_key,
                file = %file.path().display(),
                "first contact with this robot: its key is now recorded and pinned; check it against the slave's own `teleop-slave keygen --show` before trusting the arm"
            );
        }
        Ok(())
    }
}
