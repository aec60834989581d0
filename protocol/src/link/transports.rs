//! Which zenoh transports a session's configuration asks for, and the one that is refused
//! advice: `tls/`.
//!
//! Why: in zenoh 1.10 the TLS link (`zenoh-link-tls`) reads and writes its TLS stream from
//! two tasks at once without the synchronisation rustls needs (zenoh issue #2557). Under a
//! control session's load it corrupts rustls' state: the programs aborted with `memory
//! allocation of 9.4e13 bytes failed` inside rustls, and liveliness tokens flapped (each
//! flap holds the arm). Over `quic/`, which uses the same certificates and the same
//! `transport/link/tls` block, 14 runs had no abort and no flap. The shipped files use QUIC
//! only; a configuration that still names a `tls/` endpoint, to connect to or to listen on,
//! is not refused (it works until it does not) but gets a warning that names the issue, the
//! risk and the fix, when a program opens its session ([`super::Link::open`]) and in each
//! program's `check-config`.
//!
//! The endpoints are read from the parsed configuration, after the command line's
//! endpoints are applied, so a comment or a `quic/` endpoint never counts and a `--connect
//! tls/…` flag does.

/// The upstream issue of the unsound TLS link.
pub const TLS_ISSUE: &str = "https://github.com/eclipse-zenoh/zenoh/issues/2557";

/// Whether an endpoint is connected to or listened on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EndpointUse {
    /// `connect/endpoints`.
    Connect,
    /// `listen/endpoints`.
    Listen,
}

impl EndpointUse {
    fn as_str(self) -> &'static str {
        match self {
            EndpointUse::Connect => "connect",
            EndpointUse::Listen => "listen",
        }
    }

    fn key(self) -> &'static str {
        match self {
            EndpointUse::Connect => "connect/endpoints",
            EndpointUse::Listen => "listen/endpoints",
        }
    }
}

/// A `tls/` endpoint of a configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsEndpoint {
    /// Connected to or listened on.
    pub used: EndpointUse,
    /// The endpoint as written (`tls/host:port`, with any `?…` or `#…`).
    pub endpoint: String,
}

impl TlsEndpoint {
    /// The warning for it: the issue, the risk and the fix.
    pub fn warning(&self) -> String {
        let quic = format!("quic/{}", address_of(&self.endpoint));
        format!(
            "zenoh endpoint `{}` ({}) uses zenoh's TLS link, which is unsound in zenoh 1.10: \
             it reads and writes the TLS stream concurrently (zenoh issue #2557, {TLS_ISSUE}); \
             under load the program can abort (`memory allocation of … bytes failed` inside \
             rustls) and liveliness tokens flap, holding the arm. Use `{quic}` instead: QUIC \
             takes the same certificates from the same `transport/link/tls` block (open the \
             port for UDP)",
            self.endpoint,
            self.used.as_str()
        )
    }
}

/// The endpoints `config` connects to or listens on (zenoh's per-mode lists included).
pub fn endpoints(config: &zenoh::Config, used: EndpointUse) -> Vec<String> {
    let mut found = Vec::new();
    let value = config
        .get_json(used.key())
        .ok()
        .and_then(|json| serde_json::from_str::<serde_json::Value>(&json).ok());
    if let Some(value) = value {
        strings(&value, &mut found);
    }
    found
}

/// Every `tls/` endpoint that `config` connects to or listens on (zenoh's per-mode lists
/// included).
pub fn tls_endpoints(config: &zenoh::Config) -> Vec<TlsEndpoint> {
    let mut found = Vec::new();
    for used in [EndpointUse::Connect, EndpointUse::Listen] {
        found.extend(
            endpoints(config, used)
                .into_iter()
                .filter(|e| is_tls(e))
                .map(|endpoint| TlsEndpoint { used, endpoint }),
        );
    }
    found
}

/// Logs [`TlsEndpoint::warning`] for every `tls/` endpoint of `config`; returns them.
pub fn warn_about_tls(config: &zenoh::Config) -> Vec<TlsEndpoint> {
    let found = tls_endpoints(config);
    for e in &found {
        tracing::warn!("{}", e.warning());
    }
    found
}

/// What `check-config --zenoh-config FILE` does in both programs: loads `path` as a
/// session would load it, and returns its `tls/` endpoints (each program prints their
/// [`TlsEndpoint::warning`]).
pub fn check_file(path: &std::path::Path) -> Result<Vec<TlsEndpoint>, super::LinkError> {
    let config = super::LinkConfig {
        config_file: Some(path.to_path_buf()),
        ..super::LinkConfig::default()
    }
    .to_zenoh()?;
    Ok(tls_endpoints(&config))
}

/// What `check-config --zenoh-config FILE` says in both programs: a warning per `tls/`
/// endpoint (for standard error) and the verdict line (for standard output).
pub fn report_file(path: &std::path::Path) -> Result<(Vec<String>, String), super::LinkError> {
    let tls = check_file(path)?;
    let warnings = tls
        .iter()
        .map(|e| format!("warning: {}: {}", path.display(), e.warning()))
        .collect();
    let verdict = format!(
        "{}: valid zenoh configuration{}",
        path.display(),
        if tls.is_empty() {
            String::new()
        } else {
            format!(", with {} tls/ endpoint(s): see the warning", tls.len())
        }
    );
    Ok((warnings, verdict))
}

/// Whether the endpoint's protocol (what comes before the first `/`) is `tls`.
fn is_tls(endpoint: &str) -> bool {
    endpoint
        .split_once('/')
        .is_some_and(|(proto, _)| proto.trim().eq_ignore_ascii_case("tls"))
}

/// `tls/host:port?x#y` → `host:port?x#y`.
fn address_of(endpoint: &str) -> &str {
    endpoint.split_once('/').map_or(endpoint, |(_, rest)| rest)
}

/// The strings of a list, or of a per-mode map of lists (`{ router: [...], peer: [...] }`).
fn strings(value: &serde_json::Value, out: &mut Vec<String>) {
    match value {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(items) => items.iter().for_each(|v| strings(v, out)),
        serde_json::Value::Object(map) => map.values().for_each(|v| strings(v, out)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::LinkConfig;

    fn config(json5: &str) -> zenoh::Config {
        zenoh::Config::from_json5(json5).unwrap_or_else(|e| panic!("{e}\n{json5}"))
    }

    #[test]
    fn a_tls_endpoint_to_connect_to_is_found() {
        let c = config(
            r#"{ mode: "client",
                 connect: { endpoints: ["quic/router.example.org:7447", "tls/router.example.org:7448"] },
                 listen: { endpoints: [] } }"#,
        );
        assert_eq!(
            tls_endpoints(&c),
            [TlsEndpoint {
                used: EndpointUse::Connect,
                endpoint: "tls/router.example.org:7448".into()
            }]
        );
    }

    #[test]
    fn a_tls_endpoint_to_listen_on_is_found_in_a_per_mode_list_too() {
        let plain = config(r#"{ mode: "router", listen: { endpoints: ["tls/0.0.0.0:7448"] } }"#);
        let per_mode = config(
            r#"{ mode: "peer",
                 listen: { endpoints: { router: ["quic/0.0.0.0:7447"], peer: ["tls/[::]:7448"] } } }"#,
        );
        for (c, endpoint) in [(plain, "tls/0.0.0.0:7448"), (per_mode, "tls/[::]:7448")] {
            assert_eq!(
                tls_endpoints(&c),
                [TlsEndpoint {
                    used: EndpointUse::Listen,
                    endpoint: endpoint.into()
                }]
            );
        }
    }

    #[test]
    fn quic_a_comment_and_a_tls_block_are_not_a_tls_endpoint() {
        // The shipped router as it is now: QUIC only, with the TLS block QUIC takes its
        // certificates from, and the old listener in a comment.
        let c = config(
            r#"{
              mode: "router",
              // was: listen: { endpoints: ["quic/0.0.0.0:7447", "tls/0.0.0.0:7448"] },
              /* tls/0.0.0.0:7448 */
              listen: { endpoints: ["quic/0.0.0.0:7447", "udp/0.0.0.0:7447?iface=tls0"] },
              connect: { endpoints: ["tcp/10.0.0.1:7447#note=tls/"] },
              transport: { link: { tls: { enable_mtls: true, root_ca_certificate: "/etc/teleop/certs/tls/ca.pem" } } },
            }"#,
        );
        assert!(tls_endpoints(&c).is_empty(), "{:?}", tls_endpoints(&c));
        assert!(warn_about_tls(&c).is_empty());
        assert!(tls_endpoints(&zenoh::Config::default()).is_empty());
    }

    #[test]
    fn an_endpoint_given_on_the_command_line_counts() {
        let flags = LinkConfig {
            connect: vec!["tls/10.0.0.2:7448".into()],
            listen: vec!["quic/0.0.0.0:7447".into()],
            ..LinkConfig::default()
        };
        let found = tls_endpoints(&flags.to_zenoh().unwrap());
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].used, EndpointUse::Connect);
    }

    #[test]
    fn the_warning_names_the_issue_the_risk_and_the_fix() {
        let w = TlsEndpoint {
            used: EndpointUse::Listen,
            endpoint: "tls/0.0.0.0:7448".into(),
        }
        .warning();
        for needle in [
            "`tls/0.0.0.0:7448` (listen)",
            "#2557",
            TLS_ISSUE,
            "abort",
            "`quic/0.0.0.0:7448`",
            "same certificates",
        ] {
            assert!(w.contains(needle), "{needle:?} not in: {w}");
        }
    }
}
