//! One policy file for a lab of several robots and operators: who may command which arm, who
//! may only watch which robot. From it `teleop-lab deploy policy` writes everything that has
//! to agree with it: the router's access control, each arm's slave configuration (its list
//! of authorised operators) and the certificates to issue.
//!
//! Hand-written rules drift: an operator removed from the router but still in a slave's list,
//! a robot added with a copy of another's rules and one key left unchanged, a watcher given a
//! master's rules because those were the ones at hand. Here the policy is the only place
//! where a name is written, the generated files are derived from it, and a policy that cannot
//! mean what it says (a grant of a robot it does not list, an operator twice, an arm a Baxter
//! does not have, an arm nobody may command, whose slave would then accept any key) is
//! refused with the problem named, before any file is written.
//!
//! The two layers it configures are independent, so each holds if the other is wrong:
//! zenoh's access control keeps a certificate to the keys of its grants (an operator sees
//! only the robots it is given), and each slave's `[auth] authorized_operators` accepts the
//! handshake only of the operators who may command that arm (PROTOCOL.md section 6).

mod acl;
mod outputs;

use std::collections::BTreeSet;

use serde::Deserialize;
use teleop_protocol::keys::KeySpace;

pub use acl::router_config;
pub use outputs::{
    certificates, generate, make_certs_script, slave_config, Certificate, GeneratedFile,
};

/// An arm of a Baxter. Ordered (unlike the kinematics' `Side`), so that grants are sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Arm {
    /// The left arm.
    Left,
    /// The right arm.
    Right,
}

impl Arm {
    /// `"left"` or `"right"`: the key segment and the slave's `--side`.
    pub fn as_str(self) -> &'static str {
        self.side().as_str()
    }

    /// The kinematics' name for it.
    pub fn side(self) -> teleop_kinematics::baxter::Side {
        match self {
            Arm::Left => teleop_kinematics::baxter::Side::Left,
            Arm::Right => teleop_kinematics::baxter::Side::Right,
        }
    }
}

impl std::fmt::Display for Arm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The arms of a Baxter, in the order policy errors list them.
pub const BAXTER_ARMS: [Arm; 2] = [Arm::Left, Arm::Right];

/// Why a policy is refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// The file is not TOML of the policy's shape (an unknown field included).
    #[error("the policy is not valid: {message}")]
    Parse {
        /// The TOML reader's message (it names the line and the field).
        message: String,
    },
    /// A robot or operator name cannot be a key segment or a certificate's name.
    #[error("{what} name {name:?} must be 1 to 64 characters of [A-Za-z0-9_-]")]
    BadName {
        /// `robot` or `operator`.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// Two robots of one name.
    #[error("robot {name:?} is listed twice")]
    DuplicateRobot {
        /// The name.
        name: String,
    },
    /// Two operators of one name.
    #[error("operator {name:?} is listed twice")]
    DuplicateOperator {
        /// The name.
        name: String,
    },
    /// An arm a Baxter does not have.
    #[error("robot {robot:?}: {arm:?} is not an arm of a Baxter (it has left and right)")]
    NotABaxterArm {
        /// The robot.
        robot: String,
        /// The arm named.
        arm: String,
    },
    /// An arm listed twice for one robot.
    #[error("robot {robot:?}: arm {arm:?} is listed twice")]
    DuplicateArm {
        /// The robot.
        robot: String,
        /// The arm.
        arm: String,
    },
    /// A grant that is neither `robot` nor `robot/arm`.
    #[error("operator {operator:?}: grant {grant:?} must be \"<robot>\" or \"<robot>/<arm>\"")]
    BadGrant {
        /// The operator.
        operator: String,
        /// The grant as written.
        grant: String,
    },
    /// A grant of a robot the policy does not list.
    #[error("operator {operator:?}: grant {grant:?} names robot {robot:?}, which the policy does not list")]
    UnknownRobot {
        /// The operator.
        operator: String,
        /// The grant as written.
        grant: String,
        /// The robot named.
        robot: String,
    },
    /// A grant of an arm the robot does not have (or the policy does not list for it).
    #[error("operator {operator:?}: grant {grant:?} names arm {arm:?}, which robot {robot:?} does not have (its arms: {arms})")]
    UnknownArm {
        /// The operator.
        operator: String,
        /// The grant as written.
        grant: String,
        /// The robot.
        robot: String,
        /// The arm named.
        arm: String,
        /// The robot's arms in the policy.
        arms: String,
    },
    /// An operator who may command an arm without a key the slave could check.
    #[error("operator {operator:?} may command {arm} but has no `key` (the line `teleop-master keygen` prints): the arm's slave could not tell the operator from anyone else")]
    MissingKey {
        /// The operator.
        operator: String,
        /// The first arm granted, `robot/arm`.
        arm: String,
    },
    /// A key line that does not parse.
    #[error("operator {operator:?}: {problem}")]
    BadKey {
        /// The operator.
        operator: String,
        /// What is wrong with the line.
        problem: String,
    },
    /// Two operators with one key: the slaves could not tell them apart.
    #[error("operators {first:?} and {second:?} have the same key")]
    SharedKey {
        /// The first operator with it.
        first: String,
        /// The second.
        second: String,
    },
    /// An operator with no grant at all.
    #[error(
        "operator {operator:?} has no grant (give `command` or `watch`, or leave the operator out)"
    )]
    NoGrant {
        /// The operator.
        operator: String,
    },
    /// An arm nobody may command: its slave's empty list would accept any operator.
    #[error("arm {robot}/{arm} has no operator who may command it: its slave would accept any operator's key (an empty authorized_operators); grant it or leave it out of the robot's arms")]
    Uncommanded {
        /// The robot.
        robot: String,
        /// The arm.
        arm: String,
    },
    /// No robot at all.
    #[error("the policy lists no robot")]
    NoRobot,
}

/// The file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPolicy {
    /// The router's host names (its certificate's names).
    #[serde(default)]
    router: Vec<String>,
    /// Where the router listens.
    #[serde(default = "default_listen")]
    listen: String,
    /// Where each machine keeps its certificates.
    #[serde(default = "default_cert_dir")]
    cert_dir: String,
    #[serde(default)]
    robot: Vec<RawRobot>,
    #[serde(default)]
    operator: Vec<RawOperator>,
}

fn default_listen() -> String {
    "quic/0.0.0.0:7447".to_owned()
}

fn default_cert_dir() -> String {
    "/etc/teleop/certs".to_owned()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: String,
    /// Default: both.
    arms: Option<Vec<String>>,
    /// The robot's identity key file on its computer (`teleop-slave keygen`).
    identity_key_file: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOperator {
    name: String,
    key: Option<String>,
    #[serde(default)]
    command: Vec<String>,
    #[serde(default)]
    watch: Vec<String>,
}

/// A robot of the policy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Robot {
    /// Its name in the key space and in its slaves' certificate.
    pub name: String,
    /// The arms it runs a slave for.
    pub arms: Vec<Arm>,
    /// Its identity key file, written into its slaves' configurations.
    pub identity_key_file: Option<String>,
}

/// An arm of a robot: one slave, one key space.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct ArmRef<'a> {
    /// The robot.
    pub robot: &'a str,
    /// The arm.
    pub arm: &'a str,
}

impl ArmRef<'_> {
    /// The arm's key space.
    pub fn keys(&self) -> KeySpace {
        KeySpace::new(self.robot, self.arm).expect("names are checked when the policy is read")
    }
}

impl std::fmt::Display for ArmRef<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.robot, self.arm)
    }
}

/// An operator of the policy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Operator {
    /// The name (certificate `teleop-master-<name>`).
    pub name: String,
    /// The public key line the slaves authorise.
    pub key: Option<String>,
    /// The arms the operator may command, `(robot, arm)`.
    pub command: BTreeSet<(String, Arm)>,
    /// The arms the operator may only watch (a robot grant is every arm of it), without the
    /// arms commanded.
    pub watch: BTreeSet<(String, Arm)>,
}

/// A validated policy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Policy {
    /// The router's host names.
    pub router: Vec<String>,
    /// The router's listening endpoint.
    pub listen: String,
    /// The certificate folder on every machine.
    pub cert_dir: String,
    /// The robots.
    pub robots: Vec<Robot>,
    /// The operators.
    pub operators: Vec<Operator>,
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

fn arm_of(arm: &str) -> Option<Arm> {
    BAXTER_ARMS.into_iter().find(|s| s.as_str() == arm)
}

impl Policy {
    /// Reads and validates a policy.
    pub fn from_toml(text: &str) -> Result<Policy, PolicyError> {
        let raw: RawPolicy = toml::from_str(text).map_err(|e| PolicyError::Parse {
            message: e.to_string(),
        })?;
        raw.validate()
    }

    /// Every arm of every robot, in the policy's order.
    pub fn arms(&self) -> Vec<ArmRef<'_>> {
        self.robots
            .iter()
            .flat_map(|r| {
                r.arms.iter().map(|a| ArmRef {
                    robot: &r.name,
                    arm: a.as_str(),
                })
            })
            .collect()
    }

    /// The operators who may command `robot`/`arm`.
    pub fn commanders(&self, robot: &str, arm: Arm) -> Vec<&Operator> {
        self.operators
            .iter()
            .filter(|o| o.command.contains(&(robot.to_owned(), arm)))
            .collect()
    }
}

impl RawPolicy {
    fn validate(self) -> Result<Policy, PolicyError> {
        if self.robot.is_empty() {
            return Err(PolicyError::NoRobot);
        }
        let mut robots: Vec<Robot> = Vec::new();
        for r in self.robot {
            if !valid_name(&r.name) {
                return Err(PolicyError::BadName {
                    what: "robot",
                    name: r.name,
                });
            }
            if robots.iter().any(|o| o.name == r.name) {
                return Err(PolicyError::DuplicateRobot { name: r.name });
            }
            let mut arms = Vec::new();
            for a in r
                .arms
                .unwrap_or_else(|| BAXTER_ARMS.iter().map(|s| s.as_str().to_owned()).collect())
            {
                let Some(side) = arm_of(&a) else {
                    return Err(PolicyError::NotABaxterArm {
                        robot: r.name,
                        arm: a,
                    });
                };
                if arms.contains(&side) {
                    return Err(PolicyError::DuplicateArm {
                        robot: r.name,
                        arm: a,
                    });
                }
                arms.push(side);
            }
            robots.push(Robot {
                name: r.name,
                arms,
                identity_key_file: r.identity_key_file,
            });
        }
        let mut operators: Vec<Operator> = Vec::new();
        for o in self.operator {
            if !valid_name(&o.name) {
                return Err(PolicyError::BadName {
                    what: "operator",
                    name: o.name,
                });
            }
            if operators.iter().any(|p| p.name == o.name) {
                return Err(PolicyError::DuplicateOperator { name: o.name });
            }
            if o.command.is_empty() && o.watch.is_empty() {
                return Err(PolicyError::NoGrant { operator: o.name });
            }
            let mut command = BTreeSet::new();
            for g in &o.command {
                command.extend(resolve(&robots, &o.name, g)?);
            }
            let mut watch = BTreeSet::new();
            for g in &o.watch {
                watch.extend(resolve(&robots, &o.name, g)?);
            }
            let watch = watch.difference(&command).cloned().collect();
            let key = match o.key {
                Some(line) => {
                    let (public, _) = teleop_protocol::auth::files::parse_public_key(&line, "key")
                        .map_err(|e| PolicyError::BadKey {
                            operator: o.name.clone(),
                            problem: e.to_string(),
                        })?;
                    if let Some(first) = operators.iter().find(|p| {
                        p.key.as_deref().is_some_and(|k| {
                            teleop_protocol::auth::files::parse_public_key(k, "key")
                                .is_ok_and(|(other, _)| other == public)
                        })
                    }) {
                        return Err(PolicyError::SharedKey {
                            first: first.name.clone(),
                            second: o.name,
                        });
                    }
                    Some(line)
                }
                None => {
                    if let Some((robot, arm)) = command.iter().next() {
                        return Err(PolicyError::MissingKey {
                            operator: o.name,
                            arm: format!("{robot}/{arm}"),
                        });
                    }
                    None
                }
            };
            operators.push(Operator {
                name: o.name,
                key,
                command,
                watch,
            });
        }
        let policy = Policy {
            router: self.router,
            listen: self.listen,
            cert_dir: self.cert_dir,
            robots,
            operators,
        };
        for r in &policy.robots {
            for &arm in &r.arms {
                if policy.commanders(&r.name, arm).is_empty() {
                    return Err(PolicyError::Uncommanded {
                        robot: r.name.clone(),
                        arm: arm.as_str().to_owned(),
                    });
                }
            }
        }
        Ok(policy)
    }
}

/// The arms a grant (`robot` or `robot/arm`) names.
fn resolve(
    robots: &[Robot],
    operator: &str,
    grant: &str,
) -> Result<Vec<(String, Arm)>, PolicyError> {
    let (robot_name, arm) = match grant.split_once('/') {
        Some((r, a)) => (r, Some(a)),
        None => (grant, None),
    };
    if !valid_name(robot_name) || arm.is_some_and(|a| !valid_name(a)) {
        return Err(PolicyError::BadGrant {
            operator: operator.to_owned(),
            grant: grant.to_owned(),
        });
    }
    let Some(robot) = robots.iter().find(|r| r.name == robot_name) else {
        return Err(PolicyError::UnknownRobot {
            operator: operator.to_owned(),
            grant: grant.to_owned(),
            robot: robot_name.to_owned(),
        });
    };
    match arm {
        None => Ok(robot
            .arms
            .iter()
            .map(|&a| (robot.name.clone(), a))
            .collect()),
        Some(a) => match arm_of(a).filter(|s| robot.arms.contains(s)) {
            Some(side) => Ok(vec![(robot.name.clone(), side)]),
            None => Err(PolicyError::UnknownArm {
                operator: operator.to_owned(),
                grant: grant.to_owned(),
                robot: robot.name.clone(),
                arm: a.to_owned(),
                arms: robot
                    .arms
                    .iter()
                    .map(|s| s.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        },
    }
}

#[cfg(test)]
mod tests;
