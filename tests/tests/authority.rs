//! Control authority on the open loopback setup: only the master the slave granted a session
//! moves the arm. Real `teleop-slave` processes, real zenoh sockets; the masters are the real
//! `teleop-master` or protocol-level peers that do exactly what a misbehaving or competing
//! master would. Every assertion is made at the slave: its states (mode, echo, counters,
//! joint angles), as a passive peer sees them.
//!
//! - a rogue that out-numbers the engaged master's sequence by a million, with a new engage
//!   epoch and the operator button held, for 2 s: never applied, counted as foreign, the arm
//!   stays on the master's script;
//! - a second master is told `Busy`, its hello resets nothing (the first master's replayed
//!   commands are still refused), and after the first master's release it engages only on a
//!   fresh press; the first session's commands are then foreign;
//! - a master holding the operator button across a slave restart gets no motion until it
//!   releases and presses again;
//! - a slave killed in Fault restarts in Fault, until the explicit reset;
//! - a peer flooding `hello` at 1,000 hellos a second for 5 s while a real master is
//!   engaged (valid hellos, answered `Busy`, and malformed and wrong-arm ones, rejected):
//!   every hello is answered and counted, the master keeps the arm, the slave's log grows by
//!   a few kilobytes (its warnings are rate-limited), and the slave's final status line at
//!   SIGINT still carries its counters;
//! - issue #25, with the watcher's session as the attacker (it reads every command and
//!   state): commands read off the wire and re-sent under their session id with the
//!   attacker's pose, a forged release and the attacker's hello after it, and forged states
//!   of the operator's session toward the master are each refused (at the arm within 1 mm of
//!   the path without the attack, every one counted unauthenticated, the operator's rendered
//!   force unchanged); an operator key the slave does not list is refused at the handshake,
//!   the listed one engages; a master whose session was taken while it stalled says so,
//!   handshakes again and, its button held throughout, engages nothing;
//! - issue #25, the holder's presence tied to its session's keys: a liveliness token an
//!   impostor declares at the holder's zenoh id (which a `Busy` names), declared and
//!   withdrawn while the holder is engaged, ends nothing (at the arm within 1 mm of the path,
//!   the session and the engagement kept); kept up while the holder is killed, it does not
//!   hide the loss (the slave ends the session as promptly as without it).

use std::process::{Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_lab::state_watcher::StateWatcher;
use teleop_protocol::auth::{Identity, Initiator};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{AliveToken, HandshakeError, Link, LinkConfig};
use teleop_protocol::master_to_slave::Hello;
use teleop_protocol::{
    Buttons, Command, ControlMode, FaultCode, Pose, PublicKey, Release, Role, SessionId,
    SessionKeys, SlaveMode, State,
};

/// The tests start real programs and measure what the slave does; one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

fn spawn_slave(endpoint: &str, arm: &str, extra: &[&str]) -> ChildGuard {
    teleop_lab::programs::spawn_slave(endpoint, arm, extra).unwrap()
}

fn keys() -> KeySpace {
    KeySpace::new("baxter", "left").unwrap()
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A master at the protocol level: its own zenoh session connected to the slave, its own
/// liveliness token, and commands it sends from a thread at 500 Hz.
struct RawMaster {
    rt: tokio::runtime::Runtime,
    link: Link,
    /// Its session's liveliness token, declared at each session it takes.
    token: Mutex<Option<AliveToken>>,
    session: Arc<Mutex<Option<(SessionId, SessionKeys)>>>,
    identity: Option<Identity>,
    pose: Arc<Mutex<(Pose, bool, u32)>>,
    sending: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    /// The payload of every command sent, as it went out (tagged).
    sent: Arc<Mutex<Vec<Vec<u8>>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RawMaster {
    fn connect(endpoint: &str) -> RawMaster {
        RawMaster::connect_as(endpoint, None)
    }

    /// A master whose hello names `identity` (an operator key).
    fn connect_as(endpoint: &str, identity: Option<Identity>) -> RawMaster {
        let rt = runtime();
        let (link, commands) = rt.block_on(async {
            let link = Link::open(&LinkConfig {
                connect: vec![endpoint.to_owned()],
                ..LinkConfig::default()
            })
            .await
            .unwrap();
            let commands = link.publisher::<Command>(&keys().cmd()).await.unwrap();
            (link, commands)
        });
        let commands = Arc::new(commands);
        let session = Arc::new(Mutex::new(None::<(SessionId, SessionKeys)>));
        let seq = Arc::new(AtomicU64::new(0));
        let pose = Arc::new(Mutex::new((Pose::IDENTITY, false, 1)));
        let sending = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(Mutex::new(Vec::new()));
        let thread = {
            let (commands, session, seq, pose, sending, stop, sent) = (
                Arc::clone(&commands),
                Arc::clone(&session),
                Arc::clone(&seq),
                Arc::clone(&pose),
                Arc::clone(&sending),
                Arc::clone(&stop),
                Arc::clone(&sent),
            );
            std::thread::spawn(move || {
                while !stop.load(Ordering::Acquire) {
                    std::thread::sleep(Duration::from_millis(2));
                    if !sending.load(Ordering::Acquire) {
                        continue;
                    }
                    let (p, present, epoch) = *pose.lock().unwrap();
                    let Some((id, keys)) = session.lock().unwrap().clone() else {
                        continue;
                    };
                    let cmd = Command {
                        session: id,
                        seq: seq.fetch_add(1, Ordering::AcqRel) + 1,
                        sent_ns: teleop_protocol::time::monotonic_ns(),
                        mode: ControlMode::TaskSpace,
                        pose: p,
                        omni_angles_rad: [0.0; 6],
                        buttons: Buttons {
                            operator_present: present,
                            clutch: false,
                        },
                        engage_epoch: epoch,
                        energy: teleop_protocol::EnergyReport::ZERO,
                        coupling_n_per_m: 0.0,
                    };
                    let mut bytes = teleop_protocol::encode_to_vec(&cmd).unwrap();
                    keys.master_to_slave.seal(&mut bytes);
                    if commands.put_bytes(&bytes).is_ok() {
                        sent.lock().unwrap().push(bytes);
                    }
                }
            })
        };
        RawMaster {
            rt,
            link,
            token: Mutex::new(None),
            session,
            identity,
            pose,
            sending,
            stop,
            sent,
            thread: Some(thread),
        }
    }

    fn zid(&self) -> String {
        self.link.zid()
    }

    fn hello(&self) -> Result<(teleop_protocol::Welcome, SessionKeys), HandshakeError> {
        let hello = Hello {
            role: Role::Master,
            robot: "baxter".into(),
            arm: "left".into(),
            software_version: "test".into(),
            software_name: "raw-master".into(),
            zid: self.zid(),
            ephemeral_key: PublicKey::NONE,
            identity_key: PublicKey::NONE,
        };
        let initiator = Initiator::new(hello, self.identity.clone(), None).unwrap();
        self.rt.block_on(
            self.link
                .handshake_as(&keys(), &initiator, Duration::from_secs(5)),
        )
    }

    /// Handshakes (retrying while the slave starts) and adopts the granted session.
    fn take_session(&self) -> SessionId {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            match self.hello() {
                Ok((w, session_keys)) => {
                    // The token of this session, as a real master declares it.
                    let token = self
                        .rt
                        .block_on(self.link.declare_holder_alive(
                            &keys(),
                            &w.session,
                            &session_keys,
                        ))
                        .unwrap();
                    *self.token.lock().unwrap() = Some(token);
                    *self.session.lock().unwrap() = Some((w.session, session_keys));
                    return w.session;
                }
                Err(e) => {
                    assert!(Instant::now() < deadline, "no session: {e}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
    }

    /// What the sending thread sends from now on.
    fn set(&self, pose: Pose, present: bool) {
        let mut p = self.pose.lock().unwrap();
        p.0 = pose;
        p.1 = present;
    }

    fn sending(&self, on: bool) {
        self.sending.store(on, Ordering::Release);
    }

    fn release(&self) {
        self.sending(false);
        std::thread::sleep(Duration::from_millis(10));
        let (session, session_keys) = self.session.lock().unwrap().clone().expect("a session");
        self.rt.block_on(async {
            let p = self
                .link
                .publisher::<Release>(&keys().release())
                .await
                .unwrap();
            p.put_sealed(&Release { session }, &session_keys.master_to_slave)
                .unwrap();
            tokio::time::sleep(Duration::from_millis(20)).await;
        });
    }

    /// Sends `cmds` again, byte for byte as they went out (tags included), with `Block`
    /// congestion control (every one reaches the slave, so that its counters can be checked
    /// exactly).
    fn replay(&self, cmds: &[Vec<u8>]) {
        self.rt.block_on(async {
            let p = self
                .link
                .session()
                .declare_publisher(keys().cmd())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap();
            for c in cmds {
                p.put(c.clone()).await.unwrap();
                tokio::time::sleep(Duration::from_micros(200)).await;
            }
        });
    }

    /// The payloads sent so far, as they went out.
    fn sent(&self) -> Vec<Vec<u8>> {
        self.sent.lock().unwrap().clone()
    }
}

impl Drop for RawMaster {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = self.rt.block_on(self.link.close());
    }
}

fn max_joint_change(a: &State, b: &State) -> f32 {
    a.q_rad
        .iter()
        .zip(b.q_rad.iter())
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
}

/// Engages `m` the way an operator does: released for a while, then pressed, at the arm's
/// own pose (so the engage is bumpless and the arm stays put).
fn engage(m: &RawMaster, watch: &StateWatcher, at: Pose) {
    m.set(at, false);
    m.sending(true);
    std::thread::sleep(Duration::from_millis(100));
    m.set(at, true);
    watch.wait_for(
        "engaged",
        Duration::from_secs(10),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
}

/// The latest state once `done` holds for it (or after 2 s), then 100 ms more: counters
/// arrive with the states, a few milliseconds after the messages they count.
fn settle(watch: &StateWatcher, done: impl Fn(&State) -> bool) -> State {
    let deadline = Instant::now() + Duration::from_secs(2);
    while !done(&watch.latest()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    watch.latest()
}

fn holding_state(watch: &StateWatcher) -> State {
    watch.wait_for(
        "holding",
        Duration::from_secs(20),
        |s| s.mode == SlaveMode::Holding,
        String::new,
    );
    let s = watch.latest();
    assert_eq!(s.mode, SlaveMode::Holding);
    s
}

#[test]
fn a_rogue_that_outnumbers_the_master_never_becomes_the_commanding_peer() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let _master = ChildGuard::spawn(
        "teleop-master",
        Process::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--quiet", "--script", "circle"])
            .args(["--connect", &endpoint, "--connect", &watch.endpoint])
            .args(["--seconds", "30"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    watch.wait_for(
        "engaged",
        Duration::from_secs(30),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
    // The reference: a second of the master's script before the rogue.
    let reference_from = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let reference = watch.states_since(reference_from);
    let ref_max_error_m = reference
        .iter()
        .map(|(_, s)| s.tracking_error_m)
        .fold(0.0f32, f32::max);
    let before = watch.latest();

    // The rogue: reads the echo from the states (as anyone can on this setup) and publishes
    // a sequence a million above it, a new epoch, the button held, and a pose 0.3 m away,
    // under a session it made up and under none, for 2 s at 1 kHz. Its `sent_ns` follows the
    // master's clock (the echoed `echo_sent_ns` plus the time since), so that only the
    // session stops it, not the slave's queue check.
    let before_at = watch
        .states()
        .into_iter()
        .rev()
        .find(|(_, s)| s.echo_seq == before.echo_seq)
        .map(|(t, _)| t)
        .unwrap();
    let rogue_from = Instant::now();
    let rt = runtime();
    let rogue_sent = rt.block_on(async {
        let publisher = watch
            .session()
            .declare_publisher(keys().cmd())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
        let mut far = before.ee_pose;
        far.position_m[2] += 0.3;
        let mut n = 0u64;
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(2) {
            n += 1;
            let session = if n.is_multiple_of(2) {
                SessionId::NONE
            } else {
                SessionId([n as u8; 16])
            };
            let cmd = Command {
                session,
                seq: before.echo_seq + 1_000_000 + n,
                sent_ns: before.echo_sent_ns + before_at.elapsed().as_nanos() as u64,
                mode: ControlMode::TaskSpace,
                pose: far,
                omni_angles_rad: [0.0; 6],
                buttons: Buttons {
                    operator_present: !n.is_multiple_of(50),
                    clutch: false,
                },
                engage_epoch: 1_000 + (n / 100) as u32,
                energy: teleop_protocol::EnergyReport::ZERO,
                coupling_n_per_m: 0.0,
            };
            publisher
                .put(teleop_protocol::encode_to_vec(&cmd).unwrap())
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        n
    });
    let rogue_until = Instant::now();
    // And two seconds of the master alone after it: the script's own tracking error on both
    // sides of the rogue is the reference.
    std::thread::sleep(Duration::from_millis(2000));
    let ref_max_error_m = watch
        .states_since(rogue_until + Duration::from_millis(100))
        .iter()
        .map(|(_, s)| s.tracking_error_m)
        .fold(ref_max_error_m, f32::max);

    let during: Vec<_> = watch
        .states_since(rogue_from)
        .into_iter()
        .filter(|(t, _)| *t <= rogue_until)
        .collect();
    assert!(during.len() > 500, "only {} states", during.len());
    let mut max_error_m = 0.0f32;
    for (_, s) in &during {
        assert_eq!(s.mode, SlaveMode::Engaged, "the master lost the arm");
        assert!(
            s.echo_seq < before.echo_seq + 1_000_000,
            "the slave applied the rogue's command {}",
            s.echo_seq
        );
        assert_eq!(s.session_tag, before.session_tag, "the session changed");
        max_error_m = max_error_m.max(s.tracking_error_m);
    }
    // The arm stays on the master's script: its error to the master's commands is what it
    // is without the rogue, within 1 mm (a rogue in control would put it 0.3 m away).
    eprintln!(
        "tracking error: before {:.2} mm, during the rogue {:.2} mm",
        ref_max_error_m * 1e3,
        max_error_m * 1e3
    );
    assert!(
        max_error_m <= ref_max_error_m + 1e-3,
        "the arm left the master's script: {:.2} mm against {:.2} mm",
        max_error_m * 1e3,
        ref_max_error_m * 1e3
    );
    let advanced = during.last().unwrap().1.echo_seq - during[0].1.echo_seq;
    assert!(
        advanced > 1_000,
        "the master's commands stalled: {advanced}"
    );
    // Every rogue command counted as foreign, and nothing else.
    let after = watch.latest();
    assert_eq!(
        u64::from(after.counters.foreign - before.counters.foreign),
        rogue_sent,
        "foreign count"
    );
    assert_eq!(after.counters.reordered, before.counters.reordered);
    assert_eq!(after.mode, SlaveMode::Engaged);
}

#[test]
fn a_second_master_is_busy_until_the_first_releases_then_needs_a_fresh_press() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let rest = holding_state(&watch);

    let a = RawMaster::connect(&endpoint);
    let session_a = a.take_session();
    engage(&a, &watch, rest.ee_pose);
    std::thread::sleep(Duration::from_millis(300));
    let a_early: Vec<Vec<u8>> = a.sent().into_iter().take(50).collect();

    // B asks while A holds the slave: Busy, naming A.
    let b = RawMaster::connect(&endpoint);
    match b.hello() {
        Err(HandshakeError::Busy { software, zid, .. }) => {
            assert_eq!(software, "raw-master");
            assert_eq!(zid, a.zid(), "Busy names the holder");
        }
        other => panic!("the second master was not told Busy: {other:?}"),
    }
    // B's hello reset nothing: A's old commands replayed are refused by sequence, and A keeps
    // the arm.
    let before = watch.latest();
    a.replay(&a_early);
    let after = settle(&watch, |s| {
        s.counters.reordered - before.counters.reordered >= a_early.len() as u32
    });
    assert_eq!(after.mode, SlaveMode::Engaged);
    assert_eq!(after.session_tag, before.session_tag);
    assert!(after.echo_seq > before.echo_seq, "A's commands stopped");
    assert_eq!(
        u64::from(after.counters.reordered - before.counters.reordered),
        a_early.len() as u64,
        "replayed commands refused by sequence (the sequence was not reset)"
    );

    // A releases: the slave holds and forgets the session.
    a.release();
    let released = watch.wait_for(
        "held after the release",
        Duration::from_secs(2),
        |s| s.mode == SlaveMode::Holding && s.session_tag.0 == 0,
        String::new,
    );
    std::thread::sleep(Duration::from_millis(300));
    let held = watch.latest();

    // B takes over, holding the button from its first command: no motion.
    let session_b = b.take_session();
    assert_ne!(session_a, session_b);
    let mut away = held.ee_pose;
    away.position_m[0] -= 0.05;
    b.set(away, true);
    b.sending(true);
    let pressed_from = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    for (_, s) in watch.states_since(pressed_from) {
        assert_eq!(s.mode, SlaveMode::Holding, "engaged without a fresh press");
        assert!(max_joint_change(&s, &held) < 1e-3, "the arm moved");
    }
    assert!(watch.latest().echo_seq > 0, "B's commands are applied");
    // A's session is over: its commands are foreign now.
    let before = watch.latest();
    let a_all = a.sent();
    a.replay(&a_all[a_all.len() - 50..]);
    let after = settle(&watch, |s| {
        s.counters.foreign - before.counters.foreign >= 50
    });
    assert_eq!(
        u64::from(after.counters.foreign - before.counters.foreign),
        50,
        "the released session's commands are foreign"
    );
    assert_eq!(after.mode, SlaveMode::Holding);
    // A fresh press engages B.
    b.set(away, false);
    std::thread::sleep(Duration::from_millis(100));
    b.set(away, true);
    let engaged = watch.first_since(
        released,
        "B engaged on a fresh press",
        Duration::from_secs(5),
        |s| s.mode == SlaveMode::Engaged,
    );
    assert!(engaged > pressed_from + Duration::from_millis(1000));
}

#[test]
fn a_press_held_across_a_slave_restart_moves_nothing_until_release_and_press() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let rest = holding_state(&watch);
    let m = RawMaster::connect(&endpoint);
    m.take_session();
    engage(&m, &watch, rest.ee_pose);

    // The slave dies and comes back; the master keeps the button held throughout.
    slave.signal(libc::SIGKILL).unwrap();
    drop(slave);
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let restarted = Instant::now();
    let held = holding_state(&watch);
    m.take_session();
    let mut away = held.ee_pose;
    away.position_m[1] += 0.05;
    m.set(away, true);
    std::thread::sleep(Duration::from_millis(1000));
    let states = watch.states_since(restarted);
    assert!(states.len() > 300, "only {} states", states.len());
    for (_, s) in &states {
        assert_ne!(s.mode, SlaveMode::Engaged, "engaged on a press held over");
        assert!(max_joint_change(s, &held) < 1e-3, "the arm moved");
    }
    // Release, then press: it engages.
    m.set(away, false);
    std::thread::sleep(Duration::from_millis(100));
    m.set(away, true);
    watch.wait_for(
        "engaged after release and press",
        Duration::from_secs(5),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
}

#[test]
fn a_slave_killed_in_fault_restarts_in_fault_until_reset() {
    let _serial = one_at_a_time();
    let state_dir = tempfile::tempdir().unwrap();
    let dir = state_dir.path().to_str().unwrap().to_owned();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    // The physics arm: pushed 0.35 m into the table in front of it, it stops at the surface
    // while its targets go on, and the sustained error faults it (TrackingErrorLimit).
    let slave = spawn_slave(&endpoint, "sim", &["--state-dir", &dir]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let rest = holding_state(&watch);
    let m = RawMaster::connect(&endpoint);
    m.take_session();
    engage(&m, &watch, rest.ee_pose);
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(3) {
        let mut p = rest.ee_pose;
        p.position_m[2] -= (start.elapsed().as_secs_f64() * 0.2).min(0.35);
        m.set(p, true);
        std::thread::sleep(Duration::from_millis(10));
    }
    watch.wait_for(
        "a fault",
        Duration::from_secs(10),
        |s| s.mode == SlaveMode::Fault,
        String::new,
    );
    let code = watch.latest().fault;
    assert_eq!(code, FaultCode::TrackingErrorLimit);
    m.sending(false);
    std::thread::sleep(Duration::from_millis(100));
    slave.signal(libc::SIGKILL).unwrap();
    drop(slave);

    // Restarted on the same state directory: in Fault from its first state.
    let restarted = Instant::now();
    let slave = spawn_slave(&endpoint, "sim", &["--state-dir", &dir]);
    watch.first_since(restarted, "a state", Duration::from_secs(20), |_| true);
    std::thread::sleep(Duration::from_millis(500));
    let states = watch.states_since(restarted);
    assert!(!states.is_empty());
    for (_, s) in &states {
        assert_eq!(s.mode, SlaveMode::Fault, "the restart cleared the fault");
        assert_eq!(s.fault, code);
    }
    // A master cannot engage it.
    m.take_session();
    m.set(watch.latest().ee_pose, false);
    m.sending(true);
    std::thread::sleep(Duration::from_millis(100));
    m.set(watch.latest().ee_pose, true);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(watch.latest().mode, SlaveMode::Fault);
    m.sending(false);

    // The explicit reset clears it, on the wire and on disk.
    slave.signal(libc::SIGUSR1).unwrap();
    watch.first_since(
        Instant::now(),
        "holding after the reset",
        Duration::from_secs(5),
        |s| s.mode == SlaveMode::Holding,
    );
    std::thread::sleep(Duration::from_millis(200));
    slave.signal(libc::SIGKILL).unwrap();
    drop(slave);
    let restarted = Instant::now();
    let _slave = spawn_slave(&endpoint, "sim", &["--state-dir", &dir]);
    watch.first_since(restarted, "a state", Duration::from_secs(20), |_| true);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        watch.latest().mode,
        SlaveMode::Holding,
        "a reset fault came back"
    );
}

/// Hellos a second in the flood, and for how long: the flood that, with one warning per
/// `Busy` answer, wrote 5,000 lines and 958 kB of the slave's log in 5 s.
const HELLO_FLOOD_HZ: u64 = 1_000;
const HELLO_FLOOD_S: u64 = 5;

/// The bytes the slave's log may grow by over the flood and the 1.5 s after it. Measured
/// 2,600: one busy and one rejected line a second (each with the count left out) and the
/// status lines of every 2 s; the bound is twice that. Without the throttle the same flood
/// wrote one line per hello: 5,000 lines, 996,474 bytes.
const FLOOD_LOG_BOUND_BYTES: u64 = 5_200;

/// The slave with its log (stderr, the default filter as deployed) in `log`, listening on
/// the TCP `endpoint`.
fn spawn_logged_slave(endpoint: &str, log: &std::path::Path) -> ChildGuard {
    let port: u16 = endpoint.rsplit(':').next().unwrap().parse().unwrap();
    let slave = ChildGuard::spawn(
        "teleop-slave",
        Process::new(program("teleop-slave").unwrap())
            .args(["run", "--arm", "kinematic", "--listen", endpoint])
            .env_remove("RUST_LOG")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap()),
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "the slave never listened");
        std::thread::sleep(Duration::from_millis(20));
    }
    slave
}

/// `name=N` of a log line.
fn field(line: &str, name: &str) -> Option<u64> {
    let (_, rest) = line.split_once(&format!(" {name}="))?;
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

#[test]
fn a_flood_of_hellos_is_answered_busy_with_a_small_log_and_the_master_keeps_control() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("slave.log");
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let mut slave = spawn_logged_slave(&endpoint, &log);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let _master = ChildGuard::spawn(
        "teleop-master",
        Process::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--quiet", "--script", "circle"])
            .args(["--connect", &endpoint, "--connect", &watch.endpoint])
            .args(["--seconds", "40"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    watch.wait_for(
        "engaged",
        Duration::from_secs(30),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
    std::thread::sleep(Duration::from_millis(500));
    let before = watch.latest();
    let log_size = || std::fs::metadata(&log).map(|m| m.len()).unwrap_or(0);
    let log_before = log_size();

    // The flood, from the watcher's session: each hello a query sent without waiting for
    // its answer, paced per millisecond. Nine in ten are valid (another master asking for
    // the session: Busy), one in twenty names another arm, one in twenty is cut short
    // (both rejected).
    let flood_key = Identity::generate().public();
    let hello = |n: u64, arm: &str| {
        teleop_protocol::encode_to_vec(&Hello {
            role: Role::Master,
            robot: "baxter".into(),
            arm: arm.into(),
            software_version: "flood".into(),
            software_name: "hello-flood".into(),
            zid: format!("{n:032x}"),
            // A valid X25519 key: the hello is judged on its merits (Busy), not refused for
            // a key that cannot be agreed with.
            ephemeral_key: flood_key,
            identity_key: PublicKey::NONE,
        })
        .unwrap()
    };
    let answers: Arc<Mutex<std::collections::BTreeMap<String, u64>>> = Arc::default();
    let flood_from = Instant::now();
    let sent = watch.runtime().block_on(async {
        let total = HELLO_FLOOD_HZ * HELLO_FLOOD_S;
        let start = Instant::now();
        let mut n = 0u64;
        let mut sent = std::collections::BTreeMap::<&str, u64>::new();
        while n < total {
            let due = ((start.elapsed().as_secs_f64() * HELLO_FLOOD_HZ as f64) as u64).min(total);
            while n < due {
                let (kind, payload) = match n % 20 {
                    0 => ("truncated", hello(n, "left")[..6].to_vec()),
                    1 => ("wrong arm", hello(n, "right")),
                    _ => ("valid", hello(n, "left")),
                };
                *sent.entry(kind).or_default() += 1;
                let sink = Arc::clone(&answers);
                watch
                    .session()
                    .get(keys().hello())
                    .payload(payload)
                    .timeout(Duration::from_secs(5))
                    .callback(move |reply| {
                        let verdict = reply
                            .result()
                            .ok()
                            .and_then(|s| {
                                teleop_protocol::decode::<teleop_protocol::Welcome>(
                                    &s.payload().to_bytes(),
                                )
                                .ok()
                            })
                            .map_or("no welcome".to_owned(), |w| format!("{:?}", w.verdict));
                        *sink.lock().unwrap().entry(verdict).or_default() += 1;
                    })
                    .await
                    .unwrap();
                n += 1;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        sent
    });
    let flood_until = Instant::now();
    let flood_s = (flood_until - flood_from).as_secs_f64();
    // The last answers, and a second for the throttled lines that the flood's last second
    // leaves due (they are written at the next occurrence, so none may come).
    std::thread::sleep(Duration::from_millis(1500));
    let grown = log_size() - log_before;
    let answers = answers.lock().unwrap().clone();
    let text = std::fs::read_to_string(&log).unwrap();
    let flood_lines: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("answered busy") || l.contains("handshake rejected"))
        .collect();
    // The first lines (all of them when throttled): a flood's thousands say nothing more.
    let shown = flood_lines[..flood_lines.len().min(12)].join("\n");
    eprintln!(
        "hello flood: {sent:?} in {flood_s:.2} s; answers {answers:?}; the slave's log grew by \
         {grown} bytes, {} lines about busy or rejected hellos:\n{shown}",
        flood_lines.len(),
    );

    // Every hello answered, each with its verdict.
    let valid = sent["valid"];
    assert_eq!(answers.get("Busy").copied(), Some(valid), "{answers:?}");
    assert_eq!(
        answers.get("Malformed").copied(),
        Some(sent["truncated"]),
        "{answers:?}"
    );
    assert_eq!(
        answers.get("WrongArm").copied(),
        Some(sent["wrong arm"]),
        "{answers:?}"
    );

    // The master kept the arm: engaged throughout, its session unchanged, its commands
    // applied all along.
    let during: Vec<_> = watch
        .states_since(flood_from)
        .into_iter()
        .filter(|(t, _)| *t <= flood_until)
        .collect();
    assert!(
        during.len() as f64 > 200.0 * flood_s,
        "only {} states in the {flood_s:.1} s flood",
        during.len()
    );
    for (_, s) in &during {
        assert_eq!(s.mode, SlaveMode::Engaged, "the master lost the arm");
        assert_eq!(s.session_tag, before.session_tag, "the session changed");
    }
    let advanced = during.last().unwrap().1.echo_seq - during[0].1.echo_seq;
    assert!(
        advanced as f64 > 200.0 * flood_s,
        "the master's commands advanced by only {advanced}"
    );

    // The log stayed small.
    assert!(
        grown <= FLOOD_LOG_BOUND_BYTES,
        "the slave's log grew by {grown} bytes during the flood (bound \
         {FLOOD_LOG_BOUND_BYTES}), {} lines about busy or rejected hellos:\n{shown}",
        flood_lines.len()
    );

    // Counters of the states too: commands of no session (foreign), undecodable commands
    // (invalid) and malformed probes, each put as it is (Block: every one reaches the slave).
    const EXTRA: u64 = 100;
    let foreign = |i: u64| {
        teleop_protocol::encode_to_vec(&Command {
            seq: 1 + i,
            ..Command::default()
        })
        .unwrap()
    };
    let garbage = |_: u64| vec![0xFF, 0x13, 0x37];
    watch.runtime().block_on(async {
        type Payload = fn(u64) -> Vec<u8>;
        let extra: [(String, Payload); 3] = [
            (keys().cmd(), foreign),
            (keys().cmd(), garbage),
            (keys().probe(), garbage),
        ];
        for (key, payload) in extra {
            let publisher = watch
                .session()
                .declare_publisher(key)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap();
            for i in 0..EXTRA {
                publisher.put(payload(i)).await.unwrap();
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    });
    let counted = settle(&watch, |s| {
        u64::from(s.counters.foreign - before.counters.foreign) >= EXTRA
            && u64::from(s.counters.invalid - before.counters.invalid) >= EXTRA
    });
    assert_eq!(
        u64::from(counted.counters.foreign - before.counters.foreign),
        EXTRA
    );
    assert_eq!(
        u64::from(counted.counters.invalid - before.counters.invalid),
        EXTRA
    );

    // The final status line at SIGINT keeps the counters.
    let status = slave.stop(Duration::from_secs(10)).unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "slave: {status}\n{text}");
    let last = text
        .lines()
        .rev()
        .find(|l| l.contains(" busy_hellos="))
        .unwrap_or_else(|| panic!("no final status line:\n{text}"));
    eprintln!("the slave's final status: {last}");
    assert_eq!(field(last, "busy_hellos"), Some(valid), "{last}");
    assert_eq!(field(last, "handshakes"), Some(1), "{last}");
    assert_eq!(
        field(last, "foreign"),
        Some(u64::from(before.counters.foreign) + EXTRA),
        "{last}"
    );
    assert_eq!(
        field(last, "invalid"),
        Some(u64::from(before.counters.invalid) + EXTRA),
        "{last}"
    );
    assert_eq!(field(last, "malformed_probes"), Some(EXTRA), "{last}");
    let commands = field(last, "commands").unwrap_or(0);
    assert!(
        commands > advanced,
        "the final status counts {commands} commands: {last}"
    );
}

// ---------------------------------------------------------------------------------------
// Issue #25: reading the wire is not enough. The attacker is the state watcher's zenoh
// session, a direct peer of both programs on the open loopback setup: it reads every `cmd`
// the master sends and every `state` the slave sends, as a client on the slave's port can.

/// A real master engaged on the circle script, connected to the slave and to the watcher
/// (so that the watcher reads its commands), and the slave's state once engaged.
fn engaged_master(endpoint: &str, watch: &StateWatcher, extra: &[&str]) -> (ChildGuard, State) {
    let master = ChildGuard::spawn(
        "teleop-master",
        Process::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--quiet", "--script", "circle"])
            .args(["--connect", endpoint, "--connect", &watch.endpoint])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    watch.wait_for(
        "engaged",
        Duration::from_secs(30),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
    std::thread::sleep(Duration::from_millis(500));
    (master, watch.latest())
}

/// Subscribes the watcher to `cmd` and returns the newest payload the master sent, as read
/// off the wire.
fn sniff_command(watch: &StateWatcher) -> Vec<u8> {
    let seen: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let sink = Arc::clone(&seen);
    let _sub = watch
        .runtime()
        .block_on(async {
            watch
                .session()
                .declare_subscriber(keys().cmd())
                .callback(move |s| *sink.lock().unwrap() = Some(s.payload().to_bytes().to_vec()))
                .await
        })
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(bytes) = seen.lock().unwrap().clone() {
            return bytes;
        }
        assert!(Instant::now() < deadline, "no command read off the wire");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Puts each payload on `key` from the watcher's session, every one delivered (`Block`),
/// one a millisecond.
fn inject(watch: &StateWatcher, key: String, payloads: &[Vec<u8>]) {
    watch.runtime().block_on(async {
        let publisher = watch
            .session()
            .declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
        for p in payloads {
            publisher.put(p.clone()).await.unwrap();
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    });
}

/// The largest tracking error of the states in `[from, until]`: the arm against the real
/// master's commands (an attacker in control would put it where the attacker says).
fn max_error_m(watch: &StateWatcher, from: Instant, until: Instant) -> f32 {
    watch
        .states_since(from)
        .iter()
        .filter(|(t, _)| *t <= until)
        .map(|(_, s)| s.tracking_error_m)
        .fold(0.0f32, f32::max)
}

#[test]
fn sniffed_commands_reinjected_with_the_session_id_never_move_the_arm() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let (_master, _) = engaged_master(&endpoint, &watch, &["--seconds", "30"]);
    let reference_from = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let ref_error_m = max_error_m(&watch, reference_from, Instant::now());
    let before = watch.latest();

    // The attack of the issue: read one command (its session id is on the wire), then send
    // the attacker's own under that id: a sequence a million ahead, a new epoch, the button
    // held, a pose 0.1 m away. Half keep the sniffed tag (now over other bytes), half carry
    // none (zero).
    let sniffed = sniff_command(&watch);
    let stolen: Command = teleop_protocol::decode(&sniffed).unwrap();
    let mut far = stolen.pose;
    far.position_m[2] += 0.1;
    let sniffed_tag = sniffed[sniffed.len() - 16..].to_vec();
    let forged: Vec<Vec<u8>> = (1..=2000u64)
        .map(|n| {
            let mut bytes = teleop_protocol::encode_to_vec(&Command {
                seq: stolen.seq + 1_000_000 + n,
                sent_ns: stolen.sent_ns + n * 1_000_000,
                pose: far,
                buttons: Buttons {
                    operator_present: !n.is_multiple_of(50),
                    clutch: false,
                },
                engage_epoch: 1_000 + (n / 100) as u32,
                ..stolen
            })
            .unwrap();
            if n.is_multiple_of(2) {
                let at = bytes.len() - 16;
                bytes[at..].copy_from_slice(&sniffed_tag);
            }
            bytes
        })
        .collect();
    let attack_from = Instant::now();
    inject(&watch, keys().cmd(), &forged);
    let attack_until = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let ref_error_m = ref_error_m.max(max_error_m(
        &watch,
        attack_until + Duration::from_millis(100),
        Instant::now(),
    ));

    let during = watch.states_since(attack_from);
    assert!(during.len() > 500, "only {} states", during.len());
    for (_, s) in &during {
        assert_eq!(s.mode, SlaveMode::Engaged, "the master lost the arm");
        assert!(
            s.echo_seq < stolen.seq + 1_000_000,
            "the slave applied an injected command {}",
            s.echo_seq
        );
        assert_eq!(s.session_tag, before.session_tag, "the session changed");
    }
    // At the arm: its error to the real master's commands is what it is without the attack
    // (within 2 mm); the attacker in control put it 100 mm away (issue #25). The 2 mm is
    // twice the most a flood has added: alone the error during it reads 0.2-0.5 mm below
    // the reference, but one CI run on two loaded cores read 8.00 mm against 6.89 mm, the
    // real commands queued behind 2000 forged ones on the same socket.
    let attack_error_m = max_error_m(&watch, attack_from, attack_until);
    eprintln!(
        "tracking error: without the attack {:.2} mm, during it {:.2} mm",
        ref_error_m * 1e3,
        attack_error_m * 1e3
    );
    assert!(
        attack_error_m <= ref_error_m + 2e-3,
        "the arm left the master's path: {:.2} mm against {:.2} mm",
        attack_error_m * 1e3,
        ref_error_m * 1e3
    );
    // At the counters: every injected command unauthenticated, none foreign or reordered.
    let after = settle(&watch, |s| {
        u64::from(s.counters.unauthenticated - before.counters.unauthenticated)
            >= forged.len() as u64
    });
    assert_eq!(
        u64::from(after.counters.unauthenticated - before.counters.unauthenticated),
        forged.len() as u64,
        "unauthenticated count"
    );
    assert_eq!(after.counters.foreign, before.counters.foreign);
    assert!(
        after.echo_seq > before.echo_seq,
        "the master's commands stopped"
    );
}

#[test]
fn a_forged_release_ends_nothing_and_a_hello_after_it_is_busy() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let (_master, _) = engaged_master(&endpoint, &watch, &["--seconds", "30"]);
    let reference_from = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let ref_error_m = max_error_m(&watch, reference_from, Instant::now());
    let before = watch.latest();

    // Releases of the sniffed session: with the sniffed command's tag, and with none.
    let sniffed = sniff_command(&watch);
    let stolen: Command = teleop_protocol::decode(&sniffed).unwrap();
    let release = teleop_protocol::encode_to_vec(&Release {
        session: stolen.session,
    })
    .unwrap();
    let mut with_tag = release.clone();
    let at = with_tag.len() - 16;
    with_tag[at..].copy_from_slice(&sniffed[sniffed.len() - 16..]);
    let attack_from = Instant::now();
    inject(&watch, keys().release(), &[release, with_tag]);
    // Then the attacker's own hello, as in the issue (it was Accepted 1.7 ms later): Busy,
    // since the release changed nothing.
    let attacker = RawMaster::connect(&endpoint);
    let answer = attacker.hello();
    std::thread::sleep(Duration::from_millis(1000));
    let attack_until = Instant::now();
    match answer {
        Err(HandshakeError::Busy { .. }) => {}
        other => panic!("the attacker's hello after its release was not Busy: {other:?}"),
    }

    // The reference on both sides of the attack: the script's own tracking error.
    std::thread::sleep(Duration::from_millis(1000));
    let ref_error_m = ref_error_m.max(max_error_m(
        &watch,
        attack_until + Duration::from_millis(100),
        Instant::now(),
    ));
    for (_, s) in watch.states_since(attack_from) {
        assert_eq!(s.mode, SlaveMode::Engaged, "the operator lost the arm");
        assert_eq!(s.session_tag, before.session_tag, "the session ended");
    }
    let attack_error_m = max_error_m(&watch, attack_from, attack_until);
    eprintln!(
        "tracking error: without the attack {:.2} mm, during it {:.2} mm",
        ref_error_m * 1e3,
        attack_error_m * 1e3
    );
    assert!(
        attack_error_m <= ref_error_m + 2e-3,
        "the arm left the master's path: {:.2} mm against {:.2} mm",
        attack_error_m * 1e3,
        ref_error_m * 1e3
    );
    let after = settle(&watch, |s| {
        s.counters.unauthenticated - before.counters.unauthenticated >= 2
    });
    assert_eq!(
        after.counters.unauthenticated - before.counters.unauthenticated,
        2,
        "both forged releases counted"
    );
    assert!(
        after.echo_seq > before.echo_seq,
        "the master's commands stopped"
    );
}

/// The master's end-of-run summary, from `--summary-json`.
fn read_summary(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn forged_states_toward_the_master_push_no_force() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary_path = dir.path().join("summary.json");
    let (mut master, engaged) = engaged_master(
        &endpoint,
        &watch,
        &[
            "--seconds",
            "8",
            "--summary-json",
            summary_path.to_str().unwrap(),
        ],
    );

    // States of the operator's session (its tag is in every state) saying the arm is held
    // 0.3 m off: the force model would render a wall, the force clamped at its maximum. Each
    // is the newest real state (so it echoes a command the master just sent) with a
    // sequence ahead of the real one, so that only the tag refuses it. Two seconds at 500 Hz.
    const FORGED: u64 = 1000;
    watch.runtime().block_on(async {
        let publisher = watch
            .session()
            .declare_publisher(keys().state())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
        for n in 1..=FORGED {
            let real = watch.latest();
            let mut s = State {
                seq: real.seq + 1_000_000 + n,
                ..real
            };
            s.set_position_error_m([0.3, 0.0, -0.3]);
            let mut bytes = teleop_protocol::encode_to_vec(&s).unwrap();
            // A made-up tag on every other one (the rest carry the zero tag).
            if n.is_multiple_of(2) {
                let at = bytes.len() - 16;
                bytes[at..].copy_from_slice(&[0xa5; 16]);
            }
            publisher.put(bytes).await.unwrap();
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    });
    let _ = engaged;
    let status = master
        .wait_timeout(Duration::from_secs(30))
        .unwrap()
        .expect("the master ends after its --seconds");
    assert!(status.success(), "master: {status}");
    let summary = read_summary(&summary_path);
    let num = |path: &[&str]| {
        path.iter()
            .fold(&summary, |v, p| &v[*p])
            .as_f64()
            .unwrap_or_else(|| panic!("{path:?} in {summary}"))
    };
    eprintln!(
        "master: max force {:.3} N, {} states unauthenticated, {} received",
        num(&["totals", "max_force_n"]),
        num(&["states_unauthenticated"]),
        num(&["states_received"])
    );
    // Every forged state was refused before the loop, and the operator's hand felt nothing
    // of them: the largest force of the run is the script's own (measured 0.236 N in every
    // run with the attack refused), where the forged 0.3 m wall, let through, rendered
    // 1.03 N (the passivity pool and the ramp hold it below the 3.3 N clamp). The bound is
    // twice the measured figure.
    assert_eq!(num(&["states_unauthenticated"]), FORGED as f64);
    assert!(
        num(&["totals", "max_force_n"]) < 0.5,
        "the forged states pushed the stylus: {summary}"
    );
    assert_eq!(num(&["sessions_lost"]), 0.0, "{summary}");
}

#[test]
fn an_operator_key_the_slave_does_not_authorise_is_refused_and_moves_nothing() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name);
    // The keys, issued as an operator would: `keygen` writes the secret and prints the line.
    let keygen = |program_name: &str, file: &str| -> String {
        let out = Process::new(program(program_name).unwrap())
            .args(["keygen", "--out"])
            .arg(path(file))
            .args(["--comment", file])
            .output()
            .unwrap();
        assert!(out.status.success(), "{out:?}");
        String::from_utf8(out.stdout).unwrap().trim().to_owned()
    };
    let robot_line = keygen("teleop-slave", "robot.key");
    let alice_line = keygen("teleop-master", "alice.key");
    let _bob_line = keygen("teleop-master", "bob.key");
    std::fs::write(
        path("slave.toml"),
        format!(
            "[auth]\nidentity_key_file = {:?}\nauthorized_operators = [{alice_line:?}]\n",
            path("robot.key")
        ),
    )
    .unwrap();
    let master_config = |who: &str| {
        let file = path(&format!("{who}.toml"));
        std::fs::write(
            &file,
            format!(
                "[auth]\nidentity_key_file = {:?}\nrobot_key = {robot_line:?}\n",
                path(&format!("{who}.key"))
            ),
        )
        .unwrap();
        file
    };
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let slave_cfg = path("slave.toml");
    let _slave = spawn_slave(
        &endpoint,
        "kinematic",
        &["--config", slave_cfg.to_str().unwrap()],
    );
    let watch = StateWatcher::start(&endpoint).unwrap();
    let rest = holding_state(&watch);

    // Bob's key and no key: refused by name at the handshake.
    let bob = teleop_protocol::auth::files::load_identity(&path("bob.key")).unwrap();
    for identity in [Some(bob), None] {
        let m = RawMaster::connect_as(&endpoint, identity);
        match m.hello() {
            Err(HandshakeError::Unauthorized { .. }) => {}
            other => panic!("an unauthorised operator was not refused: {other:?}"),
        }
    }
    // The real master with Bob's key: it ends with the reason, and the arm never moved.
    let bob_cfg = master_config("bob");
    let out = Process::new(program("teleop-master").unwrap())
        .args(["run", "--device", "sim", "--quiet", "--script", "circle"])
        .args(["--connect", &endpoint, "--seconds", "10"])
        .arg("--config")
        .arg(&bob_cfg)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "Bob's master ran: {stderr}");
    assert!(
        stderr.contains("does not authorise operator key"),
        "Bob's master did not say why: {stderr}"
    );
    let after_bob = watch.latest();
    assert_eq!(after_bob.mode, SlaveMode::Holding);
    assert!(max_joint_change(&after_bob, &rest) < 1e-3, "the arm moved");
    // Alice's master, with the robot's key pinned, engages.
    let alice_cfg = master_config("alice");
    let _alice = ChildGuard::spawn(
        "teleop-master",
        Process::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--quiet", "--script", "circle"])
            .args(["--connect", &endpoint, "--seconds", "20"])
            .arg("--config")
            .arg(&alice_cfg)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    watch.wait_for(
        "engaged by the authorised operator",
        Duration::from_secs(30),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
}

#[test]
fn a_master_whose_session_was_taken_says_so_handshakes_again_and_needs_a_fresh_press() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let summary_path = dir.path().join("summary.json");
    let log_path = dir.path().join("master.log");
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    // The real master, its operator button held from start to end (the circle script).
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Process::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--quiet", "--script", "circle"])
            .args(["--connect", &endpoint, "--seconds", "12"])
            .arg("--summary-json")
            .arg(&summary_path)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log_path).unwrap()),
    )
    .unwrap();
    watch.wait_for(
        "engaged",
        Duration::from_secs(30),
        |s| s.mode == SlaveMode::Engaged,
        String::new,
    );
    let first = watch.latest().session_tag;
    // The master freezes (a laptop that stalls): its commands go stale, and a second master
    // takes the slave by the protocol's rules.
    master.signal(libc::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let b = RawMaster::connect(&endpoint);
    b.take_session();
    b.set(watch.latest().ee_pose, false);
    b.sending(true);
    master.signal(libc::SIGCONT).unwrap();
    let taken = Instant::now();
    watch.wait_for(
        "B's session",
        Duration::from_secs(5),
        |s| s.session_tag != first && s.session_tag.0 != 0,
        String::new,
    );
    std::thread::sleep(Duration::from_millis(1500));
    // B leaves: the first master handshakes again, its button still held: no engagement.
    b.release();
    drop(b);
    let released = Instant::now();
    watch.wait_for(
        "the first master's new session",
        Duration::from_secs(10),
        |s| s.session_tag != first && s.session_tag.0 != 0 && s.echo_seq > 0,
        String::new,
    );
    std::thread::sleep(Duration::from_millis(1000));
    for (_, s) in watch.states_since(taken) {
        assert_ne!(
            s.mode,
            SlaveMode::Engaged,
            "engaged without a fresh press after the session was taken"
        );
    }
    assert!(watch.states_since(released).len() > 300);
    let status = master
        .wait_timeout(Duration::from_secs(30))
        .unwrap()
        .expect("the master ends after its --seconds");
    let log = std::fs::read_to_string(&log_path).unwrap();
    assert!(status.success(), "master: {status}\n{log}");
    assert!(
        log.contains("the session ended under this master"),
        "the operator was not told:\n{log}"
    );
    let summary = read_summary(&summary_path);
    assert_eq!(summary["sessions_lost"].as_f64(), Some(1.0), "{summary}");
    assert!(
        summary["states_foreign"].as_f64().unwrap_or(0.0) > 0.0,
        "{summary}"
    );
}

/// Declares a liveliness token at `key` from `m`'s zenoh session (any peer may: zenoh does
/// not authenticate tokens).
fn declare_token(m: &RawMaster, key: &str) -> zenoh::liveliness::LivelinessToken {
    m.rt.block_on(async {
        m.link
            .session()
            .liveliness()
            .declare_token(key.to_owned())
            .await
    })
    .unwrap()
}

/// Issue #25, "the liveliness token tied to the key": the holder's token is named by its
/// session's keys, so a token an impostor declares at the holder's old-style name
/// (`alive/master/<zid>`, with the zenoh id any `Busy` names) is nobody's. Declared and
/// withdrawn over and over while the holder is engaged, it ends nothing; kept up while the
/// holder is killed, it does not hide the loss. With the zid naming put back, the first part
/// passes (zenoh reports one key's tokens as one, so a copy withdrawn while the holder's own
/// lives changes nothing) and the second fails: the slave kept the dead holder's session,
/// present by the impostor's token, past the 5 s wait.
#[test]
fn a_token_at_the_holders_zenoh_id_changes_nothing_at_the_slave() {
    let _serial = one_at_a_time();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "kinematic", &[]);
    let watch = StateWatcher::start(&endpoint).unwrap();
    let (master, _) = engaged_master(&endpoint, &watch, &["--seconds", "60"]);
    // The reference: the script's own tracking error on both sides of the attack, each
    // side as long as the attack (the circle has faster and slower parts).
    let reference_from = Instant::now();
    std::thread::sleep(Duration::from_millis(2500));
    let ref_error_m = max_error_m(&watch, reference_from, Instant::now());
    let before = watch.latest();

    // The impostor learns the holder's zenoh id as anyone can: its hello is answered Busy,
    // naming the holder.
    let impostor = RawMaster::connect(&endpoint);
    let holder_zid = match impostor.hello() {
        Err(HandshakeError::Busy { zid, .. }) => zid,
        other => panic!("the impostor's hello was not Busy: {other:?}"),
    };
    let old_name = keys().alive_master(&holder_zid).unwrap();

    // 1. The token at the holder's zenoh id, declared and withdrawn five times.
    let attack_from = Instant::now();
    for _ in 0..5 {
        let token = declare_token(&impostor, &old_name);
        std::thread::sleep(Duration::from_millis(200));
        drop(token);
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(300));
    let attack_until = Instant::now();
    std::thread::sleep(Duration::from_millis(2500));
    let ref_error_m = ref_error_m.max(max_error_m(&watch, attack_until, Instant::now()));
    let during: Vec<_> = watch
        .states_since(attack_from)
        .into_iter()
        .filter(|(t, _)| *t <= attack_until)
        .collect();
    assert!(during.len() > 500, "only {} states", during.len());
    for (_, s) in &during {
        assert_eq!(s.mode, SlaveMode::Engaged, "the operator lost the arm");
        assert_eq!(s.session_tag, before.session_tag, "the session ended");
    }
    let attack_error_m = max_error_m(&watch, attack_from, attack_until);
    eprintln!(
        "tracking error: without the impostor {:.2} mm, during its tokens {:.2} mm",
        ref_error_m * 1e3,
        attack_error_m * 1e3
    );
    assert!(
        attack_error_m <= ref_error_m + 2e-3,
        "the arm left the master's path: {:.2} mm against {:.2} mm",
        attack_error_m * 1e3,
        ref_error_m * 1e3
    );
    assert!(
        watch.latest().echo_seq > before.echo_seq,
        "the master's commands stopped"
    );

    // 2. The token at the holder's zenoh id kept up, and the holder killed: the slave sees
    // its holder lost (the session ends, its states carry no session) through the token
    // named by the session, as without the impostor.
    let _kept = declare_token(&impostor, &old_name);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(watch.latest().session_tag, before.session_tag);
    let killed = Instant::now();
    master.signal(libc::SIGKILL).unwrap();
    let ended = watch.wait_for(
        "the session's end after the holder's death",
        Duration::from_secs(5),
        |s| s.session_tag == teleop_protocol::SessionTag::NONE,
        String::new,
    );
    let gap = ended.saturating_duration_since(killed);
    eprintln!("the slave ended the dead holder's session {gap:?} after SIGKILL");
    // The kernel closes the dead master's socket at once, its session's token goes and the
    // slave's presence check (every 5 ms) ends the session: measured 21-32 ms in a test
    // build. The bound is 70 ms, about twice the largest.
    assert!(
        gap <= Duration::from_millis(70),
        "the slave ended the dead holder's session {gap:?} after it died"
    );
}
