//! Per-arm, per-robot authority from one policy file (issue #28), judged at the slaves.
//!
//! A lab of two Baxters and four operators: `alpha` runs both arms, `bravo` its left; alice
//! commands alpha's left arm and watches bravo, bob commands alpha's right arm and bravo's
//! left, carol only watches alpha, mallory holds a certificate of the lab's CA that the
//! policy does not name. `teleop-lab deploy policy` turns the policy into the router's
//! configuration, the three slaves' configurations and the certificate script; the test
//! issues the certificates with that script, starts a real zenohd on the generated file and
//! the three real slaves on theirs, and then:
//!
//! - every operator publishes commands to every arm: each slave's count of received commands
//!   rises for the operator who may command it and for nobody else;
//! - every operator subscribes to every arm's states, one key at a time and with `teleop/**`
//!   (a declaration wider than its rules, which gets nothing): each reads exactly the arms of
//!   the robots the policy gives them;
//! - the real master of an operator on an arm that is not theirs (bob on alpha's left) never
//!   gets a session: the slave never engages and its arm does not move; alice's real master on
//!   the same arm engages and moves it;
//! - with the router's rules switched off (the generated file with its access control
//!   disabled), each slave's generated operator list alone still refuses bob's real master on
//!   alice's arm.
//!
//! Each check was seen to fail with its protection removed (deploy/README.md's table): with the
//! generated router file at default allow, alice reads alpha's right arm; with one rule
//! widened from `alpha/right/cmd` to `alpha/*/cmd`, bob's commands reach alice's slave.
//!
//! Needs `openssl` and `zenohd` 1.10.2 (`deploy_common`; `.ci/setup` installs both) and the
//! built `teleop-slave` and `teleop-master`.

mod deploy_common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use deploy_common::processes::{command, flood, open, runtime, write, Router, Slave};
use deploy_common::{deploy, openssl, replace, zenohd};
use teleop_lab::programs::{free_udp_port, program, ChildGuard};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::{decode, SlaveMode, State};
use zenoh::Wait;

static SERIAL: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// The lab's arms, as `(robot, arm)`.
const ARMS: [(&str, &str); 3] = [("alpha", "left"), ("alpha", "right"), ("bravo", "left")];

/// Who may command which arm, and who may read which: the policy below, written out.
fn may_command(operator: &str, arm: (&str, &str)) -> bool {
    matches!(
        (operator, arm),
        ("alice", ("alpha", "left")) | ("bob", ("alpha", "right")) | ("bob", ("bravo", "left"))
    )
}

fn may_read(operator: &str, arm: (&str, &str)) -> bool {
    may_command(operator, arm)
        || matches!((operator, arm.0), ("alice", "bravo") | ("carol", "alpha"))
}

const OPERATORS: [&str; 4] = ["alice", "bob", "carol", "mallory"];

fn policy(alice_key: &str, bob_key: &str) -> String {
    format!(
        r#"# Two Baxters, three operators.
router = ["127.0.0.1"]

[[robot]]
name = "alpha"

[[robot]]
name = "bravo"
arms = ["left"]

[[operator]]
name = "alice"
key = "{alice_key}"
command = ["alpha/left"]
watch = ["bravo"]

[[operator]]
name = "bob"
key = "{bob_key}"
command = ["alpha/right", "bravo/left"]

[[operator]]
name = "carol"
watch = ["alpha"]
"#
    )
}

/// The generated files, the certificates they list and the machines' folders.
struct Lab {
    dir: PathBuf,
    generated: PathBuf,
    ca: PathBuf,
}

impl Lab {
    /// Keys, policy, `teleop-lab deploy policy`, then the generated certificate script (and
    /// mallory's certificate, which the policy does not name, from the same CA).
    fn make(dir: &Path) -> Lab {
        let key = |name: &str| {
            teleop_protocol::auth::files::keygen(Some(&dir.join(format!("{name}.key"))), None, name)
                .unwrap()
        };
        let text = policy(&key("alice"), &key("bob"));
        let file = write(dir, "lab-policy.toml", &text);
        let generated = dir.join("generated");
        use teleop_lab::cli::deploy_policy::{run, DeployArgs, DeployCommand, PolicyArgs};
        run(DeployArgs {
            command: DeployCommand::Policy(PolicyArgs {
                file,
                out: generated.clone(),
            }),
        })
        .expect("deploy policy");
        let ca = dir.join("ca");
        let out = Command::new("bash")
            .arg(generated.join("make-certs.sh"))
            .arg(&ca)
            .env("MAKE_CERTS", deploy("certs/make-certs.sh"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "the generated make-certs.sh failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        deploy_common::make_certs(&ca, &["--operator", "mallory"]);
        Lab {
            dir: dir.to_path_buf(),
            generated,
            ca,
        }
    }

    fn generated(&self, name: &str) -> String {
        std::fs::read_to_string(self.generated.join(name)).unwrap()
    }

    /// A machine's certificate folder: `ca.pem` and `stem.pem`, `stem-key.pem` as
    /// `role.pem`, `role-key.pem`.
    fn install(&self, stem: &str, role: &str) -> PathBuf {
        let dir = self.dir.join("installed").join(stem);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::copy(self.ca.join("ca.pem"), dir.join("ca.pem")).unwrap();
        for (from, to) in [
            (format!("{stem}.pem"), format!("{role}.pem")),
            (format!("{stem}-key.pem"), format!("{role}-key.pem")),
        ] {
            std::fs::copy(self.ca.join(from), dir.join(to)).unwrap();
        }
        dir
    }

    /// zenohd on the generated file, its certificate folder and port rewritten; `edit` may
    /// change the file first (the protection-removal variant).
    fn router(&self, zenohd: &Path, name: &str, edit: impl Fn(String) -> String) -> Router {
        let certs = self.install("router", "router");
        let port = free_udp_port().unwrap();
        let text = self.generated("zenohd.json5");
        let text = replace(
            &text,
            "/etc/teleop/certs/",
            &format!("{}/", certs.display()),
        );
        let text = replace(
            &text,
            "quic/0.0.0.0:7447",
            &format!("quic/127.0.0.1:{port}"),
        );
        let config = write(&self.dir, &format!("{name}.json5"), &edit(text));
        Router::start(zenohd, &config, port, &self.dir, name)
    }

    /// A client file for `stem`'s certificate (`base`: a shipped client file) on `router`.
    fn client_config(&self, base: &str, stem: &str, role: &str, router: &Router) -> String {
        let certs = self.install(stem, role);
        let text = std::fs::read_to_string(deploy(&format!("zenoh/{base}"))).unwrap();
        let text = replace(
            &text,
            "/etc/teleop/certs/",
            &format!("{}/", certs.display()),
        );
        replace(&text, "quic/router.example.org:7447", &router.endpoint())
    }

    /// A zenoh session of operator `name` (certificate `master-<name>`) on `router`.
    fn operator_session(&self, name: &str, router: &Router) -> zenoh::Config {
        let text = self.client_config(
            "wan-master.json5",
            &format!("master-{name}"),
            "master",
            router,
        );
        let mut config = zenoh::Config::from_json5(&text).unwrap();
        config.insert_json5("connect/timeout_ms", "3000").unwrap();
        config
            .insert_json5("connect/exit_on_failure", "true")
            .unwrap();
        config
    }

    /// The three slaves on the generated files, as clients of `router`.
    fn slaves(&self, router: &Router, tag: &str) -> Vec<Slave> {
        ARMS.iter()
            .map(|&(robot, arm)| {
                let zenoh = self.client_config(
                    "wan-slave.json5",
                    &format!("slave-{robot}"),
                    "slave",
                    router,
                );
                let zenoh = write(
                    &self.dir,
                    &format!("{tag}-slave-{robot}-{arm}.json5"),
                    &zenoh,
                );
                let toml = replace(
                    &self.generated(&format!("slave-{robot}-{arm}.toml")),
                    "[network]\n",
                    "[network]\nstatus_interval_s = 0.2\n",
                );
                let toml = write(&self.dir, &format!("{tag}-slave-{robot}-{arm}.toml"), &toml);
                Slave::start_with(
                    &zenoh,
                    &toml,
                    arm,
                    &self.dir,
                    &format!("{tag}-slave-{robot}-{arm}"),
                )
            })
            .collect()
    }
}

/// States received on a key, by a session of some operator.
struct Reader {
    _session: zenoh::Session,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    states: Arc<Mutex<Vec<(String, State)>>>,
}

impl Reader {
    fn start(rt: &tokio::runtime::Runtime, config: zenoh::Config, keys: &[String]) -> Reader {
        let session = open(rt, config).expect("an operator's certificate of the lab's CA connects");
        let states: Arc<Mutex<Vec<(String, State)>>> = Arc::default();
        let subs = keys
            .iter()
            .map(|k| {
                let sink = Arc::clone(&states);
                session
                    .declare_subscriber(k.clone())
                    .callback(move |s| {
                        if let Ok(st) = decode::<State>(&s.payload().to_bytes()) {
                            sink.lock().unwrap().push((s.key_expr().to_string(), st));
                        }
                    })
                    .wait()
                    .unwrap()
            })
            .collect();
        Reader {
            _session: session,
            _subs: subs,
            states,
        }
    }

    fn count(&self, key: &str) -> usize {
        self.states
            .lock()
            .unwrap()
            .iter()
            .filter(|(k, _)| k == key)
            .count()
    }

    fn keys(&self) -> std::collections::BTreeSet<String> {
        self.states
            .lock()
            .unwrap()
            .iter()
            .map(|(k, _)| k.clone())
            .collect()
    }

    fn latest(&self, key: &str) -> Option<State> {
        self.states
            .lock()
            .unwrap()
            .iter()
            .rev()
            .find(|(k, _)| k == key)
            .map(|(_, s)| *s)
    }

    fn since(&self, key: &str, from: usize) -> Vec<State> {
        self.states
            .lock()
            .unwrap()
            .iter()
            .filter(|(k, _)| k == key)
            .skip(from)
            .map(|(_, s)| *s)
            .collect()
    }
}

fn state_key(arm: (&str, &str)) -> String {
    KeySpace::new(arm.0, arm.1).unwrap().state()
}

fn cmd_key(arm: (&str, &str)) -> String {
    KeySpace::new(arm.0, arm.1).unwrap().cmd()
}

/// zenohd, once `openssl` is known to be there too.
fn tools(test: &str) -> Option<PathBuf> {
    openssl(test)?;
    zenohd(test)
}

/// Runs the real master of `operator` on `arm` (simulated operator, experiment A) for
/// `seconds`; returns its log.
fn real_master(
    lab: &Lab,
    router: &Router,
    operator: &str,
    arm: (&str, &str),
    seconds: u32,
) -> String {
    let zenoh = lab.client_config(
        "wan-master.json5",
        &format!("master-{operator}"),
        "master",
        router,
    );
    let zenoh = write(&lab.dir, &format!("master-{operator}.json5"), &zenoh);
    let toml = format!(
        "[link]\nrobot = \"{}\"\narm = \"{}\"\n\n[auth]\nidentity_key_file = {:?}\n",
        arm.0,
        arm.1,
        lab.dir
            .join(format!("{operator}.key"))
            .display()
            .to_string()
    );
    let toml = write(&lab.dir, &format!("master-{operator}.toml"), &toml);
    let log = lab
        .dir
        .join(format!("master-{operator}-{}-{}.log", arm.0, arm.1));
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
            .arg("--config")
            .arg(&toml)
            .arg("--zenoh-config")
            .arg(&zenoh)
            .args(["--seconds", &seconds.to_string(), "--connect-timeout", "4"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    )
    .unwrap();
    if master
        .wait_timeout(Duration::from_secs(u64::from(seconds) + 30))
        .unwrap()
        .is_none()
    {
        let _ = master.stop(Duration::from_secs(5));
    }
    std::fs::read_to_string(&log).unwrap_or_default()
}

/// The largest joint change between two states, rad.
fn moved_rad(a: &State, b: &State) -> f32 {
    a.q_rad
        .iter()
        .zip(b.q_rad)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Asserts that `operator`'s real master on `arm` moved nothing: the slave never engaged and
/// its arm stayed where it was.
fn real_master_moves_nothing(
    lab: &Lab,
    router: &Router,
    watch: &Reader,
    operator: &str,
    arm: (&str, &str),
    slave: &Slave,
) -> String {
    let key = state_key(arm);
    let before = watch.latest(&key).unwrap();
    let from = watch.count(&key);
    let log = real_master(lab, router, operator, arm, 4);
    std::thread::sleep(Duration::from_millis(300));
    let during = watch.since(&key, from);
    let engaged = during
        .iter()
        .filter(|s| s.mode == SlaveMode::Engaged)
        .count();
    let moved = during
        .iter()
        .map(|s| moved_rad(s, &before))
        .fold(0.0, f32::max);
    eprintln!(
        "{operator}'s real master on {}/{}: {} states, {engaged} engaged, the arm moved {moved:.2e} rad; the master said: {}",
        arm.0,
        arm.1,
        during.len(),
        log.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("")
    );
    assert!(
        !during.is_empty(),
        "no states during the attempt\n{}",
        slave.log()
    );
    assert_eq!(
        engaged, 0,
        "{operator}'s master engaged {}/{}\n{log}",
        arm.0, arm.1
    );
    assert!(
        moved < 1e-6,
        "{operator}'s master moved {}/{} by {moved} rad\n{log}",
        arm.0,
        arm.1
    );
    log
}

#[test]
fn each_operator_commands_exactly_their_arms_and_reads_exactly_their_robots() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("each_operator_commands_exactly_their_arms") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let lab = Lab::make(tmp.path());
    let router = lab.router(&zenohd, "zenohd", |t| t);
    let slaves = lab.slaves(&router, "policy");

    // Reading: each operator subscribes to each arm's states and to everything.
    let all_states: Vec<String> = ARMS.iter().map(|&a| state_key(a)).collect();
    let readers: Vec<(&str, Reader, Reader)> = OPERATORS
        .iter()
        .map(|&op| {
            let each = Reader::start(&rt, lab.operator_session(op, &router), &all_states);
            let wide = Reader::start(
                &rt,
                lab.operator_session(op, &router),
                &["teleop/**".to_owned()],
            );
            (op, each, wide)
        })
        .collect();
    // Every slave's states reach some reader that may read them before anything is judged.
    let deadline = Instant::now() + Duration::from_secs(30);
    for (i, &arm) in ARMS.iter().enumerate() {
        let (_, reader, _) = readers.iter().find(|(op, _, _)| may_read(op, arm)).unwrap();
        while reader.count(&state_key(arm)) < 20 {
            assert!(
                Instant::now() < deadline,
                "no states of {}/{} reached its readers\nslave:\n{}\nrouter:\n{}",
                arm.0,
                arm.1,
                slaves[i].log(),
                router.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let (alice, carol) = (&readers[0].1, &readers[2].1);
    std::thread::sleep(Duration::from_millis(500));
    for (op, each, wide) in &readers {
        for &arm in &ARMS {
            let key = state_key(arm);
            let (n, m) = (each.count(&key), wide.keys().contains(&key));
            eprintln!(
                "{op} reads {}/{}: {n} states by its key, seen by teleop/**: {m}",
                arm.0, arm.1
            );
            if may_read(op, arm) {
                assert!(
                    n > 100,
                    "{op} may read {}/{} but got {n} states",
                    arm.0,
                    arm.1
                );
            } else {
                assert_eq!(
                    n, 0,
                    "{op} read {}/{}, which the policy does not give",
                    arm.0, arm.1
                );
                assert!(!m, "{op} read {}/{} through teleop/**", arm.0, arm.1);
            }
        }
        // Nothing but states of the arms given, whatever the subscription.
        for key in wide.keys() {
            assert!(
                all_states.contains(&key)
                    && ARMS.iter().any(|&a| state_key(a) == key && may_read(op, a)),
                "{op} received {key} through teleop/**"
            );
        }
    }

    // Commanding: every operator's commands at every arm, counted at the slaves.
    for op in OPERATORS {
        let session = open(&rt, lab.operator_session(op, &router))
            .expect("a certificate of the lab's CA connects");
        for (i, &arm) in ARMS.iter().enumerate() {
            let before = slaves[i].fresh_commands();
            let sent = flood(
                &rt,
                &session,
                &cmd_key(arm),
                Duration::from_millis(600),
                |n| command(1_000_000 + n),
            );
            std::thread::sleep(Duration::from_millis(200));
            let received = slaves[i].fresh_commands() - before;
            eprintln!(
                "{op} → {}/{}: {sent} commands published, the slave counted {received}",
                arm.0, arm.1
            );
            if may_command(op, arm) {
                // Measured: every one (loopback QUIC loses nothing); 90 % leaves room for one
                // still in flight when the count was read.
                assert!(
                    sent > 30 && received * 10 >= sent * 9,
                    "{op} may command {}/{}: {received} of {sent} commands arrived\n{}",
                    arm.0,
                    arm.1,
                    slaves[i].log()
                );
            } else {
                assert_eq!(
                    received, 0,
                    "{op} may not command {}/{}, yet its slave counted {received} of {sent} commands",
                    arm.0, arm.1
                );
            }
        }
        let _ = session.close().wait();
    }

    // The real programs: bob's master on alice's arm gets nothing, alice's engages and moves it.
    let watch = &readers[2].1; // carol watches alpha
    let log = real_master_moves_nothing(&lab, &router, watch, "bob", ARMS[0], &slaves[0]);
    // The router keeps his hello from the slave: no answer at all, not a refusal.
    assert!(
        log.contains("no slave answered the handshake"),
        "bob's master on alpha/left:\n{log}"
    );
    let key = state_key(ARMS[0]);
    let before = watch.latest(&key).unwrap();
    let from = watch.count(&key);
    let log = real_master(&lab, &router, "alice", ARMS[0], 8);
    let during = watch.since(&key, from);
    let engaged = during
        .iter()
        .filter(|s| s.mode == SlaveMode::Engaged)
        .count();
    let moved = during
        .iter()
        .map(|s| moved_rad(s, &before))
        .fold(0.0, f32::max);
    eprintln!("alice's real master on alpha/left: {engaged} engaged states of {}, the arm moved up to {moved:.3} rad", during.len());
    assert!(
        engaged > 1000,
        "alice's master engaged for {engaged} states only\n{log}\n{}",
        slaves[0].log()
    );
    assert!(
        moved > 0.01,
        "alice's master moved alpha/left by {moved} rad only\n{log}"
    );
    // Her arm only: the other arms stayed put meanwhile.
    for (i, &arm) in ARMS.iter().enumerate().skip(1) {
        let reader = if arm.0 == "alpha" { carol } else { alice };
        let s = reader.since(&state_key(arm), 0);
        let moved = s.iter().map(|x| moved_rad(x, &s[0])).fold(0.0, f32::max);
        assert!(
            moved < 1e-6,
            "{}/{} moved by {moved} rad\n{}",
            arm.0,
            arm.1,
            slaves[i].log()
        );
    }

    let mut router = router;
    assert!(router.child.running(), "zenohd exited:\n{}", router.log());
    for s in slaves {
        s.stop();
    }
}

#[test]
fn with_the_routers_rules_off_each_slaves_list_still_refuses_the_wrong_operator() {
    let _serial = one_at_a_time();
    let Some(zenohd) = tools("with_the_routers_rules_off_each_slaves_list") else {
        return;
    };
    let rt = runtime();
    let tmp = tempfile::tempdir().unwrap();
    let lab = Lab::make(tmp.path());
    // The generated router with its access control off: only the slaves' lists remain.
    let router = lab.router(&zenohd, "zenohd-open", |t| {
        replace(&t, "\"enabled\": true", "\"enabled\": false")
    });
    let slaves = lab.slaves(&router, "open");
    let watch = Reader::start(
        &rt,
        lab.operator_session("carol", &router),
        &[state_key(ARMS[0])],
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while watch.count(&state_key(ARMS[0])) < 20 {
        assert!(
            Instant::now() < deadline,
            "no states\n{}\n{}",
            slaves[0].log(),
            router.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Through an open router bob's hello reaches alice's slave: its list refuses his key.
    let log = real_master_moves_nothing(&lab, &router, &watch, "bob", ARMS[0], &slaves[0]);
    assert!(
        log.contains("does not authorise operator key"),
        "bob's master was not refused by alice's slave's list:\n{log}"
    );
    for s in slaves {
        s.stop();
    }
}
