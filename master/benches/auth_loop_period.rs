//! The haptic loop's period with authentication in place against without it, in one run
//! (issue #25's target: "the haptic loop's period unchanged: the work stays off the 1 kHz
//! thread").
//!
//! Why this shape: the tags are made and checked on the command publisher's thread and in
//! zenoh's callbacks, never on the servo's; what could still reach the loop is the CPU those
//! threads take beside it on a small machine. So each arm runs the real polled loop
//! (simulated operator on the circle script, controller, servo, statistics) at 1 kHz with a
//! session's traffic around it, as the master runs it:
//!
//! - a command publisher woken by the servo after every tick (as the master's), which takes
//!   the newest command, encodes it and puts it over a zenoh loopback link to a subscriber
//!   standing for the slave;
//! - a thread standing for the slave's state publisher, one state a millisecond back to the
//!   master's state callback, which stores it into the servo's mailbox.
//!
//! In the `sealed` arm every command is tagged with the master-to-slave key of a real
//! handshake and checked at the receiver, every state tagged with the slave-to-master key and
//! checked in the master's callback before it is stored; in the `plain` arm the same bytes go
//! with their zero tags and nobody checks them. The arms alternate, round by round (the
//! order flipped each round), so that the machine's load falls on both alike; the figures
//! are each arm's median over the rounds, and the verdict is their ratio (sealed / plain),
//! which stays steady on a shared machine where the absolute figures do not.
//!
//! Run: `cargo bench -p teleop-master --bench auth_loop_period` (`AUTH_LOOP_ROUNDS`, default
//! 6, and `AUTH_LOOP_SECONDS` per arm and round, default 2, change the run's length).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use teleop_master::control::{ControlConfig, Controller};
use teleop_master::device::sim::SimDevice;
use teleop_master::device::HapticDevice;
use teleop_master::haptic_loop::{run_polled, tighten_timer_slack, LoopConfig};
use teleop_master::servo::HapticServo;
use teleop_master::shared::Shared;
use teleop_protocol::auth::{Initiator, Responder};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig, SessionMode, TypedPublisher};
use teleop_protocol::stats::atomic::LoopSummary;
use teleop_protocol::time::monotonic_ns;
use teleop_protocol::{
    encode, Command, Hello, MacKey, PublicKey, Role, SessionId, SessionKeys, SessionTag, State,
    Verdict, Welcome,
};

const PERIOD_NS: u64 = 1_000_000;
const SESSION: SessionId = SessionId([0x5e; 16]);
const TAG: SessionTag = SessionTag(0x5e55_1011);

/// The keys both ends of one real handshake derive (the demo's: no identities).
fn session_keys() -> (SessionKeys, SessionKeys) {
    let hello = Hello {
        role: Role::Master,
        robot: "bench".into(),
        arm: "left".into(),
        software_version: "bench".into(),
        software_name: "teleop-master".into(),
        zid: "bench".into(),
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    };
    let welcome = Welcome {
        role: Role::Slave,
        robot: "bench".into(),
        arm: "left".into(),
        software_version: "bench".into(),
        verdict: Verdict::Accepted,
        joints: Vec::new(),
        session: SESSION,
        session_tag: TAG,
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: PublicKey::NONE,
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    };
    let initiator = Initiator::new(hello, None, None).unwrap();
    let sent = teleop_protocol::decode::<Hello>(initiator.hello_bytes()).unwrap();
    let (bytes, slave) = Responder::new(None)
        .accept(initiator.hello_bytes(), &sent, welcome)
        .unwrap();
    let (_, master) = initiator.finish(&bytes).unwrap();
    (master, slave)
}

/// Whether `payload` carries a zero tag: a message of the plain arm, still in flight when
/// the sealed arm began (not counted as a failed check).
fn untagged(payload: &[u8]) -> bool {
    payload.len() >= 16 && payload[payload.len() - 16..].iter().all(|b| *b == 0)
}

/// Encodes `msg` into `buf` and, when `key` is given, tags it: what `put_sealed` does.
fn encode_into<'b, M: teleop_protocol::WireMessage>(
    msg: &M,
    key: Option<&MacKey>,
    buf: &'b mut [u8; 256],
) -> &'b [u8] {
    let n = encode(msg, buf).unwrap().len();
    if let Some(k) = key {
        k.seal(&mut buf[..n]);
    }
    &buf[..n]
}

/// The session's traffic outside the loop, for the whole run; `sealed` picks the arm.
struct Traffic {
    sealed: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    commands: Arc<TypedPublisher<Command>>,
    /// Where the master's state callback stores: the state mailbox of the round's servo
    /// (set at the start of each round; a lock on the callback's thread, never the servo's).
    states_in: Arc<Mutex<Option<Arc<Shared>>>>,
    master_keys: SessionKeys,
    checked: Arc<AtomicU64>,
    failed: Arc<AtomicU64>,
    _keep: Vec<Box<dyn std::any::Any + Send>>,
    links: Vec<Link>,
    slave_thread: Option<std::thread::JoinHandle<()>>,
}

fn free_endpoint() -> String {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", listener.local_addr().unwrap().port())
}

fn start_traffic(rt: &tokio::runtime::Runtime) -> Traffic {
    let keys = KeySpace::new("bench", "left").unwrap();
    let (master_keys, slave_keys) = session_keys();
    let endpoint = free_endpoint();
    let sealed = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let checked = Arc::new(AtomicU64::new(0));
    let failed = Arc::new(AtomicU64::new(0));
    let states_in: Arc<Mutex<Option<Arc<Shared>>>> = Arc::new(Mutex::new(None));
    let (master, slave, commands, state_pub, keep) = rt.block_on(async {
        let slave = Link::open(&LinkConfig {
            mode: Some(SessionMode::Peer),
            listen: vec![endpoint.clone()],
            multicast_scouting: Some(false),
            ..LinkConfig::default()
        })
        .await
        .unwrap();
        let master = Link::open(&LinkConfig {
            mode: Some(SessionMode::Peer),
            connect: vec![endpoint.clone()],
            multicast_scouting: Some(false),
            ..LinkConfig::default()
        })
        .await
        .unwrap();
        // The slave's command callback: checks the tag in the sealed arm.
        let (s, c, f) = (
            Arc::clone(&sealed),
            Arc::clone(&checked),
            Arc::clone(&failed),
        );
        let check = slave_keys.master_to_slave.clone();
        let cmd_sub = slave
            .subscribe_raw_with::<Command, _>(&keys.cmd(), move |_, payload| {
                if s.load(Ordering::Relaxed) && !untagged(payload) {
                    if check.verify(payload) {
                        c.fetch_add(1, Ordering::Relaxed);
                    } else {
                        f.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .await
            .unwrap();
        // The master's state callback: checks the tag in the sealed arm, then stores.
        let (s, c, f) = (
            Arc::clone(&sealed),
            Arc::clone(&checked),
            Arc::clone(&failed),
        );
        let check = master_keys.slave_to_master.clone();
        let into = Arc::clone(&states_in);
        let state_sub = master
            .subscribe_raw_with::<State, _>(&keys.state(), move |r, payload| {
                if s.load(Ordering::Relaxed) && !untagged(payload) {
                    if !check.verify(payload) {
                        f.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                    c.fetch_add(1, Ordering::Relaxed);
                }
                if let Some(shared) = into.lock().unwrap().as_ref() {
                    shared.state.store(*r);
                }
            })
            .await
            .unwrap();
        let commands = master.publisher::<Command>(&keys.cmd()).await.unwrap();
        let state_pub = slave.publisher::<State>(&keys.state()).await.unwrap();
        assert!(commands.wait_for_subscribers(Duration::from_secs(10)).await);
        assert!(
            state_pub
                .wait_for_subscribers(Duration::from_secs(10))
                .await
        );
        let keep: Vec<Box<dyn std::any::Any + Send>> = vec![Box::new(cmd_sub), Box::new(state_sub)];
        (master, slave, commands, state_pub, keep)
    });
    // The slave's state publisher: one state a millisecond, tagged in the sealed arm.
    let (s, st) = (Arc::clone(&sealed), Arc::clone(&stop));
    let state_key = slave_keys.slave_to_master.clone();
    let slave_thread = std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        let mut seq = 0;
        let mut next = monotonic_ns();
        while !st.load(Ordering::Relaxed) {
            next += PERIOD_NS;
            // No spinning: its timing is not measured, and a spin would take CPU from the
            // loop on a small machine that the real slave, on its own computer, does not.
            teleop_protocol::time::sleep_until(next, 0, monotonic_ns);
            seq += 1;
            let state = State {
                session_tag: TAG,
                seq,
                slave_sent_ns: monotonic_ns(),
                ..State::default()
            };
            let key = s.load(Ordering::Relaxed).then_some(&state_key);
            let _ = state_pub.put_bytes(encode_into(&state, key, &mut buf));
        }
    });
    Traffic {
        sealed,
        stop,
        commands: Arc::new(commands),
        states_in,
        master_keys,
        checked,
        failed,
        _keep: keep,
        links: vec![master, slave],
        slave_thread: Some(slave_thread),
    }
}

/// One arm's round: the real loop for `seconds` with the command publisher beside it.
fn round(traffic: &Traffic, sealed: bool, seconds: f64) -> (LoopSummary, f64) {
    traffic.sealed.store(sealed, Ordering::SeqCst);
    let mut device = SimDevice::named("circle").unwrap();
    let controller = Controller::new(ControlConfig::default(), device.info().max_force_n).unwrap();
    let shared = Arc::new(Shared::new(PERIOD_NS));
    *traffic.states_in.lock().unwrap() = Some(Arc::clone(&shared));
    shared.peer_ready.store(true, Ordering::Release);
    let handles = Arc::clone(&shared);
    let mut servo = HapticServo::new(controller, shared, monotonic_ns);
    let stop = AtomicBool::new(false);
    let cfg = LoopConfig {
        stop_at_end: false,
        ..LoopConfig::default()
    };
    let mut elapsed_s = 0.0;
    let commands = &traffic.commands;
    let key = sealed.then_some(&traffic.master_keys.master_to_slave);
    std::thread::scope(|s| {
        // The command publisher, as the master's: woken after each tick, newest command only.
        let publisher = s.spawn(|| {
            let mut buf = [0u8; 256];
            let mut seen = 0;
            while !stop.load(Ordering::Acquire) {
                std::thread::park_timeout(Duration::from_millis(2));
                let Some((v, mut cmd)) = handles.command.load_newer(seen) else {
                    continue;
                };
                seen = v;
                cmd.session = SESSION;
                let _ = commands.put_bytes(encode_into(&cmd, key, &mut buf));
            }
        });
        let _ = handles.command_waker.set(publisher.thread().clone());
        s.spawn(|| {
            std::thread::sleep(Duration::from_secs_f64(seconds));
            stop.store(true, Ordering::Release);
        });
        let start = monotonic_ns();
        s.spawn(|| run_polled(&mut device, &mut servo, &cfg, &stop, monotonic_ns).unwrap())
            .join()
            .unwrap();
        elapsed_s = (monotonic_ns() - start) as f64 * 1e-9;
        publisher.thread().unpark();
    });
    let summary = handles.loop_stats.summary();
    let mean_period_us = elapsed_s * 1e6 / summary.ticks.max(1) as f64;
    (summary, mean_period_us)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Each arm's medians over the rounds.
#[derive(Debug, Default)]
struct ArmFigures {
    mean_period_us: Vec<f64>,
    p50_us: Vec<f64>,
    p99_us: Vec<f64>,
    p999_us: Vec<f64>,
    max_us: Vec<f64>,
    compute_p99_us: Vec<f64>,
    overruns: u64,
    ticks: u64,
}

impl ArmFigures {
    fn add(&mut self, s: &LoopSummary, mean_period_us: f64) {
        let d = s.period_deviation.us();
        self.mean_period_us.push(mean_period_us);
        self.p50_us.push(d.p50_us);
        self.p99_us.push(d.p99_us);
        self.p999_us.push(d.p999_us);
        self.max_us.push(d.max_us);
        self.compute_p99_us.push(s.compute.us().p99_us);
        self.overruns += s.overruns;
        self.ticks += s.ticks;
    }

    fn row(&self, name: &str) -> String {
        format!(
            "{name:<7} {:>7} {:>12.2} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>9} {:>12.2}",
            self.ticks,
            median(self.mean_period_us.clone()),
            median(self.p50_us.clone()),
            median(self.p99_us.clone()),
            median(self.p999_us.clone()),
            median(self.max_us.clone()),
            self.overruns,
            median(self.compute_p99_us.clone()),
        )
    }
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs it with no such flag and
    // expects no benchmark (only that it builds and starts).
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    tighten_timer_slack();
    let rounds: usize = env_or("AUTH_LOOP_ROUNDS", 6);
    let seconds: f64 = env_or("AUTH_LOOP_SECONDS", 2.0);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut traffic = start_traffic(&rt);
    let (mut plain, mut sealed) = (ArmFigures::default(), ArmFigures::default());
    // Unmeasured warm-up of both arms (zenoh's buffers, the page cache, the CPU's clocks).
    round(&traffic, false, 0.5);
    round(&traffic, true, 0.5);
    for r in 0..rounds {
        for arm_sealed in [r % 2 == 0, r % 2 != 0] {
            let (s, mean) = round(&traffic, arm_sealed, seconds);
            if arm_sealed {
                sealed.add(&s, mean);
            } else {
                plain.add(&s, mean);
            }
        }
    }
    traffic.stop.store(true, Ordering::Release);
    if let Some(t) = traffic.slave_thread.take() {
        t.join().unwrap();
    }
    let (checked, failed) = (
        traffic.checked.load(Ordering::Relaxed),
        traffic.failed.load(Ordering::Relaxed),
    );
    println!(
        "haptic loop at 1 kHz beside a session's traffic, {rounds} rounds of {seconds} s per arm \
         (medians over the rounds; period deviation from 1 ms in us)"
    );
    println!(
        "{:<7} {:>7} {:>12} {:>8} {:>8} {:>8} {:>8} {:>9} {:>12}",
        "arm", "ticks", "mean period", "p50", "p99", "p99.9", "max", "overruns", "compute p99"
    );
    println!("{}", plain.row("plain"));
    println!("{}", sealed.row("sealed"));
    let ratio = |a: &[f64], b: &[f64]| median(a.to_vec()) / median(b.to_vec());
    println!(
        "sealed / plain: mean period {:.4}x, deviation p50 {:.2}x, p99 {:.2}x, p99.9 {:.2}x",
        ratio(&sealed.mean_period_us, &plain.mean_period_us),
        ratio(&sealed.p50_us, &plain.p50_us),
        ratio(&sealed.p99_us, &plain.p99_us),
        ratio(&sealed.p999_us, &plain.p999_us),
    );
    println!("tags checked in the sealed arm: {checked} (failed: {failed})");
    let links = std::mem::take(&mut traffic.links);
    drop(traffic);
    rt.block_on(async {
        for l in links {
            let _ = l.close().await;
        }
    });
}
