//! Every key expression of the protocol, built in one place.
//!
//! Layout: `teleop/v<major>/<robot>/<arm>/{cmd,state,hello,probe,probe_reply,release,
//! alive/slave,alive/master/<name>}`. The holder's token is named by its session
//! ([`crate::auth::SessionKeys::presence_name`]: a name derived from the session's keys), so
//! that the slave can tell whether the master that holds the session is still there while
//! another one is asking for it, and no peer without the session's keys can stand for it (a
//! zenoh id is on the wire for anyone to copy).
//! The version segment keeps peers of different major versions from ever seeing each other's
//! control traffic; robot and arm come from configuration (`baxter`, `left`).

use crate::codec::PROTOCOL_VERSION;
use crate::common::Role;

/// Why a robot or arm name cannot be part of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    /// The name is empty, too long, or contains characters other than `[A-Za-z0-9_-]`.
    #[error("{what} name {name:?} must be 1 to 64 characters of [A-Za-z0-9_-]")]
    BadName {
        /// `robot` or `arm`.
        what: &'static str,
        /// The rejected name.
        name: String,
    },
}

/// The key expressions of one robot arm.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeySpace {
    prefix: String,
    robot: String,
    arm: String,
}

fn check_name(what: &'static str, name: &str) -> Result<(), KeyError> {
    let ok = !name.is_empty()
        && name.len() <= crate::codec::MAX_NAME_LEN
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(KeyError::BadName {
            what,
            name: name.to_owned(),
        })
    }
}

impl KeySpace {
    /// The key space of `robot`/`arm` (e.g. `baxter`, `left`), checked so that the names
    /// cannot inject key-expression syntax (`*`, `/`, `$`).
    pub fn new(robot: &str, arm: &str) -> Result<KeySpace, KeyError> {
        check_name("robot", robot)?;
        check_name("arm", arm)?;
        Ok(KeySpace {
            prefix: format!("teleop/v{PROTOCOL_VERSION}/{robot}/{arm}"),
            robot: robot.to_owned(),
            arm: arm.to_owned(),
        })
    }

    /// The robot name.
    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// The arm name.
    pub fn arm(&self) -> &str {
        &self.arm
    }

    /// `teleop/v6/<robot>/<arm>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Commands, master → slave.
    pub fn cmd(&self) -> String {
        format!("{}/cmd", self.prefix)
    }

    /// States, slave → master.
    pub fn state(&self) -> String {
        format!("{}/state", self.prefix)
    }

    /// The arm's states for the other arm's slave, slave → slave
    /// ([`crate::slave_to_slave::SiblingState`], tagged with the robot's sibling key).
    pub fn sibling(&self) -> String {
        format!("{}/sibling", self.prefix)
    }

    /// The handshake queryable (the slave declares it, the master queries it).
    pub fn hello(&self) -> String {
        format!("{}/hello", self.prefix)
    }

    /// Probes, master → slave.
    pub fn probe(&self) -> String {
        format!("{}/probe", self.prefix)
    }

    /// Probe replies, slave → master.
    pub fn probe_reply(&self) -> String {
        format!("{}/probe_reply", self.prefix)
    }

    /// A master's release of its session, master → slave.
    pub fn release(&self) -> String {
        format!("{}/release", self.prefix)
    }

    /// The base of the liveliness tokens of `role`: the slave's token is exactly this key,
    /// a master's is [`KeySpace::alive_master`] below it.
    pub fn alive(&self, role: Role) -> String {
        format!("{}/alive/{}", self.prefix, role.as_str())
    }

    /// The liveliness token `alive/master/<name>`; the programs' `name` is the session's
    /// [`crate::auth::SessionKeys::presence_name`]. A `name` that is not 1–64 characters of
    /// `[A-Za-z0-9_-]` is refused, since it becomes a key segment.
    pub fn alive_master(&self, name: &str) -> Result<String, KeyError> {
        check_name("token", name)?;
        Ok(format!("{}/alive/master/{name}", self.prefix))
    }

    /// The pattern that matches every master's token (the slave watches it).
    pub fn alive_masters(&self) -> String {
        format!("{}/alive/master/*", self.prefix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_layout() {
        let k = KeySpace::new("baxter", "left").unwrap();
        assert_eq!(k.cmd(), "teleop/v6/baxter/left/cmd");
        assert_eq!(k.state(), "teleop/v6/baxter/left/state");
        assert_eq!(k.hello(), "teleop/v6/baxter/left/hello");
        assert_eq!(k.probe(), "teleop/v6/baxter/left/probe");
        assert_eq!(k.probe_reply(), "teleop/v6/baxter/left/probe_reply");
        assert_eq!(k.release(), "teleop/v6/baxter/left/release");
        assert_eq!(k.alive(Role::Slave), "teleop/v6/baxter/left/alive/slave");
        assert_eq!(
            k.alive_master("a1b2").unwrap(),
            "teleop/v6/baxter/left/alive/master/a1b2"
        );
        assert_eq!(k.alive_masters(), "teleop/v6/baxter/left/alive/master/*");
        assert!(k.alive_master("a/b").is_err());
        assert!(k.alive_master("*").is_err());
    }

    #[test]
    fn names_with_key_syntax_are_rejected() {
        for bad in ["", "a/b", "*", "**", "a$b", "left arm", &"x".repeat(65)] {
            let err = KeySpace::new("baxter", bad).unwrap_err();
            assert!(
                matches!(err, KeyError::BadName { what: "arm", .. }),
                "{bad:?}"
            );
            assert!(KeySpace::new(bad, "left").is_err());
        }
    }
}
