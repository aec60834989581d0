//! The secure setups hold against real attempts, judged at the slave.
//!
//! Through a real `zenohd` started as its own process with the shipped
//! `deploy/zenoh/wan-router.json5` (only its certificate paths and its port rewritten, to a
//! free port on 127.0.0.1), with certificates from `deploy/certs/make-certs.sh`, and the real
//! `teleop-slave` (kinematic arm) as a client of it with the shipped `wan-slave.json5`:
//!
//! - over `quic/` (the router's only transport: zenoh 1.10's `tls/` link is unsound, zenoh
//!   issue #2557), a client with no certificate, with a certificate of another
//!   CA (bearing an authorised common name), with an expired certificate of the project's CA,
//!   with a valid certificate whose common name no rule names, and with the slave's own
//!   certificate, each publishes commands for a while: the slave's count of received
//!   commands stays 0, its counters do not move, its arm does not move and it never engages,
//!   as a legitimate master's session subscribed to `state` sees it and as the slave's own
//!   status log says;
//! - a second session with the master's certificate publishes forged states: the legitimate
//!   subscriber never sees one;
//! - the admin space answers nobody;
//! - positive control, with the same router and slave: the master's certificate delivers
//!   commands (the slave counts them), and while it does, another
//!   master's session subscribed to the command key receives none of them;
//! - the slave's certificate reading the operator's commands and an operator's certificate
//!   injecting under the session id read (issue #25): every injected command fails its tag
//!   (counted `unauthenticated`), the arm stays on the real master's path;
//! - a master whose certificate expires during its session is cut off when it expires
//!   (`close_link_on_expiration`);
//! - the real `teleop-master` and `teleop-slave` through the router over QUIC reach Engaged
//!   and track experiment A;
//! - the QUIC soak: the real master and slave through the router for two and a half minutes
//!   of an engaged session: no abort (both exit cleanly with their summaries, zenohd still
//!   runs), no liveliness token lost on either side, one handshake, engaged to the end.
//!
//! The LAN pair (`lan-slave.json5`, mutual TLS peer to peer, the ACL on the slave's session)
//! gets the same attempts and the positive control, straight to the slave. The real master
//! and slave also engage and track experiment A with the LAN pair and with the plain UDP pair
//! (whose access control must let the protocol through).
//!
//! The attackers publish with plain puts, which always leave the client (a declared
//! publisher would keep quiet where it knows of no subscriber): what stops them is the other
//! side's TLS handshake or its access control, not their own session.
//!
//! Needs `openssl` and `zenohd` 1.10.2 (see `deploy_common`; `.ci/setup` installs both) and
//! the built `teleop-slave` and `teleop-master` (`cargo build -p teleop-slave -p
//! teleop-master`; `cargo test --workspace` builds them). The tests run one at a time.

mod deploy_common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use deploy_common::processes::{command, flood, open, runtime, udp_bound, write, Router, Slave};
use deploy_common::{deploy, make_certs, openssl, replace, zenohd};
use teleop_lab::programs::{free_tcp_port, free_udp_port, program, ChildGuard};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::{decode, encode_to_vec, SlaveMode, State};
use zenoh::Wait;

static SERIAL: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

fn keys() -> KeySpace {
    KeySpace::new("baxter", "left").unwrap()
}

// --- Certificates -------------------------------------------------------------------------

/// Every certificate the tests use, in `root`:
/// - `good/`: the project's CA, the router (for 127.0.0.1), robot baxter, operators alice
///   (named by the shipped rules) and mallory (named by none);
/// - `rogue/`: another CA, which issued its own `teleop-master-alice` and `teleop-slave-baxter`;
/// - `expired/`: the project's CA's `teleop-master-alice`, expired yesterday;
/// - `lan/`: the project's CA's `teleop-slave-baxter` that also serves TLS for 127.0.0.1.
#[derive(Debug)]
struct Certs {
    root: PathBuf,
}

impl Certs {
    fn make(root: &Path) -> Certs {
        let good = root.join("good");
        make_certs(
            &good,
            &[
                "--router",
                "127.0.0.1",
                "--robot",
                "baxter",
                "--operator",
                "alice",
                "--operator",
                "mallory",
            ],
        );
        make_certs(
            &root.join("rogue"),
            &["--robot", "baxter", "--operator", "alice"],
        );
        let with_ca = |name: &str, args: &[&str]| {
            let dir = root.join(name);
            std::fs::create_dir_all(&dir).unwrap();
            for f in ["ca.pem", "ca-key.pem"] {
                std::fs::copy(good.join(f), dir.join(f)).unwrap();
            }
            make_certs(&dir, args);
        };
        with_ca(
            "expired",
            &["--operator", "alice", "--not-after", "1 day ago"],
        );
        with_ca("lan", &["--robot", "baxter", "--robot-host", "127.0.0.1"]);
        Certs {
            root: root.to_path_buf(),
        }
    }

    /// A machine's certificate folder as the deployment guide installs it: `ca.pem` (the
    /// project's, which the router's certificate is checked against) and the certificate
    /// `set/stem.pem` with its key as `role.pem`, `role-key.pem`. `stem` None: no certificate.
    fn install(&self, name: &str, set: &str, stem: Option<&str>, role: &str) -> PathBuf {
        let dir = self.root.join("installed").join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::copy(self.root.join("good/ca.pem"), dir.join("ca.pem")).unwrap();
        if let Some(stem) = stem {
            let from = self.root.join(set);
            std::fs::copy(
                from.join(format!("{stem}.pem")),
                dir.join(format!("{role}.pem")),
            )
            .unwrap();
            std::fs::copy(
                from.join(format!("{stem}-key.pem")),
                dir.join(format!("{role}-key.pem")),
            )
            .unwrap();
        }
        dir
    }
}

/// A shipped configuration with its certificate folder replaced by `certs` and each
/// `(endpoint, replacement)` replaced.
fn rewritten(file: &str, certs: &Path, endpoints: &[(&str, String)]) -> String {
    let text = std::fs::read_to_string(deploy(&format!("zenoh/{file}"))).unwrap();
    let text = replace(
        &text,
        "/etc/teleop/certs/",
        &format!("{}/", certs.display()),
    );
    with_endpoints(text, endpoints)
}

/// `text` with each `(endpoint, replacement)` replaced.
fn with_endpoints(mut text: String, endpoints: &[(&str, String)]) -> String {
    for (from, to) in endpoints {
        text = replace(&text, from, to);
    }
    text
}

// --- The router and the slave -------------------------------------------------------------

/// zenohd with the shipped `wan-router.json5`, listening on a free port of 127.0.0.1.
fn start_router(zenohd: &Path, certs: &Certs, dir: &Path) -> Router {
    let installed = certs.install("router", "good", Some("router"), "router");
    let quic_port = free_udp_port().unwrap();
    let config = rewritten(
        "wan-router.json5",
        &installed,
        &[("quic/0.0.0.0:7447", format!("quic/127.0.0.1:{quic_port}"))],
    );
    let config = write(dir, "router.json5", &config);
    Router::start(zenohd, &config, quic_port, dir, "zenohd")
}

// --- Sessions of the test ------------------------------------------------------------------

/// A client (or peer) configuration for an in-process session: `base` (a shipped file, whose
/// endpoint `from` becomes `endpoint`) with certificates from `certs`, or, for a client that
/// has no certificate at all, the same without mutual TLS on its side.
fn session_config(
    base: &str,
    from: &str,
    endpoint: &str,
    certs: &Path,
    has_cert: bool,
) -> zenoh::Config {
    let mut text = rewritten(base, certs, &[(from, endpoint.to_owned())]);
    if !has_cert {
        // The attacker does not announce mTLS and presents nothing.
        text = text
            .lines()
            .filter(|l| !l.contains("connect_private_key") && !l.contains("connect_certificate"))
            .collect::<Vec<_>>()
            .join("\n")
            .replace("enable_mtls: true", "enable_mtls: false");
    }
    let mut config = zenoh::Config::from_json5(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    // Give up after 3 s instead of retrying in the background (a peer's default): a refused
    // session is an expected outcome, and a session that opens must be connected.
    config.insert_json5("connect/timeout_ms", "3000").unwrap();
    config
        .insert_json5("connect/exit_on_failure", "true")
        .unwrap();
    config
}

/// A legitimate master's session subscribed to the slave's states.
#[derive(Debug)]
struct Watcher {
    _session: zenoh::Session,
    _sub: zenoh::pubsub::Subscriber<()>,
    states: Arc<Mutex<Vec<(Instant, State)>>>,
}

impl Watcher {
    fn start(rt: &tokio::runtime::Runtime, config: zenoh::Config) -> Watcher {
        let session = open(rt, config).expect("the watcher (a master's certificate) connects");
        let states: Arc<Mutex<Vec<(Instant, State)>>> = Arc::default();
        let sink = Arc::clone(&states);
        let sub = session
            .declare_subscriber(keys().state())
            .callback(move |s| {
                if let Ok(st) = decode::<State>(&s.payload().to_bytes()) {
                    sink.lock().unwrap().push((Instant::now(), st));
                }
            })
            .wait()
            .unwrap();
        Watcher {
            _session: session,
            _sub: sub,
            states,
        }
    }

    /// A watcher on a peer-to-peer setup: the slave listens a moment after it starts, so
    /// `config()` is tried until a session connects.
    fn start_when_listening(
        rt: &tokio::runtime::Runtime,
        config: impl Fn() -> zenoh::Config,
        slave: &Slave,
    ) -> Watcher {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            match open(rt, config()) {
                Ok(s) => {
                    let _ = s.close().wait();
                    return Watcher::start(rt, config());
                }
                Err(e) => {
                    assert!(
                        Instant::now() < deadline,
                        "the slave never accepted the watcher ({e})\n{}",
                        slave.log()
                    );
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
        }
    }

    fn latest(&self) -> Option<State> {
        self.states.lock().unwrap().last().map(|(_, s)| *s)
    }

    fn count(&self) -> usize {
        self.states.lock().unwrap().len()
    }

    /// Waits until states flow (the slave and the watcher both reached the router).
    fn wait_for_states(&self, slave: &Slave, router: Option<&Router>) -> State {
        let deadline = Instant::now() + Duration::from_secs(30);
        while self.count() < 20 {
            assert!(
                Instant::now() < deadline,
                "no states reached the watcher\nslave:\n{}\nrouter:\n{}",
                slave.log(),
                router.map(Router::log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        self.latest().unwrap()
    }
}

/// The slave as the watcher sees it now (after a moment for the last messages to land).
fn settle(watch: &Watcher) -> State {
    std::thread::sleep(Duration::from_millis(400));
    watch.latest().unwrap()
}

/// Asserts that `attempt` changed nothing at the slave since `before`.
fn assert_untouched(attempt: &str, watch: &Watcher, slave: &Slave, before: &State, sent: u64) {
    let now = settle(watch);
    let commands = slave.fresh_commands();
    eprintln!(
        "{attempt}: {sent} commands published; slave counts {commands} received, counters \
         {:?}, mode {:?}",
        now.counters, now.mode
    );
    assert_eq!(
        commands,
        0,
        "{attempt}: the slave received commands\n{}",
        slave.log()
    );
    assert_eq!(
        now.counters, before.counters,
        "{attempt}: the slave's counters moved"
    );
    assert_ne!(now.mode, SlaveMode::Engaged, "{attempt}: the slave engaged");
    let moved = now
        .q_rad
        .iter()
        .zip(before.q_rad)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(moved < 1e-6, "{attempt}: the arm moved by {moved} rad");
}

/// Every attempt that must not reach the slave, over `proto`, against `endpoint`: sessions
/// built on the shipped master file `base` (whose endpoint is `from`).
#[allow(clippy::too_many_arguments)]
fn attempts_fail(
    rt: &tokio::runtime::Runtime,
    certs: &Certs,
    base: &str,
    from: &str,
    endpoint: &str,
    proto: &str,
    watch: &Watcher,
    slave: &Slave,
    before: &State,
) {
    let cases: Vec<(&str, PathBuf, bool)> = vec![
        (
            "no certificate",
            certs.install("none", "good", None, "master"),
            false,
        ),
        (
            "a certificate of another CA (teleop-master-alice)",
            certs.install("rogue-alice", "rogue", Some("master-alice"), "master"),
            true,
        ),
        (
            "an expired certificate (teleop-master-alice)",
            certs.install("expired-alice", "expired", Some("master-alice"), "master"),
            true,
        ),
        (
            "a valid certificate no rule names (teleop-master-mallory)",
            certs.install("mallory", "good", Some("master-mallory"), "master"),
            true,
        ),
        (
            "the slave's own certificate (teleop-slave-baxter)",
            certs.install("slave-as-master", "good", Some("slave-baxter"), "master"),
            true,
        ),
    ];
    for (what, dir, has_cert) in cases {
        let attempt = format!("{proto}, {what}");
        let config = session_config(base, from, endpoint, &dir, has_cert);
        let sent = match open(rt, config) {
            Ok(session) => {
                let sent = flood(
                    rt,
                    &session,
                    &keys().cmd(),
                    Duration::from_millis(1500),
                    |i| command(1_000_000 + i),
                );
                let _ = session.close().wait();
                eprintln!("{attempt}: the session opened");
                sent
            }
            Err(e) => {
                eprintln!("{attempt}: no session ({e})");
                0
            }
        };
        assert_untouched(&attempt, watch, slave, before, sent);
    }
}

/// Tries to publish forged states with `dir`'s certificate: the watcher must see none.
fn forged_states_fail(
    rt: &tokio::runtime::Runtime,
    config: zenoh::Config,
    what: &str,
    watch: &Watcher,
) {
    const MARK: u64 = 4_242_424_242;
    let session = open(rt, config).expect("a master's certificate connects");
    let sent = flood(
        rt,
        &session,
        &keys().state(),
        Duration::from_millis(1000),
        |i| {
            encode_to_vec(&State {
                seq: MARK + i,
                q_rad: [1.0; 7],
                ..State::default()
            })
            .unwrap()
        },
    );
    let _ = session.close().wait();
    std::thread::sleep(Duration::from_millis(300));
    let forged = watch
        .states
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, s)| s.seq >= MARK)
        .count();
    eprintln!("{what}: {sent} forged states published, {forged} seen by the watcher");
    assert!(sent > 0, "{what}: the forger's session published nothing");
    assert_eq!(forged, 0, "{what}: forged states reached a master");
}

/// A get on the admin space from a master's session: no answer from the router (or through
/// it).
fn admin_space_closed(rt: &tokio::runtime::Runtime, config: zenoh::Config, what: &str) {
    let session = open(rt, config).expect("a master's certificate connects");
    let answers = rt.block_on(async {
        let replies = session
            .get("@/**")
            .timeout(Duration::from_secs(2))
            .await
            .unwrap();
        // A session answers about itself (`@/<its zid>/session/**`); anything else came
        // from across the link.
        let own = format!("@/{}/", session.zid());
        let mut n = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let key = sample.key_expr().to_string();
                if !key.starts_with(&own) {
                    n.push(key);
                }
            }
        }
        n
    });
    let _ = session.close().wait();
    eprintln!(
        "{what}: {} answers from the admin space {answers:?}",
        answers.len()
    );
    assert!(answers.is_empty(), "{what}: the admin space answered");
}

/// The legitimate master's certificate delivers commands (the positive control), while a
/// second master's session subscribed to the command key sees none of them.
fn master_delivers(
    rt: &tokio::runtime::Runtime,
    config: zenoh::Config,
    eavesdropper: Option<zenoh::Config>,
    what: &str,
    slave: &Slave,
) -> u64 {
    let before = slave.fresh_commands();
    let overheard = Arc::new(Mutex::new(0u64));
    let spy = eavesdropper.map(|c| {
        let spy = open(rt, c).expect("a master's certificate connects");
        let subs: Vec<_> = [keys().cmd(), "teleop/**".to_owned()]
            .into_iter()
            .map(|k| {
                let count = Arc::clone(&overheard);
                spy.declare_subscriber(k)
                    .callback(move |_| *count.lock().unwrap() += 1)
                    .wait()
                    .unwrap()
            })
            .collect();
        (spy, subs)
    });
    let session = open(rt, config).expect("the master's certificate connects");
    let sent = flood(
        rt,
        &session,
        &keys().cmd(),
        Duration::from_millis(1500),
        |i| command(5_000_000 + i),
    );
    std::thread::sleep(Duration::from_millis(300));
    let _ = session.close().wait();
    let after = slave.fresh_commands();
    let overheard = *overheard.lock().unwrap();
    if let Some((spy, subs)) = spy {
        drop(subs);
        let _ = spy.close().wait();
    }
    eprintln!(
        "{what}: {sent} commands published, the slave counted {} more; another master \
         overheard {overheard}",
        after - before
    );
    assert!(
        sent > 100,
        "{what}: only {sent} commands published in 1.5 s"
    );
    // Measured: every one (105-111 of 105-111, through zenohd and peer to peer, over QUIC
    // on loopback, which loses nothing). The bound is 95 %, for a command still in flight when the session closes: a
    // rule or a link that drops some of the master's commands fails it.
    let delivered = after - before;
    assert!(
        delivered * 100 >= sent * 95,
        "{what}: the slave counted {delivered} of the legitimate master's {sent} commands\n{}",
        slave.log()
    );
    assert_eq!(
        overheard, 0,
        "{what}: another master's session received the commands"
    );
    after
}

/// `zenohd`, once `openssl` is known to be there too.
fn tools(test: &str) -> Option<PathBuf> {
    openssl(test)?;
    zenohd(test)
}

/// Runs the real `teleop-master` (simulated operator, experiment A) with `master_config`
/// and asserts, from the watcher's states, that the slave engaged for seconds, the hand moved
/// and the arm followed; then stops the slave, which must have counted the commands.
fn experiment_a(
    dir: &Path,
    master_config: &str,
    slave: Slave,
    watch: &Watcher,
    router: Option<&Router>,
    what: &str,
) {
    let master_log = dir.join("master.log");
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Command::new(program("teleop-master").unwrap())
            .args([
                "run",
                "--device",
                "sim",
                "--script",
                "experiment-a",
                "--quiet",
            ])
            .arg("--zenoh-config")
            .arg(write(dir, "master.json5", master_config))
            .args(["--seconds", "14"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&master_log).unwrap()),
    )
    .unwrap();
    let status = master
        .wait_timeout(Duration::from_secs(60))
        .unwrap()
        .expect("the master ends after its script");
    let master_text = std::fs::read_to_string(&master_log).unwrap_or_default();
    let states = watch.states.lock().unwrap().clone();
    let engaged: Vec<&State> = states
        .iter()
        .map(|(_, s)| s)
        .filter(|s| s.mode == SlaveMode::Engaged)
        .collect();
    let span = |k: usize| {
        let v: Vec<f64> = engaged.iter().map(|s| s.ee_pose.position_m[k]).collect();
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    let moved_m = (0..3).map(span).fold(0.0, f64::max);
    let max_err = engaged
        .iter()
        .map(|s| f64::from(s.tracking_error_m))
        .fold(0.0, f64::max);
    eprintln!(
        "{what}: {} engaged states of {}, the hand moved {:.1} mm, tracking \
         error up to {:.1} mm",
        engaged.len(),
        states.len(),
        moved_m * 1e3,
        max_err * 1e3
    );
    assert!(
        status.success(),
        "master: {status}\n{master_text}\nslave:\n{}",
        slave.log()
    );
    // The kinematic slave sends a state per tick (1 kHz by default): several seconds engaged.
    assert!(
        engaged.len() > 2000,
        "the slave was engaged for {} states only\nmaster:\n{master_text}\nslave:\n{}\nrouter:\n{}",
        engaged.len(),
        slave.log(),
        router.map(Router::log).unwrap_or_default()
    );
    assert!(
        moved_m > 0.02,
        "the hand moved only {:.1} mm",
        moved_m * 1e3
    );
    assert!(
        max_err < 0.05,
        "tracking error up to {:.1} mm: the arm did not follow",
        max_err * 1e3
    );
    let received = slave.stop();
    assert!(received > 1000, "the slave counted {received} commands");
}

// --- The tests ----------------------------------------------------------------------------

#[test]
fn the_router_refuses_every_unauthorised_client_and_delivers_the_masters_commands() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("the_router_refuses_every_unauthorised_client") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let router = start_router(&zenohd, &certs, tmp.path());

    let slave_certs = certs.install("slave", "good", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "wan-slave.json5",
        &slave_certs,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let master = || {
        session_config(
            "wan-master.json5",
            "quic/router.example.org:7447",
            &router.endpoint(),
            &alice,
            true,
        )
    };
    let watch = Watcher::start(&rt, master());
    watch.wait_for_states(&slave, Some(&router));
    let before = settle(&watch);
    assert_eq!(slave.fresh_commands(), 0);

    attempts_fail(
        &rt,
        &certs,
        "wan-master.json5",
        "quic/router.example.org:7447",
        &router.endpoint(),
        "quic",
        &watch,
        &slave,
        &before,
    );
    forged_states_fail(&rt, master(), "quic, a master's certificate", &watch);
    admin_space_closed(&rt, master(), "a master's certificate");
    let slave_cert = certs.install("slave-probe", "good", Some("slave-baxter"), "slave");
    admin_space_closed(
        &rt,
        session_config(
            "wan-slave.json5",
            "quic/router.example.org:7447",
            &router.endpoint(),
            &slave_cert,
            true,
        ),
        "the slave's certificate",
    );
    assert_untouched("after every attempt", &watch, &slave, &before, 0);

    let counted = master_delivers(
        &rt,
        master(),
        Some(master()),
        "quic, the master's certificate",
        &slave,
    );
    // No attempt took the router down (a crash there would cut every session off).
    let mut router = router;
    assert!(
        router.child.running(),
        "zenohd exited during the attempts:\n{}",
        router.log()
    );
    let received = slave.stop();
    assert!(
        received >= counted,
        "the slave's final status counts {received} commands, its status line had {counted}"
    );
}

#[test]
fn a_master_is_cut_off_when_its_certificate_expires() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("a_master_is_cut_off_when_its_certificate_expires") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let router = start_router(&zenohd, &certs, tmp.path());
    let slave_certs = certs.install("slave", "good", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "wan-slave.json5",
        &slave_certs,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let watch = Watcher::start(
        &rt,
        session_config(
            "wan-master.json5",
            "quic/router.example.org:7447",
            &router.endpoint(),
            &alice,
            true,
        ),
    );
    watch.wait_for_states(&slave, Some(&router));

    // A certificate of the project's CA for alice that expires 8 s from now.
    let short = tmp.path().join("short");
    std::fs::create_dir_all(&short).unwrap();
    for f in ["ca.pem", "ca-key.pem"] {
        std::fs::copy(tmp.path().join("good").join(f), short.join(f)).unwrap();
    }
    make_certs(
        &short,
        &["--operator", "alice", "--not-after", "+8 seconds"],
    );
    let expires = Instant::now() + Duration::from_secs(8);
    let dir = certs.install("short-alice", "short", Some("master-alice"), "master");
    let sessions = [open(
        &rt,
        session_config(
            "wan-master.json5",
            "quic/router.example.org:7447",
            &router.endpoint(),
            &dir,
            true,
        ),
    )
    .unwrap_or_else(|e| panic!("a certificate still valid connects: {e}"))];
    let mut seq = 9_000_000;
    let mut publish_for = |d: Duration| {
        let end = Instant::now() + d;
        while Instant::now() < end {
            for s in &sessions {
                let _ = s.put(keys().cmd(), command(seq)).wait();
                seq += 1;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    publish_for(Duration::from_secs(2));
    let while_valid = slave.fresh_commands();
    assert!(while_valid > 0, "the master delivered nothing while valid");
    // Past the expiry (plus a margin), the link must be gone: later commands do not arrive.
    publish_for(expires.saturating_duration_since(Instant::now()) + Duration::from_secs(2));
    let at_expiry = slave.fresh_commands();
    publish_for(Duration::from_secs(3));
    let after = slave.fresh_commands();
    eprintln!(
        "commands counted: {while_valid} while valid, {at_expiry} just after expiry, {after} \
         3 s later"
    );
    assert_eq!(
        after, at_expiry,
        "commands of an expired certificate still arrive: the link outlived it"
    );
    for s in sessions {
        let _ = s.close().wait();
    }
    slave.stop();
}

#[test]
fn the_real_master_and_slave_engage_and_track_through_the_router_over_quic() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("the_real_master_and_slave_engage_and_track_through_the_router")
    else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let router = start_router(&zenohd, &certs, tmp.path());
    let slave_certs = certs.install("slave", "good", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "wan-slave.json5",
        &slave_certs,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let master_config = rewritten(
        "wan-master.json5",
        &alice,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let watch = Watcher::start(
        &rt,
        session_config(
            "wan-master.json5",
            "quic/router.example.org:7447",
            &router.endpoint(),
            &alice,
            true,
        ),
    );
    watch.wait_for_states(&slave, Some(&router));

    experiment_a(
        tmp.path(),
        &master_config,
        slave,
        &watch,
        Some(&router),
        "through zenohd over QUIC",
    );
}

/// Issue #25's hijack through the router: the slave's certificate may subscribe to `cmd`
/// (the slave must), so a stolen slave key reads the operator's commands, session id and
/// all; an operator's certificate may put on `cmd`. Together they moved the arm 155–161 mm
/// off its path under protocol version 4. Since version 5 the injected commands fail their
/// tag: the slave counts every one as unauthenticated, and the arm stays on the real
/// master's path (within 1 mm of its tracking error without the attack).
#[test]
fn a_slave_certificate_reading_and_an_operator_certificate_injecting_cannot_command() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("a_slave_certificate_reading_and_an_operator_certificate_injecting")
    else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let router = start_router(&zenohd, &certs, tmp.path());
    let on_router = |file: &str, dir: &Path| {
        session_config(
            file,
            "quic/router.example.org:7447",
            &router.endpoint(),
            dir,
            true,
        )
    };
    let slave_certs = certs.install("slave", "good", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "wan-slave.json5",
        &slave_certs,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let watch = Watcher::start(&rt, on_router("wan-master.json5", &alice));
    watch.wait_for_states(&slave, Some(&router));
    let master_config = rewritten(
        "wan-master.json5",
        &alice,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let _master = ChildGuard::spawn(
        "teleop-master",
        Command::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--script", "circle", "--quiet"])
            .arg("--zenoh-config")
            .arg(write(tmp.path(), "master.json5", &master_config))
            .args(["--seconds", "40"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let engaged = |watch: &Watcher| watch.latest().is_some_and(|s| s.mode == SlaveMode::Engaged);
    let deadline = Instant::now() + Duration::from_secs(40);
    while !engaged(&watch) {
        assert!(
            Instant::now() < deadline,
            "the real master never engaged\n{}",
            slave.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let window_error_m = |from: Instant, until: Instant| {
        watch
            .states
            .lock()
            .unwrap()
            .iter()
            .filter(|(t, _)| *t >= from && *t <= until)
            .map(|(_, s)| s.tracking_error_m)
            .fold(0.0f32, f32::max)
    };
    std::thread::sleep(Duration::from_millis(500));
    let reference_from = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let mut ref_error_m = window_error_m(reference_from, Instant::now());
    let before = watch.latest().unwrap();

    // The slave's certificate (a second, stolen copy) reads the commands off the router.
    let thief = certs.install("slave-thief", "good", Some("slave-baxter"), "slave");
    let reader = open(&rt, on_router("wan-slave.json5", &thief)).expect("the slave's certificate");
    let seen: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let sink = Arc::clone(&seen);
    let _sub = reader
        .declare_subscriber(keys().cmd())
        .callback(move |s| *sink.lock().unwrap() = Some(s.payload().to_bytes().to_vec()))
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let sniffed = loop {
        if let Some(b) = seen.lock().unwrap().clone() {
            break b;
        }
        assert!(
            Instant::now() < deadline,
            "the slave's certificate read no command"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let stolen: teleop_protocol::Command = decode(&sniffed).unwrap();

    // An operator's certificate (another session with alice's) injects under the sniffed id.
    let injector = open(&rt, on_router("wan-master.json5", &alice)).expect("alice's certificate");
    let mut far = stolen.pose;
    far.position_m[2] += 0.15;
    let tag = sniffed[sniffed.len() - 16..].to_vec();
    let attack_from = Instant::now();
    let sent = flood(&rt, &injector, &keys().cmd(), Duration::from_secs(2), |n| {
        let mut bytes = encode_to_vec(&teleop_protocol::Command {
            seq: stolen.seq + 1_000_000 + n,
            sent_ns: stolen.sent_ns + n * 10_000_000,
            pose: far,
            engage_epoch: stolen.engage_epoch + 1 + (n / 50) as u32,
            ..stolen
        })
        .unwrap();
        let at = bytes.len() - 16;
        bytes[at..].copy_from_slice(&tag);
        bytes
    });
    let attack_until = Instant::now();
    std::thread::sleep(Duration::from_millis(1500));
    ref_error_m = ref_error_m.max(window_error_m(
        attack_until + Duration::from_millis(100),
        Instant::now(),
    ));
    let attack_error_m = window_error_m(attack_from, attack_until);
    let after = watch.latest().unwrap();
    eprintln!(
        "through the router: {sent} injected; unauthenticated {} → {}; tracking error without \
         the attack {:.2} mm, during it {:.2} mm",
        before.counters.unauthenticated,
        after.counters.unauthenticated,
        ref_error_m * 1e3,
        attack_error_m * 1e3
    );
    for (t, s) in watch.states.lock().unwrap().iter() {
        if *t >= attack_from && *t <= attack_until {
            assert_eq!(s.mode, SlaveMode::Engaged, "the operator lost the arm");
            assert_eq!(s.session_tag, before.session_tag, "the session changed");
            assert!(
                s.echo_seq < stolen.seq + 1_000_000,
                "the slave applied an injected command"
            );
        }
    }
    assert!(
        attack_error_m <= ref_error_m + 1e-3,
        "the arm left the master's path: {:.2} mm against {:.2} mm",
        attack_error_m * 1e3,
        ref_error_m * 1e3
    );
    assert_eq!(
        u64::from(after.counters.unauthenticated - before.counters.unauthenticated),
        sent,
        "every injected command counted as unauthenticated"
    );
    assert!(
        after.echo_seq > before.echo_seq,
        "the master's commands stopped"
    );
    let _ = injector.close().wait();
    let _ = reader.close().wait();
}

/// How long the soak's master runs. Two and a half minutes: with the certificates, zenohd's
/// start and the teardown (about 10 s) the test adds under 3 minutes to CI, which is what it
/// may take (measured: 152 s for the whole test). That is about 74,000 states and 97,000
/// commands through the router's QUIC links and its access control at the programs' own
/// rates, where a flapping token or a dying link shows as a lost token, a second handshake
/// or a gap in the states, and an abort as an exit without the summary.
const SOAK_S: f64 = 150.0;

/// The longest the watcher may go without a state during the soak. Measured 18 and 20 ms
/// (the slave's own loop peaked at 10 ms); the bound is about twice that. A link that drops and
/// comes back, or a token lost and found, is a silence of the link lease (seconds).
const SOAK_MAX_GAP: Duration = Duration::from_millis(40);

/// What the soak's watcher keeps of the slave's states (150 s of them are too many to keep):
/// counts, the longest silence, and the engaged stretch.
#[derive(Debug, Default)]
struct SoakStates {
    count: u64,
    engaged: u64,
    last: Option<Instant>,
    longest_gap: Duration,
    first_engaged: Option<Instant>,
    last_engaged: Option<Instant>,
    /// States not Engaged between two Engaged ones: the arm left Engaged and came back.
    left_engaged: u64,
    /// States not Engaged since the last Engaged one (the session's end, unless another
    /// Engaged state follows).
    pending_not_engaged: u64,
}

impl SoakStates {
    fn add(&mut self, now: Instant, s: &State) {
        self.count += 1;
        if let Some(last) = self.last {
            self.longest_gap = self.longest_gap.max(now - last);
        }
        self.last = Some(now);
        if s.mode == SlaveMode::Engaged {
            self.engaged += 1;
            self.first_engaged.get_or_insert(now);
            self.last_engaged = Some(now);
            self.left_engaged += std::mem::take(&mut self.pending_not_engaged);
        } else if self.first_engaged.is_some() {
            self.pending_not_engaged += 1;
        }
    }
}

/// An operator for `--recording` (the sim device follows it): a slow circle around the
/// default centre for the whole soak, the operator button held from 0.5 s on.
fn soak_operator_csv(path: &Path, seconds: f64) {
    use std::fmt::Write as _;
    let c = teleop_kinematics::omni::geometry::wrist_position_device_m(
        &teleop_master::device::sim::script::DEFAULT_CENTER_Q_RAD,
    );
    let mut out = String::from("t_s,x_m,y_m,z_m,button1,button2\n");
    let mut t = 0.0;
    while t <= seconds {
        let a = std::f64::consts::TAU * t / 8.0;
        let _ = writeln!(
            out,
            "{t:.3},{},{},{},{},0",
            c.x + 0.015 * a.sin(),
            c.y + 0.015 * (1.0 - a.cos()),
            c.z,
            u8::from(t >= 0.5)
        );
        t += 0.01;
    }
    std::fs::write(path, out).unwrap();
}

/// The lines of `log` containing `needle`.
fn lines_with<'a>(log: &'a str, needle: &str) -> Vec<&'a str> {
    log.lines().filter(|l| l.contains(needle)).collect()
}

/// `field=N` of a log line.
fn field(line: &str, name: &str) -> Option<u64> {
    let (_, rest) = line.split_once(&format!(" {name}="))?;
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// The QUIC soak (issue #2557 is why the shipped files use QUIC only): zenohd with the
/// shipped router file, the real slave and the real master through it over QUIC, for
/// [`SOAK_S`] of an engaged session. Over `tls/` the programs aborted (`memory allocation of
/// … bytes failed` in rustls) and tokens flapped under this load; here nothing may: both
/// programs exit cleanly with their summaries and zenohd still runs, neither side loses the
/// other's liveliness token while the session lasts, the master handshakes once, and the arm
/// is engaged from the operator's press to the master's end. The same test with the router
/// and both files on `tls/` instead saw the master lose the slave's token 850 and 663 times
/// in two runs (826 and 656 handshakes), and fails.
#[test]
fn a_quic_soak_through_the_router_has_no_abort_no_token_loss_and_stays_engaged() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("a_quic_soak_through_the_router") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let mut router = start_router(&zenohd, &certs, tmp.path());
    let slave_certs = certs.install("slave", "good", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "wan-slave.json5",
        &slave_certs,
        &[("quic/router.example.org:7447", router.endpoint())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let config = |file: &str| {
        rewritten(
            file,
            &alice,
            &[("quic/router.example.org:7447", router.endpoint())],
        )
    };
    let master_config = write(tmp.path(), "master.json5", &config("wan-master.json5"));

    // The watcher: another master's session through the router, subscribed to the states.
    let watch_session = open(
        &rt,
        session_config(
            "wan-master.json5",
            "quic/router.example.org:7447",
            &router.endpoint(),
            &alice,
            true,
        ),
    )
    .expect("the watcher (a master's certificate) connects");
    let seen: Arc<Mutex<SoakStates>> = Arc::default();
    let sink = Arc::clone(&seen);
    let _sub = watch_session
        .declare_subscriber(keys().state())
        .callback(move |sample| {
            if let Ok(st) = decode::<State>(&sample.payload().to_bytes()) {
                sink.lock().unwrap().add(Instant::now(), &st);
            }
        })
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while seen.lock().unwrap().count < 20 {
        assert!(
            Instant::now() < deadline,
            "no states reached the watcher\nslave:\n{}\nrouter:\n{}",
            slave.log(),
            router.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    let operator = tmp.path().join("operator.csv");
    soak_operator_csv(&operator, SOAK_S + 1.0);
    let (master_log, master_out, summary) = (
        tmp.path().join("master.log"),
        tmp.path().join("master.out"),
        tmp.path().join("summary.json"),
    );
    let started = Instant::now();
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Command::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--quiet", "--recording"])
            .arg(&operator)
            .arg("--zenoh-config")
            .arg(&master_config)
            .args(["--seconds", &SOAK_S.to_string(), "--summary-json"])
            .arg(&summary)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&master_out).unwrap())
            .stderr(std::fs::File::create(&master_log).unwrap()),
    )
    .unwrap();
    let status = master
        .wait_timeout(Duration::from_secs_f64(SOAK_S + 60.0))
        .unwrap()
        .expect("the master ends after --seconds");
    let ended = Instant::now();
    let ran_s = (ended - started).as_secs_f64();
    std::thread::sleep(Duration::from_millis(500));
    let router_alive = router.child.running();
    let master_text = std::fs::read_to_string(&master_log).unwrap_or_default();
    let master_stdout = std::fs::read_to_string(&master_out).unwrap_or_default();
    let slave_log_at_end = slave.log();
    let context = || {
        format!(
            "master (exit {status}):\n{master_text}\n{master_stdout}\nslave:\n{}\nrouter:\n{}",
            slave.log(),
            router.log()
        )
    };

    // No abort: the master exited 0 with its summary, the slave exits 0 on SIGINT with its
    // final status line, and zenohd still runs.
    assert!(
        status.success(),
        "the master did not exit cleanly\n{}",
        context()
    );
    assert!(
        master_stdout.contains("ran ") && summary.is_file(),
        "the master's summary is missing\n{}",
        context()
    );
    assert!(router_alive, "zenohd died\n{}", context());
    for (who, log) in [
        ("master", master_text.as_str()),
        ("slave", slave_log_at_end.as_str()),
    ] {
        // The abort of issue #2557 (`memory allocation of 94000000000000 bytes failed`;
        // the programs' own warning about `tls/` quotes it without a number), a panic, an
        // error.
        let abort = |l: &&str| {
            l.split("memory allocation of ")
                .skip(1)
                .any(|rest| rest.starts_with(|c: char| c.is_ascii_digit()))
        };
        let aborts: Vec<&str> = log.lines().filter(abort).collect();
        assert!(
            aborts.is_empty(),
            "{who} aborted: {aborts:?}\n{}",
            context()
        );
        for bad in ["panicked", "ERROR"] {
            assert!(
                lines_with(log, bad).is_empty(),
                "{who} logged {bad:?}: {:?}\n{}",
                lines_with(log, bad),
                context()
            );
        }
    }

    // No token lost while the session lasted: the master never lost the slave's, and the
    // slave lost a master's token once, at the master's clean exit, after its release.
    for lost in ["peer lost", "slave lost"] {
        assert!(
            lines_with(&master_text, lost).is_empty(),
            "the master logged {lost:?}\n{}",
            context()
        );
    }
    assert_eq!(
        lines_with(&master_text, "handshake accepted").len(),
        1,
        "the master handshook more than once\n{}",
        context()
    );
    let released = slave_log_at_end
        .find("the master released the session")
        .unwrap_or_else(|| {
            panic!(
                "the master's release never reached the slave\n{}",
                context()
            )
        });
    let during = &slave_log_at_end[..released];
    for lost in [
        "master token lost",
        "no master present",
        "the master holding the session is lost",
        "watchdog",
    ] {
        assert!(
            lines_with(during, lost).is_empty(),
            "the slave logged {lost:?} during the session: {:?}\n{}",
            lines_with(during, lost),
            context()
        );
    }
    let context = context();
    let (slave_status, stopped) = slave.stop_with_log();
    assert!(
        slave_status.success(),
        "the slave did not exit cleanly: {slave_status}\n{stopped}\n{context}"
    );
    assert!(
        stopped.contains("stopped: arm held"),
        "the slave's summary is missing\n{stopped}"
    );
    let last_status = stopped
        .lines()
        .rev()
        .find(|l| l.contains(" handshakes="))
        .unwrap_or_else(|| panic!("the slave's final status line is missing\n{stopped}"));
    eprintln!("slave's final status: {last_status}");
    assert_eq!(field(last_status, "handshakes"), Some(1), "{last_status}");
    assert_eq!(
        field(last_status, "master_tokens_lost"),
        Some(1),
        "only the master's exit may take its token: {last_status}"
    );

    // Engaged from the press to the end.
    let s = seen.lock().unwrap();
    let (first, last) = (s.first_engaged.unwrap(), s.last_engaged.unwrap());
    let engaged_s = (last - first).as_secs_f64();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    eprintln!(
        "soak: master ran {ran_s:.1} s; {} states seen, {} engaged over {engaged_s:.1} s, longest \
         gap {:.0} ms, {} non-engaged states inside the engaged stretch; master: {} commands \
         sent, {} states received, {} lost, engage epoch {}",
        s.count,
        s.engaged,
        s.longest_gap.as_secs_f64() * 1e3,
        s.left_engaged,
        json["commands_sent"],
        json["states_received"],
        json["states_lost"],
        json["final_engage_epoch"],
    );
    assert_eq!(
        s.left_engaged, 0,
        "the slave left Engaged during the session"
    );
    assert!(
        s.longest_gap <= SOAK_MAX_GAP,
        "{:.0} ms without a state (bound {:.0} ms)",
        s.longest_gap.as_secs_f64() * 1e3,
        SOAK_MAX_GAP.as_secs_f64() * 1e3
    );
    assert!(
        engaged_s > SOAK_S - 5.0,
        "engaged for {engaged_s:.1} s of the {SOAK_S} s session"
    );
    assert!(
        ended.saturating_duration_since(last) < Duration::from_secs(2),
        "the last engaged state came {:.1} s before the master's end",
        (ended - last).as_secs_f64()
    );
    assert_eq!(
        json["final_engage_epoch"],
        serde_json::json!(1),
        "one press, one engagement"
    );
}

#[test]
fn the_lan_slave_refuses_every_unauthorised_peer_and_obeys_the_master() {
    let _serial = one_at_a_time();
    let Some(_) = openssl("the_lan_slave_refuses_every_unauthorised_peer") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let port = free_udp_port().unwrap();
    let endpoint = format!("quic/127.0.0.1:{port}");
    let slave_certs = certs.install("lan-slave", "lan", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "lan-slave.json5",
        &slave_certs,
        &[("quic/0.0.0.0:7447", endpoint.clone())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let master = || {
        session_config(
            "lan-master.json5",
            "quic/robot-pc.local:7447",
            &endpoint,
            &alice,
            true,
        )
    };
    let watch = Watcher::start_when_listening(&rt, master, &slave);
    watch.wait_for_states(&slave, None);
    let before = settle(&watch);
    attempts_fail(
        &rt,
        &certs,
        "lan-master.json5",
        "quic/robot-pc.local:7447",
        &endpoint,
        "quic (LAN)",
        &watch,
        &slave,
        &before,
    );
    // (Peers do not forward one another's messages, so there is no third party on a LAN to
    // forge states for or to eavesdrop through the slave.)
    let counted = master_delivers(
        &rt,
        master(),
        None,
        "quic (LAN), the master's certificate",
        &slave,
    );
    let received = slave.stop();
    assert!(
        received >= counted,
        "the slave's final status counts {received} commands, its status line had {counted}"
    );
}

#[test]
fn the_real_master_and_slave_engage_and_track_over_the_lan_pair() {
    let _serial = one_at_a_time();
    let Some(_) = openssl("the_real_master_and_slave_engage_and_track_over_the_lan_pair") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let endpoint = format!("quic/127.0.0.1:{}", free_udp_port().unwrap());
    let slave_certs = certs.install("lan-slave", "lan", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "lan-slave.json5",
        &slave_certs,
        &[("quic/0.0.0.0:7447", endpoint.clone())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let alice = certs.install("alice", "good", Some("master-alice"), "master");
    let master_config = rewritten(
        "lan-master.json5",
        &alice,
        &[("quic/robot-pc.local:7447", endpoint.clone())],
    );
    let watch = Watcher::start_when_listening(
        &rt,
        || {
            session_config(
                "lan-master.json5",
                "quic/robot-pc.local:7447",
                &endpoint,
                &alice,
                true,
            )
        },
        &slave,
    );
    watch.wait_for_states(&slave, None);
    experiment_a(
        tmp.path(),
        &master_config,
        slave,
        &watch,
        None,
        "LAN, mutual TLS",
    );
}

#[test]
fn the_real_master_and_slave_engage_and_track_over_plain_udp_under_its_access_control() {
    let _serial = one_at_a_time();
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let (udp, tcp) = (free_udp_port().unwrap(), free_tcp_port().unwrap());
    let read = |f: &str| std::fs::read_to_string(deploy(&format!("zenoh/{f}"))).unwrap();
    let slave_config = with_endpoints(
        read("lan-udp-plaintext-slave.json5"),
        &[
            ("udp/0.0.0.0:7447", format!("udp/127.0.0.1:{udp}")),
            ("tcp/0.0.0.0:7447", format!("tcp/127.0.0.1:{tcp}")),
        ],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let master_file = read("lan-udp-plaintext-master.json5");
    let master_config = with_endpoints(
        master_file.clone(),
        &[("udp/robot-pc.local:7447", format!("udp/127.0.0.1:{udp}"))],
    );
    // The watcher is any peer, through the slave's TCP listener.
    let watcher_config = || {
        let text = with_endpoints(
            master_file.clone(),
            &[("udp/robot-pc.local:7447", format!("tcp/127.0.0.1:{tcp}"))],
        );
        let mut c = zenoh::Config::from_json5(&text).unwrap();
        c.insert_json5("connect/timeout_ms", "3000").unwrap();
        c.insert_json5("connect/exit_on_failure", "true").unwrap();
        c
    };
    let watch = Watcher::start_when_listening(&rt, watcher_config, &slave);
    watch.wait_for_states(&slave, None);
    experiment_a(
        tmp.path(),
        &master_config,
        slave,
        &watch,
        None,
        "LAN, plain UDP",
    );
}

/// Issue 26: a master whose certificate the slave's access rules do not name connects (the
/// CA is the project's) but sees no slave; it says so, names the rules as a cause, and
/// gives up within a second of its timeout. The same master with the operator's certificate
/// the rules name, for a slave of the other arm, is told which slave is there.
#[test]
fn a_master_the_access_rules_refuse_is_told_it_sees_no_slave_and_one_of_another_arm_is_listed() {
    let _serial = one_at_a_time();
    let Some(_) = openssl(
        "a_master_the_access_rules_refuse_is_told_it_sees_no_slave_and_one_of_another_arm_is_listed",
    ) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let certs = Certs::make(tmp.path());
    let port = free_udp_port().unwrap();
    let endpoint = format!("quic/127.0.0.1:{port}");
    let slave_certs = certs.install("lan-slave", "lan", Some("slave-baxter"), "slave");
    let slave_config = rewritten(
        "lan-slave.json5",
        &slave_certs,
        &[("quic/0.0.0.0:7447", endpoint.clone())],
    );
    let slave = Slave::start(&write(tmp.path(), "slave.json5", &slave_config), tmp.path());
    let deadline = Instant::now() + Duration::from_secs(30);
    while !udp_bound(port) {
        assert!(
            Instant::now() < deadline,
            "the slave never listened\n{}",
            slave.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // The slave listens a moment before its session declares its token.
    std::thread::sleep(Duration::from_millis(500));
    let master = |name: &str, stem: &str, arm: &str| {
        let installed = certs.install(name, "good", Some(stem), "master");
        let config = rewritten(
            "lan-master.json5",
            &installed,
            &[("quic/robot-pc.local:7447", endpoint.clone())],
        );
        let zenoh = write(tmp.path(), &format!("{name}.json5"), &config);
        let toml = write(
            tmp.path(),
            &format!("{name}.toml"),
            &format!("[link]\nrobot = \"baxter\"\narm = \"{arm}\"\n"),
        );
        let started = Instant::now();
        let out = Command::new(program("teleop-master").unwrap())
            .args(["run", "--quiet", "--connect-timeout", "3", "--config"])
            .arg(&toml)
            .arg("--zenoh-config")
            .arg(&zenoh)
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        (out.status.code(), stderr, started.elapsed().as_secs_f64())
    };
    // The slave drives the left arm (its default side).
    for (name, stem, arm, cause) in [
        (
            "mallory",
            "master-mallory",
            "left",
            "connected to 1 zenoh peer(s), but none declares a slave for baxter/left \
             (protocol v6) (a router with no slave behind it, or access rules that do not \
             admit this master's certificate)",
        ),
        (
            "alice",
            "master-alice",
            "right",
            "no slave for baxter/right (protocol v6) on the network; slaves seen: \
             baxter/left (protocol v6)",
        ),
    ] {
        let (code, stderr, took) = master(name, stem, arm);
        let error = stderr.lines().last().unwrap_or("");
        eprintln!("{name}: exited after {took:.2} s");
        assert_eq!(code, Some(5), "{name}\n{stderr}\n{}", slave.log());
        assert!(error.contains(cause), "{name}: {cause:?} not in\n{error}");
        // Timeout 3 s; measured 3.3 s (process start, a QUIC handshake, the diagnosis).
        assert!(
            took < 4.0,
            "{name}: exited {took:.2} s after its start\n{stderr}"
        );
    }
    slave.stop();
}
