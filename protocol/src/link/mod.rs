//! The Zenoh binding: sessions, typed publishers and subscribers, handshake, liveliness.
//!
//! Why it looks like this:
//! - Control messages go out **express, `RealTime` priority, `Drop` congestion control**: a
//!   late control message is worthless and a queued one is dangerous.
//! - Incoming messages are decoded in zenoh's callback and **only stored** into a lock-free
//!   [`Mailbox`](crate::mailbox::Mailbox); a 1 kHz loop reads the newest one without waiting.
//!   Undecodable payloads are counted and logged at most once a second, never a panic.
//! - The **handshake** is a zenoh query on the `hello` key: the master sends a
//!   [`Hello`](crate::Hello), the slave answers with a [`Welcome`](crate::Welcome) in its own
//!   protocol version, so a version mismatch is a typed error naming both versions.
//! - **Liveliness tokens** announce each side; the watcher reports the peer's appearance and
//!   loss (a clean close is seen at once, a crash after the link lease).
//! - A **`tls/` endpoint** gets a warning when the session opens ([`transports`]): zenoh
//!   1.10's TLS link is unsound under load (zenoh issue #2557); `quic/` with the same
//!   certificates is the fix.
//! - A **missing certificate or key** is an error when the session opens, naming the file,
//!   and an unreachable endpoint is probed for its cause ([`reach`]).
//! - Warnings a peer can cause once per message (a busy or malformed hello, an undecodable
//!   payload, a malformed probe, a master token) are written at most once a second per
//!   kind, with the count ([`crate::throttle`]); the counters count every one.
//!
//! ```no_run
//! # async fn demo() -> Result<(), Box<dyn std::error::Error>> {
//! use teleop_protocol::link::{Link, LinkConfig};
//! use teleop_protocol::{keys::KeySpace, Command, Role};
//! let keys = KeySpace::new("baxter", "left")?;
//! let link = Link::open(&LinkConfig::for_role(Role::Master)).await?;
//! let slave = link.watch_peer(&keys, Role::Slave).await?;
//! let states = link.subscribe::<teleop_protocol::State>(&keys.state()).await?;
//! let commands = link.publisher::<Command>(&keys.cmd()).await?;
//! commands.put(&Command::default())?;
//! if let Some(latest) = states.latest() { println!("{:?} at {}", latest.msg.mode, latest.recv_ns); }
//! # let _ = slave; Ok(()) }
//! ```

pub mod bench;
mod handshake;
mod liveliness;
pub mod logging;
mod probe;
mod pubsub;
pub mod reach;
pub mod transports;

pub use handshake::{
    Admission, Agree, GrantAll, GrantEach, Granted, HandshakeError, HandshakeEvent,
    HandshakeServer, SessionGate, HELLO_ATTEMPT, HELLO_ATTEMPT_MAX,
};
pub use liveliness::{AliveToken, MasterWatcher, PeerPresence, PeerWatcher, TokenLosses};
pub use probe::ProbeResponder;
pub use pubsub::{Received, SubscriberCounts, Subscription, TypedPublisher, TypedSubscriber};

use crate::common::Role;
use crate::keys::KeyError;
use std::path::PathBuf;

/// The TCP port a slave listens on by default (and a master connects to).
pub const DEFAULT_PORT: u16 = 7447;

/// Zenoh's node mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SessionMode {
    /// Peer-to-peer (the default: master and slave connect directly).
    Peer,
    /// Client of a router (WAN deployments).
    Client,
    /// A router.
    Router,
}

impl SessionMode {
    fn as_str(self) -> &'static str {
        match self {
            SessionMode::Peer => "peer",
            SessionMode::Client => "client",
            SessionMode::Router => "router",
        }
    }
}

/// How to open a session: from a zenoh JSON5 file, from flags, or both (flags win).
///
/// Without a file the embedded default is a peer with multicast scouting and gossip off and only the
/// endpoints given here. [`LinkConfig::for_role`] gives the loopback defaults: the slave
/// listens on `tcp/127.0.0.1:7447`, the master connects there.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkConfig {
    /// A zenoh JSON5 configuration file used as the base, if any.
    pub config_file: Option<PathBuf>,
    /// The mode; `None` keeps the file's (or peer without a file).
    pub mode: Option<SessionMode>,
    /// Endpoints to connect to (`tcp/host:port`, `quic/...`); empty keeps the file's.
    pub connect: Vec<String>,
    /// Endpoints to listen on; empty keeps the file's.
    pub listen: Vec<String>,
    /// Multicast scouting; `None` keeps the file's (off without a file).
    pub multicast_scouting: Option<bool>,
    /// Link lease in milliseconds (how fast a crashed peer is declared lost); `None` keeps
    /// the file's (zenoh's default is 10 s).
    pub lease_ms: Option<u64>,
}

impl LinkConfig {
    /// The loopback default of a role: a slave listens on `tcp/127.0.0.1:7447`, a master
    /// connects to it.
    pub fn for_role(role: Role) -> LinkConfig {
        let endpoint = format!("tcp/127.0.0.1:{DEFAULT_PORT}");
        match role {
            Role::Slave => LinkConfig {
                listen: vec![endpoint],
                ..LinkConfig::default()
            },
            Role::Master => LinkConfig {
                connect: vec![endpoint],
                ..LinkConfig::default()
            },
        }
    }

    /// What a program's command-line link options say: a zenoh file, a mode (`client`, or
    /// anything else: peer), endpoints to connect to and to listen on. Without a file, the
    /// endpoints not given are `role`'s loopback default ([`LinkConfig::for_role`]).
    pub fn from_options(
        config_file: Option<PathBuf>,
        mode: Option<&str>,
        mut connect: Vec<String>,
        mut listen: Vec<String>,
        role: Role,
    ) -> LinkConfig {
        if config_file.is_none() {
            let default = LinkConfig::for_role(role);
            if connect.is_empty() {
                connect = default.connect;
            }
            if listen.is_empty() {
                listen = default.listen;
            }
        }
        LinkConfig {
            config_file,
            mode: mode.map(|m| match m {
                "client" => SessionMode::Client,
                _ => SessionMode::Peer,
            }),
            connect,
            listen,
            multicast_scouting: None,
            lease_ms: None,
        }
    }

    /// The zenoh configuration this describes.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, LinkError> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| LinkError::ConfigFile {
                path: path.clone(),
                reason: zenoh_reason(e),
            })?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", "\"peer\"".to_owned())?;
                set(&mut c, "scouting/multicast/enabled", "false".to_owned())?;
                // Gossip would tell each peer the others' locators and let it connect to them
                // directly: around a link emulator, a firewall or a router path chosen on
                // purpose. Peers connect only where they are told to.
                set(&mut c, "scouting/gossip/enabled", "false".to_owned())?;
                set(&mut c, "listen/endpoints", "[]".to_owned())?;
                c
            }
        };
        if let Some(mode) = self.mode {
            set(&mut config, "mode", format!("\"{}\"", mode.as_str()))?;
        }
        if let Some(on) = self.multicast_scouting {
            set(&mut config, "scouting/multicast/enabled", on.to_string())?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", json_list(&self.listen))?;
        }
        if let Some(ms) = self.lease_ms {
            set(&mut config, "transport/link/tx/lease", ms.to_string())?;
        }
        Ok(config)
    }
}

/// zenoh's message of `e` without the source locations it appends (` at
/// /…/zenoh-link-tcp-1.10.2/src/unicast.rs:338.`): they name a file of zenoh's on the
/// machine that built the program, which tells a user nothing.
pub fn zenoh_reason(e: impl std::fmt::Display) -> String {
    let text = e.to_string();
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while let Some(i) = rest.find(" at ") {
        let after = &rest[i + 4..];
        let end = after.find(char::is_whitespace).unwrap_or(after.len());
        let token = after[..end].trim_end_matches(['.', ']', ',']);
        let is_location = token
            .rsplit_once(':')
            .is_some_and(|(file, line)| file.ends_with(".rs") && line.parse::<u32>().is_ok());
        if is_location {
            out.push_str(&rest[..i]);
            // Keep what closed the message (`]`), drop the location and its full stop.
            let consumed = &after[..end];
            let kept: String = consumed[token.len()..]
                .chars()
                .filter(|c| *c == ']')
                .collect();
            out.push_str(&kept);
            rest = &after[end..];
        } else {
            out.push_str(&rest[..i + 4]);
            rest = after;
        }
    }
    out.push_str(rest);
    out
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".to_owned())
}

fn set(config: &mut zenoh::Config, key: &'static str, value: String) -> Result<(), LinkError> {
    config
        .insert_json5(key, &value)
        .map_err(|e| LinkError::ConfigValue {
            key,
            value,
            reason: zenoh_reason(e),
        })
}

/// Why the link could not do what was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The zenoh configuration file could not be read or parsed.
    #[error("cannot load zenoh config file {}: {reason}", .path.display())]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// Zenoh's message.
        reason: String,
    },
    /// A setting was refused by zenoh.
    #[error("invalid zenoh setting `{key}` = {value}: {reason}")]
    ConfigValue {
        /// The configuration key.
        key: &'static str,
        /// The JSON5 value.
        value: String,
        /// Zenoh's message.
        reason: String,
    },
    /// The session could not be opened (e.g. a listen port in use).
    #[error("cannot open the zenoh session: {reason}")]
    Open {
        /// Zenoh's message.
        reason: String,
    },
    /// A publisher, subscriber, queryable or token could not be declared.
    #[error("cannot declare a {what} on `{key}`: {reason}")]
    Declare {
        /// What was declared.
        what: &'static str,
        /// The key expression.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
    /// A message could not be sent.
    #[error("cannot publish on `{key}`: {reason}")]
    Publish {
        /// The key expression.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
    /// The async runtime could not be started.
    #[error("cannot start the async runtime: {reason}")]
    Runtime {
        /// The OS error.
        reason: String,
    },
    /// The session did not close cleanly.
    #[error("cannot close the zenoh session: {reason}")]
    Close {
        /// Zenoh's message.
        reason: String,
    },
    /// A certificate or key file the configuration names cannot be read.
    #[error(transparent)]
    TlsFile(#[from] reach::TlsFileError),
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] crate::codec::EncodeError),
    /// A robot or arm name is not usable in a key.
    #[error(transparent)]
    Key(#[from] KeyError),
}

/// An open zenoh session with the protocol's typed operations.
#[derive(Debug, Clone)]
pub struct Link {
    session: zenoh::Session,
    extra_welcomes: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// The warning for each of them, at most once a second (another peer decides how many).
    extra_welcome_log: std::sync::Arc<crate::throttle::LogThrottle>,
}

impl Link {
    /// Opens a session (needs a tokio multi-thread runtime).
    pub async fn open(config: &LinkConfig) -> Result<Link, LinkError> {
        let zconfig = config.to_zenoh()?;
        transports::warn_about_tls(&zconfig);
        // zenoh would retry a link whose certificate is missing forever, saying why only at
        // debug: a file that is not there now will not appear by waiting.
        reach::check_tls_files(&zconfig)?;
        let session = zenoh::open(zconfig).await.map_err(|e| LinkError::Open {
            reason: zenoh_reason(e),
        })?;
        tracing::debug!(zid = %session.zid(), "zenoh session open");
        Ok(Link {
            session,
            extra_welcomes: Default::default(),
            extra_welcome_log: Default::default(),
        })
    }

    /// This session's zenoh id, as zenoh prints it (the master's hello carries it).
    pub fn zid(&self) -> String {
        self.session.zid().to_string()
    }

    /// Answers to this side's hellos beyond the first of each (another peer answering on
    /// `hello`), ignored.
    pub fn extra_welcomes(&self) -> u64 {
        self.extra_welcomes
            .load(std::sync::atomic::Ordering::Acquire)
    }

    /// The underlying session, for what this module does not wrap.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// How many peers or routers this session is connected to.
    pub async fn connected_peers(&self) -> usize {
        let peers = self.session.info().peers_zid().await.count();
        let routers = self.session.info().routers_zid().await.count();
        peers + routers
    }

    /// Closes the session: the peer sees this side's liveliness token vanish at once.
    pub async fn close(&self) -> Result<(), LinkError> {
        self.session.close().await.map_err(|e| LinkError::Close {
            reason: zenoh_reason(e),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(config: &zenoh::Config, key: &str) -> String {
        config.get_json(key).unwrap()
    }

    #[test]
    fn the_embedded_default_is_a_peer_without_multicast() {
        let c = LinkConfig::default().to_zenoh().unwrap();
        assert_eq!(get(&c, "mode"), "\"peer\"");
        assert_eq!(get(&c, "scouting/multicast/enabled"), "false");
        let slave = LinkConfig::for_role(Role::Slave).to_zenoh().unwrap();
        assert!(get(&slave, "listen/endpoints").contains("tcp/127.0.0.1:7447"));
        let master = LinkConfig::for_role(Role::Master).to_zenoh().unwrap();
        assert!(get(&master, "connect/endpoints").contains("tcp/127.0.0.1:7447"));
    }

    #[test]
    fn command_line_options_fall_back_to_the_roles_loopback_default_only_without_a_file() {
        let bare = LinkConfig::from_options(None, None, vec![], vec![], Role::Master);
        assert_eq!(bare.connect, LinkConfig::for_role(Role::Master).connect);
        assert!(bare.listen.is_empty() && bare.mode.is_none());
        let given = LinkConfig::from_options(
            None,
            Some("client"),
            vec!["tcp/10.0.0.2:7447".into()],
            vec![],
            Role::Master,
        );
        assert_eq!(given.connect, ["tcp/10.0.0.2:7447"]);
        assert_eq!(given.mode, Some(SessionMode::Client));
        let filed = LinkConfig::from_options(
            Some("deploy.json5".into()),
            Some("peer"),
            vec![],
            vec![],
            Role::Master,
        );
        assert!(filed.connect.is_empty(), "the file's endpoints stay");
        assert_eq!(filed.mode, Some(SessionMode::Peer));
        let slave = LinkConfig::from_options(None, None, vec![], vec![], Role::Slave);
        assert_eq!(slave.listen, LinkConfig::for_role(Role::Slave).listen);
    }

    #[test]
    fn a_file_is_the_base_and_flags_win() {
        let path = std::env::temp_dir().join(format!("teleop-link-{}.json5", std::process::id()));
        std::fs::write(
            &path,
            r#"{ mode: "client", connect: { endpoints: ["tcp/10.0.0.1:7447"] },
                 scouting: { multicast: { enabled: false } } }"#,
        )
        .unwrap();
        let from_file = LinkConfig {
            config_file: Some(path.clone()),
            ..LinkConfig::default()
        }
        .to_zenoh()
        .unwrap();
        assert_eq!(get(&from_file, "mode"), "\"client\"");
        assert!(get(&from_file, "connect/endpoints").contains("10.0.0.1"));
        let overridden = LinkConfig {
            config_file: Some(path.clone()),
            mode: Some(SessionMode::Peer),
            connect: vec!["tcp/127.0.0.1:9000".into()],
            lease_ms: Some(1_000),
            ..LinkConfig::default()
        }
        .to_zenoh()
        .unwrap();
        assert_eq!(get(&overridden, "mode"), "\"peer\"");
        assert!(get(&overridden, "connect/endpoints").contains("127.0.0.1:9000"));
        assert_eq!(get(&overridden, "transport/link/tx/lease"), "1000");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn zenohs_source_locations_are_left_out_of_its_messages() {
        let zenoh = "Can not create a new TCP listener bound to tcp/127.0.0.1:17555: \
                     [127.0.0.1:17555: Address already in use (os error 98) at \
                     /home/u/.cargo/registry/src/x/zenoh-link-commons-1.10.2/src/tcp.rs:61.] \
                     at /home/u/.cargo/registry/src/x/zenoh-link-tcp-1.10.2/src/unicast.rs:338.";
        assert_eq!(
            zenoh_reason(zenoh),
            "Can not create a new TCP listener bound to tcp/127.0.0.1:17555: \
             [127.0.0.1:17555: Address already in use (os error 98)]"
        );
        assert_eq!(zenoh_reason("look at me"), "look at me");
    }

    #[test]
    fn bad_files_and_values_are_named() {
        let missing = LinkConfig {
            config_file: Some("/nonexistent/teleop.json5".into()),
            ..LinkConfig::default()
        };
        assert!(matches!(
            missing.to_zenoh(),
            Err(LinkError::ConfigFile { .. })
        ));
        let bad_endpoint = LinkConfig {
            listen: vec!["not an endpoint".into()],
            ..LinkConfig::default()
        };
        let err = bad_endpoint.to_zenoh().unwrap_err();
        assert!(
            matches!(
                err,
                LinkError::ConfigValue {
                    key: "listen/endpoints",
                    ..
                }
            ),
            "{err:?}"
        );
    }
}
