//! The zenoh configurations shipped in `deploy/zenoh/` say what `deploy/README.md` promises:
//!
//! - every file loads as a zenoh 1.10 configuration, with scouting off and explicit
//!   endpoints (nothing listens by zenoh's default);
//! - the loopback files listen and connect on 127.0.0.1 only;
//! - every file that listens beyond 127.0.0.1 fails closed: access control on, default deny;
//!   over QUIC with mutual TLS and the project's CA; plaintext only in the pair named
//!   "isolated robot network only";
//! - every TLS block closes links when a certificate expires, verifies the server's name and
//!   names its certificates by absolute paths;
//! - no file connects to or listens on a `tls/` endpoint (zenoh 1.10's TLS link is unsound,
//!   zenoh issue #2557: QUIC takes the same certificates), and both programs' `check-config
//!   --zenoh-config` pass every shipped file without a warning and warn, naming the issue,
//!   about a file with a `tls/` endpoint (as `run` does when it opens the session);
//! - the access-control rules agree with the protocol's key space (`KeySpace`): for every key
//!   a role uses, every message type and both flows, zenoh's decision (modelled on its
//!   `policy_decision_point`, with zenoh's own key-expression `includes`) allows exactly what
//!   that role does and what its counterpart must receive (a key that one of the protocol's
//!   own key expressions includes counts as the same), and nothing else: no other robot's
//!   keys, no wildcard subscriptions, not the admin space `@/**`. Every rule's key
//!   expression intersects a key the protocol uses with that message, so that a renamed key
//!   cannot leave a stale rule behind.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde_json::Value;
use teleop_lab::programs::program;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::transports;
use teleop_protocol::Role;
use zenoh::key_expr::KeyExpr;

fn deploy_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh")
}

/// The shipped files: (name, parsed configuration).
fn shipped() -> Vec<(String, zenoh::Config)> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(deploy_dir()).expect("deploy/zenoh exists") {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("json5") {
            continue;
        }
        let config = zenoh::Config::from_file(&path)
            .unwrap_or_else(|e| panic!("{} does not load: {e}", path.display()));
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        files.push((name, config));
    }
    files.sort_by(|a, b| a.0.cmp(&b.0));
    files
}

fn json(config: &zenoh::Config, key: &str, file: &str) -> Value {
    let text = config
        .get_json(key)
        .unwrap_or_else(|e| panic!("{file}: {key}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{file}: {key}: {e}: {text}"))
}

/// An endpoint's protocol and host (`quic/0.0.0.0:7447?rel=0` → `quic`, `0.0.0.0`).
fn proto_host(endpoint: &str) -> (String, String) {
    let (proto, rest) = endpoint.split_once('/').expect("proto/address");
    let address = rest.split(['?', '#']).next().unwrap();
    let host = address.rsplit_once(':').map_or(address, |(h, _)| h);
    (proto.to_owned(), host.trim_matches(['[', ']']).to_owned())
}

fn endpoints(config: &zenoh::Config, key: &str, file: &str) -> Vec<String> {
    match json(config, key, file) {
        Value::Array(list) => list
            .into_iter()
            .map(|v| v.as_str().expect("endpoint strings").to_owned())
            .collect(),
        other => panic!("{file}: {key} must be an explicit list, not zenoh's default {other}"),
    }
}

fn is_loopback(host: &str) -> bool {
    host == "127.0.0.1" || host == "::1"
}

#[test]
fn every_zenoh_config_in_deploy_loads_with_scouting_off_and_explicit_endpoints() {
    let files = shipped();
    for (file, config) in &files {
        for key in ["scouting/multicast/enabled", "scouting/gossip/enabled"] {
            assert_eq!(json(config, key, file), Value::Bool(false), "{file}: {key}");
        }
        let connect = endpoints(config, "connect/endpoints", file);
        let listen = endpoints(config, "listen/endpoints", file);
        assert!(
            !connect.is_empty() || !listen.is_empty(),
            "{file}: names no endpoint"
        );
    }
    let names: Vec<&str> = files.iter().map(|(n, _)| n.as_str()).collect();
    for expected in [
        "loopback-master.json5",
        "loopback-slave.json5",
        "lan-master.json5",
        "lan-slave.json5",
        "lan-udp-plaintext-master.json5",
        "lan-udp-plaintext-slave.json5",
        "wan-master.json5",
        "wan-router.json5",
        "wan-slave.json5",
    ] {
        assert!(
            names.contains(&expected),
            "{expected} is missing: {names:?}"
        );
    }
}

#[test]
fn loopback_files_stay_on_127_0_0_1() {
    for (file, config) in shipped() {
        if !file.starts_with("loopback-") {
            continue;
        }
        for key in ["listen/endpoints", "connect/endpoints"] {
            for e in endpoints(&config, key, &file) {
                let (_, host) = proto_host(&e);
                assert!(is_loopback(&host), "{file}: {key} {e} leaves the machine");
            }
        }
    }
}

/// The one documented exception to "no plaintext beyond loopback".
fn isolated_network_only(file: &str) -> bool {
    file.starts_with("lan-udp-plaintext-")
}

#[test]
fn every_listener_beyond_loopback_fails_closed() {
    let mut open_listeners = 0;
    for (file, config) in shipped() {
        let listen = endpoints(&config, "listen/endpoints", &file);
        let beyond: Vec<&String> = listen
            .iter()
            .filter(|e| !is_loopback(&proto_host(e).1))
            .collect();
        if beyond.is_empty() {
            continue;
        }
        open_listeners += 1;
        let acl = json(&config, "access_control", &file);
        assert_eq!(
            acl["enabled"],
            Value::Bool(true),
            "{file}: access control off"
        );
        assert_eq!(
            acl["default_permission"], "deny",
            "{file}: access control must default to deny"
        );
        for e in beyond {
            let (proto, _) = proto_host(e);
            match proto.as_str() {
                "quic" => {
                    let tls = json(&config, "transport/link/tls", &file);
                    assert_eq!(
                        tls["enable_mtls"],
                        Value::Bool(true),
                        "{file}: {e} without mTLS"
                    );
                    for k in [
                        "root_ca_certificate",
                        "listen_certificate",
                        "listen_private_key",
                    ] {
                        assert!(tls[k].is_string(), "{file}: {e} needs {k}");
                    }
                }
                _ => assert!(
                    isolated_network_only(&file),
                    "{file}: plaintext {e} beyond loopback; only the isolated-network pair may"
                ),
            }
        }
    }
    assert!(open_listeners >= 3, "the router and both LAN slaves listen");
}

#[test]
fn every_tls_block_closes_expired_links_verifies_names_and_uses_absolute_paths() {
    let mut tls_files = 0;
    for (file, config) in shipped() {
        let all: Vec<String> = endpoints(&config, "listen/endpoints", &file)
            .into_iter()
            .chain(endpoints(&config, "connect/endpoints", &file))
            .collect();
        let uses_tls = all.iter().any(|e| proto_host(e).0 == "quic");
        let tls = json(&config, "transport/link/tls", &file);
        let configured = [
            "root_ca_certificate",
            "listen_certificate",
            "connect_certificate",
        ]
        .iter()
        .any(|k| tls[*k].is_string());
        if !uses_tls && !configured {
            continue;
        }
        tls_files += 1;
        assert_eq!(
            tls["close_link_on_expiration"],
            Value::Bool(true),
            "{file}: links must close when a certificate expires"
        );
        assert_eq!(tls["verify_name_on_connect"], Value::Bool(true), "{file}");
        assert_eq!(tls["enable_mtls"], Value::Bool(true), "{file}");
        assert!(
            tls["root_ca_certificate"].is_string(),
            "{file}: without the project's CA zenoh trusts the system's"
        );
        for k in [
            "root_ca_certificate",
            "listen_certificate",
            "listen_private_key",
            "connect_certificate",
            "connect_private_key",
        ] {
            if let Some(path) = tls[k].as_str() {
                assert!(
                    path.starts_with("/etc/teleop/certs/"),
                    "{file}: {k} {path} must be an absolute path in /etc/teleop/certs"
                );
            }
        }
        if all.iter().any(|e| e.starts_with("quic/")) {
            let connecting = !endpoints(&config, "connect/endpoints", &file).is_empty();
            if connecting {
                assert!(
                    tls["connect_certificate"].is_string()
                        && tls["connect_private_key"].is_string(),
                    "{file}: a client of mutual TLS needs its certificate and key"
                );
            }
        }
    }
    assert!(tls_files >= 5, "router, WAN pair and LAN pair: {tls_files}");
}

#[test]
fn no_shipped_file_uses_zenohs_unsound_tls_link() {
    for (file, config) in shipped() {
        let tls = transports::tls_endpoints(&config);
        assert!(
            tls.is_empty(),
            "{file}: {:?}: {}",
            tls,
            tls.first().map(|t| t.warning()).unwrap_or_default()
        );
    }
}

/// `PROGRAM check-config CONFIG --zenoh-config ZENOH`: (exit code, stdout, stderr).
fn check_config(program_name: &str, config: &Path, zenoh: &Path) -> (Option<i32>, String, String) {
    let out = std::process::Command::new(program(program_name).unwrap())
        .arg("check-config")
        .arg(config)
        .arg("--zenoh-config")
        .arg(zenoh)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn both_programs_warn_about_a_tls_endpoint_and_not_about_the_shipped_files() {
    let tmp = tempfile::tempdir().unwrap();
    // Each program's own default configuration, as the TOML to check alongside.
    let tomls: Vec<(&str, PathBuf)> = ["teleop-master", "teleop-slave"]
        .into_iter()
        .map(|p| {
            let out = std::process::Command::new(program(p).unwrap())
                .arg("--show-default-config")
                .output()
                .unwrap();
            assert!(out.status.success(), "{p} --show-default-config");
            let path = tmp.path().join(format!("{p}.toml"));
            std::fs::write(&path, out.stdout).unwrap();
            (p, path)
        })
        .collect();
    for (program_name, toml) in &tomls {
        for entry in std::fs::read_dir(deploy_dir()).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().and_then(|e| e.to_str()) != Some("json5") {
                continue;
            }
            let (code, stdout, stderr) = check_config(program_name, toml, &path);
            assert_eq!(code, Some(0), "{program_name} {}: {stderr}", path.display());
            assert!(stdout.contains("valid zenoh configuration"), "{stdout}");
            assert!(
                !stderr.contains("warning"),
                "{program_name} warns about the shipped {}: {stderr}",
                path.display()
            );
        }
        // The shipped WAN client, and the router as it was, with a `tls/` endpoint: to
        // connect to, and to listen on.
        let wan = std::fs::read_to_string(deploy_dir().join("wan-master.json5")).unwrap();
        let router = std::fs::read_to_string(deploy_dir().join("wan-router.json5")).unwrap();
        for (name, text, endpoint, used) in [
            (
                "connect.json5",
                wan.replace(
                    "quic/router.example.org:7447",
                    "tls/router.example.org:7448",
                ),
                "tls/router.example.org:7448",
                "(connect)",
            ),
            (
                "listen.json5",
                router.replace(
                    "[\"quic/0.0.0.0:7447\"]",
                    "[\"quic/0.0.0.0:7447\", \"tls/0.0.0.0:7448\"]",
                ),
                "tls/0.0.0.0:7448",
                "(listen)",
            ),
        ] {
            assert!(
                text.contains(endpoint),
                "the rewriting of {name} found nothing"
            );
            let path = tmp.path().join(name);
            std::fs::write(&path, text).unwrap();
            let (code, stdout, stderr) = check_config(program_name, toml, &path);
            eprintln!("{program_name} check-config, {name}:\n{stderr}");
            assert_eq!(code, Some(0), "a warning, not a refusal: {stderr}");
            assert!(stdout.contains("1 tls/ endpoint"), "{stdout}");
            for needle in [
                "warning",
                endpoint,
                used,
                "#2557",
                "abort",
                "quic/",
                "same certificates",
            ] {
                assert!(
                    stderr.contains(needle),
                    "{program_name}: {needle:?} is not in the warning: {stderr}"
                );
            }
        }
    }
}

#[test]
fn the_master_warns_about_a_tls_endpoint_when_it_opens_its_session() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("tls.json5");
    // Nothing answers there: the master gives up after its connect timeout.
    std::fs::write(
        &path,
        r#"{ mode: "peer", connect: { endpoints: ["tls/127.0.0.1:9"] }, listen: { endpoints: [] },
             scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }"#,
    )
    .unwrap();
    let out = std::process::Command::new(program("teleop-master").unwrap())
        .args([
            "run",
            "--device",
            "sim",
            "--quiet",
            "--connect-timeout",
            "1",
        ])
        .arg("--zenoh-config")
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "no slave there: {stderr}");
    assert!(
        stderr.contains("tls/127.0.0.1:9") && stderr.contains("#2557"),
        "no warning at the session's start: {stderr}"
    );
}

// --- The access-control model -------------------------------------------------------------

const MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flow {
    /// What the remote side sends to this session.
    Ingress,
    /// What this session sends (or forwards) to the remote side.
    Egress,
}

impl Flow {
    fn name(self) -> &'static str {
        match self {
            Flow::Ingress => "ingress",
            Flow::Egress => "egress",
        }
    }
}

#[derive(Debug)]
struct Rule {
    id: String,
    allow: bool,
    flows: Vec<String>,
    messages: Vec<String>,
    keys: Vec<KeyExpr<'static>>,
}

impl Rule {
    fn covers(&self, flow: Flow, message: &str, key: &KeyExpr<'_>) -> bool {
        self.flows.iter().any(|f| f == flow.name())
            && self.messages.iter().any(|m| m == message)
            && self.keys.iter().any(|k| k.includes(key))
    }
}

#[derive(Debug)]
struct Subject {
    id: String,
    /// `None`: any common name (and none).
    cert_common_names: Option<Vec<String>>,
}

/// A file's `access_control`, as zenoh 1.10's authorisation reads it.
#[derive(Debug)]
struct Acl {
    file: String,
    default_allow: bool,
    rules: Vec<Rule>,
    subjects: Vec<Subject>,
    /// (subject ids, rule ids)
    policies: Vec<(Vec<String>, Vec<String>)>,
}

fn strings(v: &Value, what: &str) -> Vec<String> {
    v.as_array()
        .unwrap_or_else(|| panic!("{what}: a list"))
        .iter()
        .map(|s| {
            s.as_str()
                .unwrap_or_else(|| panic!("{what}: strings"))
                .to_owned()
        })
        .collect()
}

impl Acl {
    fn of(file: &str, config: &zenoh::Config) -> Option<Acl> {
        let acl = json(config, "access_control", file);
        if acl["enabled"] != Value::Bool(true) {
            return None;
        }
        let rules = acl["rules"]
            .as_array()
            .unwrap_or_else(|| panic!("{file}: rules"))
            .iter()
            .map(|r| {
                let id = r["id"].as_str().expect("rule id").to_owned();
                Rule {
                    allow: match r["permission"].as_str() {
                        Some("allow") => true,
                        Some("deny") => false,
                        other => panic!("{file}: rule {id}: permission {other:?}"),
                    },
                    // zenoh applies a rule without flows to both.
                    flows: match &r["flows"] {
                        Value::Null => vec!["ingress".into(), "egress".into()],
                        f => strings(f, &id),
                    },
                    messages: strings(&r["messages"], &id),
                    keys: strings(&r["key_exprs"], &id)
                        .into_iter()
                        .map(|k| {
                            KeyExpr::try_from(k.clone())
                                .unwrap_or_else(|e| panic!("{file}: rule {id}: {k}: {e}"))
                        })
                        .collect(),
                    id,
                }
            })
            .collect();
        let subjects = acl["subjects"]
            .as_array()
            .unwrap_or_else(|| panic!("{file}: subjects"))
            .iter()
            .map(|s| {
                let id = s["id"].as_str().expect("subject id").to_owned();
                for other in ["interfaces", "usernames", "link_protocols", "zids"] {
                    assert!(
                        s[other].is_null(),
                        "{file}: subject {id} uses {other}, which this model (and the \
                         deployment guide) does not: subjects are certificate common names"
                    );
                }
                Subject {
                    cert_common_names: match &s["cert_common_names"] {
                        Value::Null => None,
                        v => Some(strings(v, &id)),
                    },
                    id,
                }
            })
            .collect();
        let policies = acl["policies"]
            .as_array()
            .unwrap_or_else(|| panic!("{file}: policies"))
            .iter()
            .map(|p| {
                (
                    strings(&p["subjects"], "policy"),
                    strings(&p["rules"], "policy"),
                )
            })
            .collect();
        Some(Acl {
            file: file.to_owned(),
            default_allow: match acl["default_permission"].as_str() {
                Some("allow") => true,
                Some("deny") => false,
                other => panic!("{file}: default_permission {other:?}"),
            },
            rules,
            subjects,
            policies,
        })
    }

    fn rules_of(&self, subject: &str) -> Vec<&Rule> {
        let ids: BTreeSet<&String> = self
            .policies
            .iter()
            .filter(|(subjects, _)| subjects.iter().any(|s| s == subject))
            .flat_map(|(_, rules)| rules)
            .collect();
        for id in &ids {
            assert!(
                self.rules.iter().any(|r| &&r.id == id),
                "{}: policy names unknown rule {id}",
                self.file
            );
        }
        self.rules.iter().filter(|r| ids.contains(&r.id)).collect()
    }

    /// zenoh's decision for a message of a link whose peer presented `cn` (`None`: no
    /// certificate): each subject the link matches is asked in turn; an allow ends the
    /// search, a deny goes on to the next subject; no subject, the default.
    fn allows(&self, cn: Option<&str>, flow: Flow, message: &str, key: &KeyExpr<'_>) -> bool {
        let mut decision = self.default_allow;
        let has_policies = !self.policies.is_empty();
        for s in self.subjects.iter().filter(|s| match &s.cert_common_names {
            None => true,
            Some(names) => cn.is_some_and(|cn| names.iter().any(|n| n == cn)),
        }) {
            let rules = self.rules_of(&s.id);
            if !has_policies || rules.is_empty() {
                decision = self.default_allow;
                if decision {
                    break;
                }
                continue;
            }
            if rules
                .iter()
                .any(|r| !r.allow && r.covers(flow, message, key))
            {
                decision = false;
                continue;
            }
            if self.default_allow
                || rules
                    .iter()
                    .any(|r| r.allow && r.covers(flow, message, key))
            {
                decision = true;
                break;
            }
            decision = false;
        }
        decision
    }

    /// Every common name a subject names.
    fn common_names(&self) -> Vec<String> {
        self.subjects
            .iter()
            .filter_map(|s| s.cert_common_names.clone())
            .flatten()
            .collect()
    }
}

/// What the protocol has a role send: (message type, key expression). Built from `KeySpace`
/// alone. A master's token carries its own zenoh id, so the masters' tokens are all of
/// `alive/master/*`.
fn originated(role: Role, keys: &KeySpace) -> Vec<(&'static str, String)> {
    match role {
        Role::Master => vec![
            ("put", keys.cmd()),
            ("put", keys.probe()),
            ("put", keys.release()),
            ("query", keys.hello()),
            ("liveliness_token", keys.alive_masters()),
            ("declare_subscriber", keys.state()),
            ("declare_subscriber", keys.probe_reply()),
            ("declare_liveliness_subscriber", keys.alive(Role::Slave)),
            ("liveliness_query", keys.alive(Role::Slave)),
        ],
        Role::Slave => vec![
            ("put", keys.state()),
            ("put", keys.probe_reply()),
            ("declare_queryable", keys.hello()),
            ("reply", keys.hello()),
            ("liveliness_token", keys.alive(Role::Slave)),
            ("declare_subscriber", keys.cmd()),
            ("declare_subscriber", keys.probe()),
            ("declare_subscriber", keys.release()),
            ("declare_liveliness_subscriber", keys.alive_masters()),
            ("liveliness_query", keys.alive_masters()),
        ],
    }
}

fn counterpart(role: Role) -> Role {
    match role {
        Role::Master => Role::Slave,
        Role::Slave => Role::Master,
    }
}

/// Every key the check tries: each key of both arms of the robot the files name, the same of
/// another robot and of the previous protocol version (never allowed), and wildcards and the
/// admin space (never allowed).
fn probe_keys() -> Vec<String> {
    let mut keys = Vec::new();
    for (robot, arm) in [("baxter", "left"), ("baxter", "right"), ("other", "left")] {
        let k = KeySpace::new(robot, arm).unwrap();
        keys.extend([
            k.cmd(),
            k.state(),
            k.hello(),
            k.probe(),
            k.probe_reply(),
            k.release(),
            k.alive(Role::Slave),
            k.alive(Role::Master),
            k.alive_master("a1b2c3d4e5f60718").unwrap(),
            k.alive_master("ffee").unwrap(),
            k.alive_masters(),
            format!("{}/**", k.prefix()),
            format!("{}/alive/master/**", k.prefix()),
            format!("{}/bench/raw_ping", k.prefix()),
        ]);
        // The previous protocol version's keys: no rule may cover them.
        let previous = k.cmd().replacen("teleop/v6/", "teleop/v5/", 1);
        assert_ne!(previous, k.cmd(), "the probe keys assume protocol v6");
        keys.push(previous);
    }
    keys.extend(
        [
            "**",
            "teleop/**",
            "teleop/v6/baxter/*/*",
            "@/**",
            "@/a1b2c3d4/router/**",
        ]
        .map(String::from),
    );
    keys
}

/// The robot whose keys a file's rules cover, and whether `key` is one of them.
fn robot_of(key: &str) -> Option<&str> {
    key.strip_prefix("teleop/v6/")?.split('/').next()
}

/// Who is at the other end of the links the file's access control filters, by common name.
#[derive(Debug, Clone, Copy)]
enum Remote {
    /// An authorised certificate (or, for a file without authentication, any peer) of this
    /// role.
    Role(Role),
    /// Nothing may pass.
    Nobody,
}

/// Checks `acl` against the protocol: `remote(cn)` says whom a link with that common name
/// is; the file's own side is the counterpart of every remote role (a router: both).
fn check_acl(acl: &Acl, cns: &[Option<String>], remote: impl Fn(Option<&str>) -> Remote) {
    let robot = "baxter";
    let mut checked = 0;
    for cn in cns {
        let who = remote(cn.as_deref());
        for key in probe_keys() {
            let ke = KeyExpr::try_from(key.clone()).unwrap();
            for message in MESSAGES {
                for flow in [Flow::Ingress, Flow::Egress] {
                    let expected = match who {
                        Remote::Nobody => false,
                        Remote::Role(role) => {
                            let sender = match flow {
                                Flow::Ingress => role,
                                Flow::Egress => counterpart(role),
                            };
                            robot_of(&key) == Some(robot)
                                && key
                                    .split('/')
                                    .nth(3)
                                    .and_then(|arm| KeySpace::new(robot, arm).ok())
                                    .is_some_and(|keys| {
                                        originated(sender, &keys).iter().any(|(m, k)| {
                                            *m == message
                                                && KeyExpr::try_from(k.clone())
                                                    .unwrap()
                                                    .includes(&ke)
                                        })
                                    })
                        }
                    };
                    let got = acl.allows(cn.as_deref(), flow, message, &ke);
                    assert_eq!(
                        got,
                        expected,
                        "{}: a link with certificate {cn:?} ({who:?}): {} {message} on {key}: \
                         zenoh would {} it, the protocol needs it {}",
                        acl.file,
                        flow.name(),
                        if got { "allow" } else { "deny" },
                        if expected { "allowed" } else { "denied" },
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(
        checked > 1000,
        "{}: only {checked} decisions checked",
        acl.file
    );

    // No stale rule: every allow rule's every key intersects a key that the protocol uses
    // with one of the rule's messages.
    let keys = [KeySpace::new(robot, "left").unwrap()];
    for rule in acl.rules.iter().filter(|r| r.allow) {
        for k in &rule.keys {
            let used = keys.iter().any(|ks| {
                [Role::Master, Role::Slave].iter().any(|role| {
                    originated(*role, ks).iter().any(|(m, key)| {
                        rule.messages.iter().any(|rm| rm == m)
                            && k.intersects(&KeyExpr::try_from(key.clone()).unwrap())
                    })
                })
            });
            assert!(
                used,
                "{}: rule {} allows {k}, which no message the protocol sends uses",
                acl.file, rule.id
            );
        }
    }
}

fn role_of_cn(cn: &str) -> Option<Role> {
    if cn.starts_with("teleop-master-") {
        Some(Role::Master)
    } else if cn.starts_with("teleop-slave-") {
        Some(Role::Slave)
    } else {
        None
    }
}

/// The common names to try against a file: those it names, and some it does not.
fn candidate_cns(acl: &Acl) -> Vec<Option<String>> {
    let mut cns: Vec<Option<String>> = acl.common_names().into_iter().map(Some).collect();
    for extra in [
        "teleop-master-mallory",
        "teleop-slave-other",
        "teleop-router",
        "teleop-ca",
        "",
    ] {
        cns.push(Some(extra.to_owned()));
    }
    cns.push(None);
    cns
}

fn acl_of(file: &str) -> Acl {
    let (_, config) = shipped()
        .into_iter()
        .find(|(f, _)| f == file)
        .unwrap_or_else(|| panic!("{file} is shipped"));
    Acl::of(file, &config).unwrap_or_else(|| panic!("{file}: access control is off"))
}

#[test]
fn the_router_lets_each_certificate_do_what_its_role_does_and_nothing_else() {
    let acl = acl_of("wan-router.json5");
    let names = acl.common_names();
    assert!(
        names.iter().any(|n| role_of_cn(n) == Some(Role::Master))
            && names.iter().any(|n| role_of_cn(n) == Some(Role::Slave)),
        "the router names masters and slaves: {names:?}"
    );
    for n in &names {
        assert!(
            role_of_cn(n).is_some(),
            "wan-router.json5 names {n}, which is no role"
        );
    }
    let named = names.clone();
    check_acl(&acl, &candidate_cns(&acl), |cn| match cn {
        Some(cn) if named.iter().any(|n| n == cn) => Remote::Role(role_of_cn(cn).unwrap()),
        _ => Remote::Nobody,
    });
}

#[test]
fn the_lan_slave_enforces_the_routers_rules_for_masters() {
    let acl = acl_of("lan-slave.json5");
    let names = acl.common_names();
    assert!(!names.is_empty(), "the LAN slave names its operators");
    for n in &names {
        assert_eq!(
            role_of_cn(n),
            Some(Role::Master),
            "lan-slave.json5 admits {n}: only masters connect to a slave"
        );
    }
    let named = names.clone();
    check_acl(&acl, &candidate_cns(&acl), |cn| match cn {
        Some(cn) if named.iter().any(|n| n == cn) => Remote::Role(Role::Master),
        _ => Remote::Nobody,
    });

    // The same rules as the router's for masters, by name and content.
    let router = acl_of("wan-router.json5");
    for rule in &acl.rules {
        let twin = router
            .rules
            .iter()
            .find(|r| r.id == rule.id)
            .unwrap_or_else(|| panic!("lan-slave.json5: rule {} is not the router's", rule.id));
        assert_eq!(
            format!(
                "{:?}",
                (&twin.flows, &twin.messages, &twin.keys, twin.allow)
            ),
            format!(
                "{:?}",
                (&rule.flows, &rule.messages, &rule.keys, rule.allow)
            ),
            "rule {} differs from the router's",
            rule.id
        );
    }
}

#[test]
fn the_plaintext_lan_slave_keeps_any_peer_to_what_a_master_does() {
    let acl = acl_of("lan-udp-plaintext-slave.json5");
    // Nothing authenticates a peer here: every link, with or without a name, is a master.
    check_acl(&acl, &candidate_cns(&acl), |_| Remote::Role(Role::Master));
}

#[test]
fn the_model_is_strict_enough_to_notice_a_wrong_rule() {
    // The checks above would pass vacuously if `allows` ignored its arguments; try it on a
    // rule set with a mistake in each direction.
    let mut acl = acl_of("wan-router.json5");
    let master = Some("teleop-master-alice");
    let cmd = KeyExpr::try_from(KeySpace::new("baxter", "left").unwrap().cmd()).unwrap();
    assert!(acl.allows(master, Flow::Ingress, "put", &cmd));
    assert!(!acl.allows(master, Flow::Egress, "put", &cmd));
    assert!(!acl.allows(Some("teleop-slave-baxter"), Flow::Ingress, "put", &cmd));
    assert!(!acl.allows(None, Flow::Ingress, "put", &cmd));
    acl.default_allow = true;
    assert!(acl.allows(None, Flow::Ingress, "put", &cmd));
    acl.default_allow = false;
    for rule in acl.rules.iter_mut().filter(|r| r.id == "from-master-put") {
        rule.messages.clear();
    }
    assert!(!acl.allows(master, Flow::Ingress, "put", &cmd));
}
