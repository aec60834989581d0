//! Why a peer cannot be reached: what the programs say instead of "no answer".
//!
//! zenoh keeps retrying an endpoint it cannot connect to and reports why only in its own
//! debug log, so a master whose slave is not there could only say that nobody answered.
//! The causes a user can act on are found here, each by the check that is reliable for it:
//!
//! - **Files** the configuration names (the certificates and keys of `transport/link/tls`,
//!   which QUIC and TLS read) are checked before the session opens ([`check_tls_files`]):
//!   a missing or unreadable one never starts working by waiting, so it is an error at once,
//!   naming the key and the file.
//! - **Endpoints** are probed from outside zenoh ([`probe`]): the name is resolved, and a TCP
//!   endpoint is connected to (refused, unreachable, timed out, or something listens); a
//!   UDP-based one (QUIC) gets one datagram, and a refusal (ICMP port unreachable, which a
//!   host without a listener sends on a LAN and on loopback) says nothing listens there.
//! - **Slaves** present on the network under any robot, arm or protocol version are listed
//!   from their liveliness tokens ([`Link::slaves_seen`]), so a master configured for the
//!   wrong arm or robot is told which ones exist.
//!
//! Every probe runs within a budget given by the caller: a diagnosis must not delay an exit.

use super::transports::{endpoints, EndpointUse};
use super::{Link, LinkError};
use std::fmt;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::time::Duration;

/// The keys of `transport/link/tls` that name files (QUIC and TLS read them).
pub const TLS_FILE_KEYS: [&str; 5] = [
    "root_ca_certificate",
    "connect_private_key",
    "connect_certificate",
    "listen_private_key",
    "listen_certificate",
];

/// A file of `transport/link/tls` that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("transport/link/tls/{key} names {}, which cannot be read: {reason}", .path.display())]
pub struct TlsFileError {
    /// The key (`root_ca_certificate`, …).
    pub key: &'static str,
    /// The file it names.
    pub path: PathBuf,
    /// The OS's reason (`No such file or directory`, `Permission denied`).
    pub reason: String,
}

/// Checks that every file `transport/link/tls` names can be opened for reading, when the
/// configuration connects to or listens on a `quic/` or `tls/` endpoint (other transports
/// never read them).
pub fn check_tls_files(config: &zenoh::Config) -> Result<(), TlsFileError> {
    let secured = [EndpointUse::Connect, EndpointUse::Listen]
        .into_iter()
        .flat_map(|u| endpoints(config, u))
        .any(|e| matches!(protocol_of(&e).as_str(), "quic" | "tls"));
    if !secured {
        return Ok(());
    }
    for key in TLS_FILE_KEYS {
        let Ok(json) = config.get_json(&format!("transport/link/tls/{key}")) else {
            continue;
        };
        let Ok(serde_json::Value::String(path)) = serde_json::from_str(&json) else {
            continue;
        };
        let path = PathBuf::from(path);
        if let Err(e) = std::fs::File::open(&path).and_then(|f| f.metadata()) {
            return Err(TlsFileError {
                key,
                path,
                reason: io_reason(&e),
            });
        }
        if path.is_dir() {
            return Err(TlsFileError {
                key,
                path,
                reason: "it is a folder".to_owned(),
            });
        }
    }
    Ok(())
}

/// What a probe of one endpoint found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reach {
    /// The endpoint could not be parsed as `proto/host:port`.
    Unparsable,
    /// The host name did not resolve.
    NotResolved {
        /// The resolver's message.
        reason: String,
    },
    /// The host refused the connection: nothing listens on that port.
    Refused,
    /// The connection failed for another reason (unreachable network, timeout).
    Failed {
        /// The OS's message.
        reason: String,
    },
    /// Something accepts TCP connections there.
    Listening,
    /// A UDP datagram drew no refusal (a QUIC listener, or a host that drops datagrams
    /// silently: UDP cannot tell them apart).
    NoRefusal,
    /// This transport is not probed (only its name was resolved, if any).
    NotProbed,
    /// The probe did not finish within its budget.
    Unfinished,
}

impl fmt::Display for Reach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reach::Unparsable => write!(f, "not an endpoint of the form proto/host:port"),
            Reach::NotResolved { reason } => write!(f, "name not resolved ({reason})"),
            Reach::Refused => write!(f, "connection refused (nothing listens on that port)"),
            Reach::Failed { reason } => write!(f, "cannot connect ({reason})"),
            Reach::Listening => write!(f, "something listens there"),
            Reach::NoRefusal => write!(f, "no refusal to a UDP datagram"),
            Reach::NotProbed => write!(f, "not probed"),
            Reach::Unfinished => write!(f, "no answer within the probe's time"),
        }
    }
}

/// The protocol of an endpoint (`tcp` of `tcp/host:port`), lower case.
pub fn protocol_of(endpoint: &str) -> String {
    endpoint
        .split_once('/')
        .map_or(String::new(), |(p, _)| p.trim().to_ascii_lowercase())
}

/// `host:port` of `proto/host:port?metadata#config`.
fn address_of(endpoint: &str) -> Option<&str> {
    let (_, rest) = endpoint.split_once('/')?;
    let end = rest.find(['?', '#']).unwrap_or(rest.len());
    let address = rest[..end].trim();
    (!address.is_empty()).then_some(address)
}

fn io_reason(e: &std::io::Error) -> String {
    // `No such file or directory (os error 2)` → without the code.
    let s = e.to_string();
    match s.find(" (os error") {
        Some(i) => s[..i].to_owned(),
        None => s,
    }
}

/// Probes `endpoint` (blocking; at most about `budget` per address).
fn probe_blocking(endpoint: &str, budget: Duration) -> Reach {
    let proto = protocol_of(endpoint);
    let Some(address) = address_of(endpoint) else {
        return Reach::Unparsable;
    };
    if !matches!(proto.as_str(), "tcp" | "tls" | "quic" | "udp") {
        return Reach::NotProbed;
    }
    let addrs: Vec<SocketAddr> = match address.to_socket_addrs() {
        Ok(a) => a.collect(),
        Err(e) => {
            return Reach::NotResolved {
                reason: io_reason(&e),
            }
        }
    };
    if addrs.is_empty() {
        return Reach::NotResolved {
            reason: "no address".to_owned(),
        };
    }
    let mut found = Reach::Unfinished;
    for addr in addrs {
        let r = if matches!(proto.as_str(), "tcp" | "tls") {
            match TcpStream::connect_timeout(&addr, budget) {
                Ok(_) => Reach::Listening,
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Reach::Refused,
                Err(e) => Reach::Failed {
                    reason: io_reason(&e),
                },
            }
        } else {
            probe_udp(addr, budget)
        };
        // The first address that shows a listener decides; otherwise the last one's.
        if matches!(r, Reach::Listening | Reach::NoRefusal) {
            return r;
        }
        found = r;
    }
    found
}

/// One datagram to `addr` from a connected socket: a refusal comes back as
/// `ECONNREFUSED` on the next receive.
fn probe_udp(addr: SocketAddr, budget: Duration) -> Reach {
    let local: SocketAddr = if addr.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let socket = match UdpSocket::bind(local).and_then(|s| s.connect(addr).map(|()| s)) {
        Ok(s) => s,
        Err(e) => {
            return Reach::Failed {
                reason: io_reason(&e),
            }
        }
    };
    let _ = socket.set_read_timeout(Some(budget.max(Duration::from_millis(1))));
    if let Err(e) = socket.send(&[0]) {
        return Reach::Failed {
            reason: io_reason(&e),
        };
    }
    let mut buf = [0u8; 64];
    match socket.recv(&mut buf) {
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Reach::Refused,
        _ => Reach::NoRefusal,
    }
}

/// Probes `endpoint` within `budget` (resolution included; the probe runs on a thread of its
/// own, so a resolver that hangs costs the caller no more than the budget).
pub async fn probe(endpoint: &str, budget: Duration) -> Reach {
    let (tx, rx) = tokio::sync::oneshot::channel();
    let ep = endpoint.to_owned();
    let spawned = std::thread::Builder::new()
        .name("endpoint-probe".into())
        .spawn(move || {
            let _ = tx.send(probe_blocking(&ep, budget));
        });
    if spawned.is_err() {
        return Reach::NotProbed;
    }
    match tokio::time::timeout(budget, rx).await {
        Ok(Ok(r)) => r,
        _ => Reach::Unfinished,
    }
}

/// A slave's liveliness token seen on the network.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct SlaveSeen {
    /// Protocol version of its key space (`6` of `teleop/v6/…`).
    pub version: String,
    /// Robot name.
    pub robot: String,
    /// Arm.
    pub arm: String,
}

impl fmt::Display for SlaveSeen {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}/{} (protocol v{})",
            self.robot, self.arm, self.version
        )
    }
}

impl SlaveSeen {
    /// The slave of a token key `teleop/v<version>/<robot>/<arm>/alive/slave`.
    pub fn from_key(key: &str) -> Option<SlaveSeen> {
        let parts: Vec<&str> = key.split('/').collect();
        match parts.as_slice() {
            ["teleop", v, robot, arm, "alive", "slave"] => Some(SlaveSeen {
                version: v.strip_prefix('v').unwrap_or(v).to_owned(),
                robot: (*robot).to_owned(),
                arm: (*arm).to_owned(),
            }),
            _ => None,
        }
    }
}

impl Link {
    /// Every slave whose liveliness token answers within `budget`, under any robot, arm or
    /// protocol version, sorted (the LAN slave's access rules let this query through to a
    /// master they admit: the token's key is one they allow).
    pub async fn slaves_seen(&self, budget: Duration) -> Result<Vec<SlaveSeen>, LinkError> {
        let mut seen = self.tokens_seen("teleop/*/*/*/alive/slave", budget).await?;
        seen.sort();
        seen.dedup();
        Ok(seen)
    }

    async fn tokens_seen(&self, key: &str, budget: Duration) -> Result<Vec<SlaveSeen>, LinkError> {
        let replies = self
            .session()
            .liveliness()
            .get(key)
            .timeout(budget)
            .await
            .map_err(|e| LinkError::Declare {
                what: "liveliness query",
                key: key.to_owned(),
                reason: super::zenoh_reason(e),
            })?;
        let mut seen = Vec::new();
        let collect = async {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    if let Some(s) = SlaveSeen::from_key(sample.key_expr().as_str()) {
                        seen.push(s);
                    }
                }
            }
        };
        let _ = tokio::time::timeout(budget, collect).await;
        Ok(seen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(json5: &str) -> zenoh::Config {
        zenoh::Config::from_json5(json5).unwrap_or_else(|e| panic!("{e}\n{json5}"))
    }

    #[test]
    fn a_missing_certificate_is_named_by_key_and_file_only_where_quic_or_tls_reads_it() {
        let dir = std::env::temp_dir().join(format!("teleop-reach-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ca = dir.join("ca.pem");
        std::fs::write(&ca, "not checked here").unwrap();
        let missing = dir.join("master-key.pem");
        let json5 = |proto: &str| {
            format!(
                r#"{{ connect: {{ endpoints: ["{proto}/127.0.0.1:7447"] }},
                   transport: {{ link: {{ tls: {{ root_ca_certificate: "{}",
                     connect_private_key: "{}" }} }} }} }}"#,
                ca.display(),
                missing.display()
            )
        };
        let err = check_tls_files(&config(&json5("quic"))).unwrap_err();
        assert_eq!(err.key, "connect_private_key");
        assert_eq!(err.path, missing);
        assert!(
            err.to_string().contains("No such file or directory"),
            "{err}"
        );
        // TCP never reads the block.
        check_tls_files(&config(&json5("tcp"))).unwrap();
        // A folder opens on Linux, but is no certificate.
        std::fs::create_dir(&missing).unwrap();
        let err = check_tls_files(&config(&json5("quic"))).unwrap_err();
        assert_eq!(err.reason, "it is a folder", "{err}");
        std::fs::remove_dir(&missing).unwrap();
        std::fs::write(&missing, "key").unwrap();
        check_tls_files(&config(&json5("quic"))).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn endpoints_are_split_into_protocol_and_address() {
        assert_eq!(protocol_of("QUIC/host:1"), "quic");
        assert_eq!(address_of("tcp/[::1]:7447?x=1#y"), Some("[::1]:7447"));
        assert_eq!(address_of("tcp/"), None);
        assert_eq!(
            probe_blocking("nonsense", Duration::from_millis(10)),
            Reach::Unparsable
        );
    }

    #[test]
    fn a_closed_tcp_port_is_refused_and_an_open_one_listens() {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = l.local_addr().unwrap().port();
        let budget = Duration::from_millis(500);
        assert_eq!(
            probe_blocking(&format!("tcp/127.0.0.1:{port}"), budget),
            Reach::Listening
        );
        drop(l);
        assert_eq!(
            probe_blocking(&format!("tcp/127.0.0.1:{port}"), budget),
            Reach::Refused
        );
        // Loopback answers a datagram to a closed port with port unreachable.
        let u = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let uport = u.local_addr().unwrap().port();
        assert_eq!(
            probe_blocking(&format!("quic/127.0.0.1:{uport}"), budget),
            Reach::NoRefusal
        );
        drop(u);
        assert_eq!(
            probe_blocking(&format!("quic/127.0.0.1:{uport}"), budget),
            Reach::Refused
        );
    }

    #[test]
    fn a_slave_token_names_robot_arm_and_version() {
        assert_eq!(
            SlaveSeen::from_key("teleop/v6/baxter/right/alive/slave")
                .unwrap()
                .to_string(),
            "baxter/right (protocol v6)"
        );
        assert_eq!(
            SlaveSeen::from_key("teleop/v6/baxter/right/alive/master/x"),
            None
        );
    }
}
