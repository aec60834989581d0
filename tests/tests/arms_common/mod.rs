//! What the process tests of several arms share (`repairing.rs`, `bimanual.rs`): a passive
//! peer that keeps every message of the arms it is told of, and a slave of the kinematic arm,
//! started and waited for until it accepts connections.
//!
//! The observer listens on its own port and the slaves connect to it: zenoh peers do not
//! relay between other peers, so it must be a direct peer of every program whose messages
//! it keeps (the masters name it too when their commands are kept). Its callbacks only
//! decode and push under a lock; the tests read the logs once the programs have stopped.

// Each test file uses a part of this module.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::{decode, Command as Cmd, State};

/// What the observer saw of one arm, in arrival order.
#[derive(Default)]
pub(crate) struct ArmLog {
    /// Every command that reached the observer (none unless it was asked to keep them).
    pub(crate) commands: Vec<(Instant, Cmd)>,
    /// Every state.
    pub(crate) states: Vec<(Instant, State)>,
}

/// The observer's logs, one per arm, in the order the arms were given.
pub(crate) type Logs = Arc<Vec<Mutex<ArmLog>>>;

/// Which messages of the arms the observer keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Keep {
    /// The states only (the slaves' side).
    States,
    /// The commands too (the masters must then connect to the observer).
    CommandsAndStates,
}

/// A passive zenoh peer listening on a port of its own.
pub(crate) struct Observer {
    /// Where it listens: the slaves (and, for commands, the masters) connect here.
    pub(crate) endpoint: String,
    /// What it saw, per arm.
    pub(crate) logs: Logs,
    _session: zenoh::Session,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    _runtime: tokio::runtime::Runtime,
}

impl Observer {
    /// An observer of the arms `(robot, arm)`, keeping `keep` of each.
    pub(crate) fn start(arms: &[(&str, &str)], keep: Keep) -> Observer {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let logs: Logs = Arc::new(arms.iter().map(|_| Mutex::default()).collect());
        let (session, subs) = runtime.block_on(async {
            let config = zenoh::Config::from_json5(&format!(
                r#"{{ mode: "peer", listen: {{ endpoints: ["{endpoint}"] }},
                     scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
            ))
            .unwrap();
            let session = zenoh::open(config).await.unwrap();
            let mut subs = Vec::new();
            for (i, (robot, arm)) in arms.iter().enumerate() {
                let keys = KeySpace::new(robot, arm).unwrap();
                if keep == Keep::CommandsAndStates {
                    let sink = Arc::clone(&logs);
                    subs.push(
                        session
                            .declare_subscriber(keys.cmd())
                            .callback(move |s| {
                                if let Ok(c) = decode::<Cmd>(&s.payload().to_bytes()) {
                                    sink[i].lock().unwrap().commands.push((Instant::now(), c));
                                }
                            })
                            .await
                            .unwrap(),
                    );
                }
                let sink = Arc::clone(&logs);
                subs.push(
                    session
                        .declare_subscriber(keys.state())
                        .callback(move |s| {
                            if let Ok(st) = decode::<State>(&s.payload().to_bytes()) {
                                sink[i].lock().unwrap().states.push((Instant::now(), st));
                            }
                        })
                        .await
                        .unwrap(),
                );
            }
            (session, subs)
        });
        Observer {
            endpoint,
            logs,
            _session: session,
            _subs: subs,
            _runtime: runtime,
        }
    }

    /// A copy of every state of arm `i` seen so far.
    pub(crate) fn states(&self, i: usize) -> Vec<(Instant, State)> {
        self.logs[i].lock().unwrap().states.clone()
    }
}

/// How to start one slave of the kinematic arm.
pub(crate) struct KinematicSlave<'a> {
    /// Its label in the test's output.
    pub(crate) label: &'a str,
    /// `--side`.
    pub(crate) side: &'a str,
    /// Where it listens (`--listen`).
    pub(crate) endpoint: &'a str,
    /// Its configuration file.
    pub(crate) config: &'a Path,
    /// Each `--connect`.
    pub(crate) connect: &'a [&'a str],
    /// `--duration-s`: it ends by itself after this long.
    pub(crate) duration_s: u32,
    /// How long it may take to accept connections.
    pub(crate) listen_timeout: Duration,
}

impl KinematicSlave<'_> {
    /// The slave, once it accepts connections on its endpoint.
    pub(crate) fn start(&self) -> ChildGuard {
        let mut cmd = Command::new(program("teleop-slave").unwrap());
        cmd.args(["run", "--arm", "kinematic", "--side", self.side])
            .args(["--listen", self.endpoint])
            .arg("--config")
            .arg(self.config);
        for c in self.connect {
            cmd.args(["--connect", c]);
        }
        cmd.args(["--duration-s", &self.duration_s.to_string()])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        let child = ChildGuard::spawn_labelled("teleop-slave", self.label, &mut cmd).unwrap();
        let port: u16 = self.endpoint.rsplit(':').next().unwrap().parse().unwrap();
        let deadline = Instant::now() + self.listen_timeout;
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "{}'s slave never listened on {}",
                self.label,
                self.endpoint
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        child
    }
}
