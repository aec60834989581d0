//! Why no slave answered the handshake: the endpoints the master tried and what each one
//! did, and the slaves it saw on the network when none is the one it was configured for.
//!
//! "No answer" has causes a user fixes in different places (the slave is not running, the
//! host name is wrong, the arm is wrong, the certificate is refused), and zenoh names none of
//! them outside its debug log. The master logs this diagnosis at `info` when its first
//! handshake goes unanswered and makes it its error when it gives up
//! ([`crate::net::NetError::NoSlave`]). Each check runs within [`DIAGNOSIS_BUDGET`], so
//! the master still exits within a second of its `--connect-timeout`.

use std::fmt;
use std::time::Duration;

use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::reach::{self, Reach, SlaveSeen};
use teleop_protocol::link::transports::{endpoints, EndpointUse};
use teleop_protocol::link::{Link, LinkConfig};

/// How long the probes of one diagnosis may take together (they run in parallel): short
/// enough to keep the exit within a second of the timeout, long enough for a LAN's TCP
/// handshake and a local resolver.
pub const DIAGNOSIS_BUDGET: Duration = Duration::from_millis(400);

/// One endpoint and what probing it found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EndpointReport {
    /// The endpoint as configured (`tcp/host:port`).
    pub endpoint: String,
    /// What the probe found.
    pub reach: Reach,
}

/// What the master knows of why its slave did not answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnosis {
    /// The robot and arm the master looks for.
    pub wanted: String,
    /// zenoh peers and routers this session is connected to.
    pub connected: usize,
    /// The endpoints it connects to, probed.
    pub endpoints: Vec<EndpointReport>,
    /// Slaves seen on the network (any robot, arm or protocol version).
    pub slaves: Vec<SlaveSeen>,
}

impl Diagnosis {
    /// Probes the endpoints of `config` and asks `link` for the slaves present.
    pub async fn run(link: &Link, config: &LinkConfig, keys: &KeySpace) -> Diagnosis {
        let connect = config
            .to_zenoh()
            .map(|c| endpoints(&c, EndpointUse::Connect))
            .unwrap_or_default();
        // Each probe on a task of its own, so that they take one budget together.
        let probes: Vec<_> = connect
            .iter()
            .map(|e| {
                let e = e.clone();
                tokio::spawn(async move { reach::probe(&e, DIAGNOSIS_BUDGET).await })
            })
            .collect();
        let probes = async {
            let mut out = Vec::with_capacity(probes.len());
            for p in probes {
                out.push(p.await.unwrap_or(Reach::NotProbed));
            }
            out
        };
        let (reaches, slaves, connected) = tokio::join!(
            probes,
            link.slaves_seen(DIAGNOSIS_BUDGET),
            link.connected_peers()
        );
        Diagnosis {
            wanted: format!(
                "{}/{} (protocol v{})",
                keys.robot(),
                keys.arm(),
                teleop_protocol::PROTOCOL_VERSION
            ),
            connected,
            endpoints: connect
                .into_iter()
                .zip(reaches)
                .map(|(endpoint, reach)| EndpointReport { endpoint, reach })
                .collect(),
            slaves: slaves.unwrap_or_default(),
        }
    }
}

impl fmt::Display for Diagnosis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.slaves.is_empty() {
            let seen: Vec<String> = self.slaves.iter().map(|s| s.to_string()).collect();
            return write!(
                f,
                "no slave for {} on the network; slaves seen: {} (the master's `[link] robot` and `arm` \
                 must match the slave's robot and `--side`, and both the same version)",
                self.wanted,
                seen.join(", ")
            );
        }
        if self.connected > 0 {
            return write!(
                f,
                "connected to {} zenoh peer(s), but none declares a slave for {} (a router \
                 with no slave behind it, or access rules that do not admit this master's \
                 certificate)",
                self.connected, self.wanted
            );
        }
        if self.endpoints.is_empty() {
            return write!(
                f,
                "not connected to any zenoh peer, and no endpoint to connect to is configured"
            );
        }
        let each: Vec<String> = self
            .endpoints
            .iter()
            .map(|e| {
                let why = match (&e.reach, reach::protocol_of(&e.endpoint).as_str()) {
                    (Reach::Listening, "tcp") => {
                        "something listens there, but no zenoh session opened (not a zenoh \
                         peer?)"
                            .to_owned()
                    }
                    (Reach::Listening | Reach::NoRefusal, "tls" | "quic") => format!(
                        "{}, but no session opened: the TLS handshake failed (check the \
                         certificates: the peer's CA, this master's certificate and key)",
                        e.reach
                    ),
                    (r, _) => r.to_string(),
                };
                format!("{}: {why}", e.endpoint)
            })
            .collect();
        write!(f, "not connected: {}", each.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diagnosis(connected: usize, endpoints: &[(&str, Reach)], slaves: &[&str]) -> Diagnosis {
        Diagnosis {
            wanted: "baxter/left (protocol v6)".into(),
            connected,
            endpoints: endpoints
                .iter()
                .map(|(e, r)| EndpointReport {
                    endpoint: (*e).into(),
                    reach: r.clone(),
                })
                .collect(),
            slaves: slaves
                .iter()
                .map(|k| SlaveSeen::from_key(k).unwrap())
                .collect(),
        }
    }

    #[test]
    fn the_slaves_seen_come_first_then_the_peers_then_each_endpoint() {
        let d = diagnosis(
            1,
            &[("tcp/127.0.0.1:7447", Reach::Listening)],
            &["teleop/v6/baxter/right/alive/slave"],
        );
        assert!(
            d.to_string()
                .contains("slaves seen: baxter/right (protocol v6)"),
            "{d}"
        );
        let d = diagnosis(1, &[("tcp/127.0.0.1:7447", Reach::Listening)], &[]);
        assert!(d.to_string().contains("connected to 1 zenoh peer"), "{d}");
        let d = diagnosis(
            0,
            &[
                ("tcp/127.0.0.1:1", Reach::Refused),
                ("quic/10.0.0.1:7447", Reach::NoRefusal),
            ],
            &[],
        );
        let s = d.to_string();
        assert!(s.contains("tcp/127.0.0.1:1: connection refused"), "{s}");
        assert!(s.contains("quic/10.0.0.1:7447: no refusal"), "{s}");
        assert!(s.contains("TLS handshake failed"), "{s}");
    }
}
