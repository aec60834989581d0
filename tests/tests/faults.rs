//! The loopback fault suite: real `teleop-slave` and `teleop-master` processes, real zenoh
//! sockets, and misbehaving peers. A passive test peer watches the slave's states.
//!
//! - a master killed with SIGKILL mid-motion: the slave holds within `cmd_timeout` plus one
//!   tick and comes to rest; a restarted master handshakes again and nothing moves until its
//!   operator engages anew;
//! - a peer flooding the command key with stale commands and then garbage: the slave counts
//!   them, its loop keeps its period, and the real master keeps control;
//! - a peer of another protocol version: refused.
//!
//! Each test bounds itself in time.

use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::{decode, SlaveMode, State};
use teleop_tests::procs::{free_tcp_port, program, ChildGuard};

const CMD_TIMEOUT: Duration = Duration::from_millis(100);
const SLAVE_TICK: Duration = Duration::from_millis(2);

type Seen = Arc<Mutex<Vec<(Instant, State)>>>;

struct Rig {
    endpoint: String,
    watch_endpoint: String,
    runtime: tokio::runtime::Runtime,
    session: zenoh::Session,
    seen: Seen,
    slave: ChildGuard,
    _sub: zenoh::pubsub::Subscriber<()>,
}

fn quiet(cmd: &mut Command) -> &mut Command {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
}

impl Rig {
    fn start() -> Rig {
        let port = free_tcp_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let watch_endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
        let slave = ChildGuard::spawn(
            "teleop-slave",
            quiet(
                Command::new(program("teleop-slave").unwrap())
                    .args(["run", "--arm", "sim", "--listen", &endpoint]),
            ),
        )
        .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(Instant::now() < deadline, "the slave never listened");
            std::thread::sleep(Duration::from_millis(20));
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let seen: Seen = Arc::default();
        let (session, sub) = runtime.block_on(async {
            let config = zenoh::Config::from_json5(&format!(
                r#"{{ mode: "peer", connect: {{ endpoints: ["{endpoint}"] }},
                     listen: {{ endpoints: ["{watch_endpoint}"] }},
                     scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
            ))
            .unwrap();
            let session = zenoh::open(config).await.unwrap();
            let keys = KeySpace::new("baxter", "left").unwrap();
            let seen2 = seen.clone();
            let sub = session
                .declare_subscriber(keys.state())
                .callback(move |s| {
                    if let Ok(st) = decode::<State>(&s.payload().to_bytes()) {
                        seen2.lock().unwrap().push((Instant::now(), st));
                    }
                })
                .await
                .unwrap();
            (session, sub)
        });
        Rig {
            endpoint,
            watch_endpoint,
            runtime,
            session,
            seen,
            slave,
            _sub: sub,
        }
    }

    fn master(&self, script: &str, seconds: f64) -> ChildGuard {
        ChildGuard::spawn(
            "teleop-master",
            quiet(
                Command::new(program("teleop-master").unwrap())
                    .args(["run", "--device", "sim", "--script", script, "--quiet"])
                    .args([
                        "--connect",
                        &self.endpoint,
                        "--connect",
                        &self.watch_endpoint,
                    ])
                    .args(["--seconds", &seconds.to_string()]),
            ),
        )
        .unwrap()
    }

    /// Waits until `pred` holds for the latest state, or panics after `timeout`.
    fn wait_for(&self, what: &str, timeout: Duration, pred: impl Fn(&State) -> bool) -> Instant {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((t, s)) = self.seen.lock().unwrap().last() {
                if pred(s) {
                    return *t;
                }
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn states_since(&self, t: Instant) -> Vec<(Instant, State)> {
        self.seen
            .lock()
            .unwrap()
            .iter()
            .filter(|(ts, _)| *ts >= t)
            .copied()
            .collect()
    }

    fn latest(&self) -> State {
        self.seen.lock().unwrap().last().expect("a state").1
    }
}

/// A task-space command with the operator button held, as a master would send it.
fn operator_command(seq: u64, position_m: [f64; 3]) -> teleop_protocol::Command {
    teleop_protocol::Command {
        seq,
        sent_ns: seq,
        mode: teleop_protocol::ControlMode::TaskSpace,
        pose: teleop_protocol::Pose {
            position_m,
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        },
        omni_angles_rad: [0.0; 6],
        buttons: teleop_protocol::Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 1,
    }
}

fn max_speed(s: &State) -> f32 {
    s.qd_rad_s.iter().fold(0.0f32, |m, v| m.max(v.abs()))
}

fn max_joint_change(a: &State, b: &State) -> f32 {
    a.q_rad
        .iter()
        .zip(b.q_rad.iter())
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn killed_master_the_slave_holds_and_a_new_master_must_engage_anew() {
    let rig = Rig::start();
    let master = rig.master("experiment-a", 30.0);
    rig.wait_for("engaged", Duration::from_secs(30), |s| {
        s.mode == SlaveMode::Engaged
    });
    // Mid-motion: let it move for a while.
    std::thread::sleep(Duration::from_millis(2500));
    assert_eq!(rig.latest().mode, SlaveMode::Engaged);
    let killed = Instant::now();
    master.signal(libc::SIGKILL).unwrap();
    let held = rig.wait_for("holding after the kill", Duration::from_secs(2), |s| {
        s.mode != SlaveMode::Engaged
    });
    let gap = held - killed;
    eprintln!("slave left Engaged {gap:?} after SIGKILL of the master");
    // The watchdog fires at cmd_timeout after the last command; allow one tick plus what
    // the state takes to reach this peer on a loaded machine.
    assert!(
        gap <= CMD_TIMEOUT + SLAVE_TICK + Duration::from_millis(40),
        "slave left Engaged {gap:?} after the master died"
    );
    assert_eq!(rig.latest().mode, SlaveMode::Holding);
    std::thread::sleep(Duration::from_millis(1500));
    let rest = rig.latest();
    assert!(
        max_speed(&rest) < 0.01,
        "joints still moving: {:?}",
        rest.qd_rad_s
    );

    // A new master: it handshakes, but nothing moves until its operator engages (the
    // simulated operator presses the button a little after start).
    let restarted = Instant::now();
    let _master2 = rig.master("experiment-a", 20.0);
    let engaged_again = rig.wait_for("engaged again", Duration::from_secs(30), |s| {
        s.mode == SlaveMode::Engaged
    });
    let before: Vec<_> = rig
        .states_since(restarted)
        .into_iter()
        .filter(|(t, _)| *t < engaged_again)
        .collect();
    assert!(!before.is_empty());
    for (_, s) in &before {
        assert_eq!(s.mode, SlaveMode::Holding, "moved before a new engage");
        assert!(
            max_joint_change(s, &rest) < 1e-3,
            "the arm moved before the new engagement"
        );
    }
    // Bumpless: the first engaged states continue from the held pose.
    std::thread::sleep(Duration::from_millis(100));
    let after = rig.states_since(engaged_again);
    let first = after.first().unwrap().1;
    assert!(
        max_joint_change(&first, &rest) < 0.02,
        "the arm jumped at re-engagement"
    );
    drop(rig);
}

#[test]
fn a_flood_of_stale_commands_and_garbage_does_not_take_control() {
    let rig = Rig::start();
    let _master = rig.master("circle", 25.0);
    rig.wait_for("engaged", Duration::from_secs(30), |s| {
        s.mode == SlaveMode::Engaged
    });
    std::thread::sleep(Duration::from_millis(500));
    let keys = KeySpace::new("baxter", "left").unwrap();
    let before = rig.latest().counters;
    let flood_until = Instant::now() + Duration::from_secs(2);
    // A valid but stale command (sequence 1 of an old session) and garbage, as fast as the
    // publisher takes them.
    let stale = operator_command(1, [0.5, 0.5, 0.5]);
    let stale_bytes = teleop_protocol::encode_to_vec(&stale).unwrap();
    let sent = rig.runtime.block_on(async {
        let publisher = rig
            .session
            .declare_publisher(keys.cmd())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .unwrap();
        let mut n = 0u64;
        while Instant::now() < flood_until {
            let garbage = n % 2 == 1;
            let payload: Vec<u8> = if garbage {
                vec![0xFF, 0x13, 0x37, (n & 0xFF) as u8]
            } else {
                stale_bytes.clone()
            };
            publisher.put(payload).await.unwrap();
            n += 1;
            if n.is_multiple_of(64) {
                tokio::task::yield_now().await;
            }
        }
        n
    });
    std::thread::sleep(Duration::from_millis(300));
    let after = rig.latest();
    eprintln!(
        "flood: {sent} messages in 2 s; counters {:?}",
        after.counters
    );
    assert!(sent > 5_000, "the flood sent only {sent} messages");
    assert_eq!(
        after.mode,
        SlaveMode::Engaged,
        "the real master lost control during the flood"
    );
    let rejected = (after.counters.invalid - before.invalid) as u64
        + (after.counters.reordered - before.reordered) as u64
        + (after.counters.stale - before.stale) as u64;
    assert!(
        rejected > 0,
        "the slave counted none of {sent} flood messages: {:?}",
        after.counters
    );
    // The control loop kept its period: states kept coming at ~500 Hz during the flood.
    let during: Vec<_> = rig
        .states_since(flood_until - Duration::from_secs(2))
        .into_iter()
        .filter(|(t, _)| *t <= flood_until)
        .collect();
    assert!(
        during.len() > 600,
        "only {} states in the 2 s flood (500 Hz expected)",
        during.len()
    );
    let mut gaps: Vec<Duration> = during.windows(2).map(|w| w[1].0 - w[0].0).collect();
    gaps.sort();
    let p99 = gaps[(gaps.len() - 1) * 99 / 100];
    assert!(
        p99 < Duration::from_millis(20),
        "state gap p99 {p99:?} during the flood"
    );
    drop(rig);
}

#[test]
fn a_peer_of_another_protocol_version_is_refused() {
    let rig = Rig::start();
    let keys = KeySpace::new("baxter", "left").unwrap();
    // A command whose version header says 2: the slave must count it invalid and never
    // leave Holding for it.
    let mut bytes = teleop_protocol::encode_to_vec(&operator_command(10, [0.6, 0.6, 0.2])).unwrap();
    let v1 =
        teleop_protocol::encode_to_vec(&teleop_protocol::Probe { seq: 0, sent_ns: 0 }).unwrap();
    // The version is the leading field; bump it (postcard varint: 1 → 2).
    assert_eq!(bytes[0], v1[0]);
    bytes[0] += 1;
    assert!(matches!(
        teleop_protocol::decode::<teleop_protocol::Command>(&bytes),
        Err(teleop_protocol::DecodeError::VersionMismatch { .. })
    ));
    rig.wait_for("a first state", Duration::from_secs(10), |_| true);
    let before = rig.latest().counters.invalid;
    rig.runtime.block_on(async {
        for _ in 0..50 {
            rig.session.put(keys.cmd(), bytes.clone()).await.unwrap();
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    });
    std::thread::sleep(Duration::from_millis(200));
    let s = rig.latest();
    assert_ne!(s.mode, SlaveMode::Engaged);
    assert!(
        s.counters.invalid >= before + 40,
        "wrong-version commands not counted: {:?}",
        s.counters
    );
    drop(rig);
}

#[test]
fn sigusr1_is_the_fault_reset_and_leaves_the_slave_running() {
    let mut rig = Rig::start();
    rig.wait_for("a first state", Duration::from_secs(10), |_| true);
    // Without the handler, SIGUSR1's default action would end the process.
    rig.slave.signal(libc::SIGUSR1).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert!(rig.slave.running(), "SIGUSR1 killed the slave");
    let before = rig.seen.lock().unwrap().len();
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        rig.seen.lock().unwrap().len() > before + 20,
        "the slave stopped publishing after SIGUSR1"
    );
    assert_ne!(rig.latest().mode, SlaveMode::Engaged);
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = self.slave.stop(Duration::from_secs(5));
    }
}
