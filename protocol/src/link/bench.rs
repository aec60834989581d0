//! Side-by-side ping-pong: raw zenoh versus the protocol's probe path, in one run.
//!
//! Two sessions in this process are connected over loopback TCP (peer mode, explicit
//! endpoints, scouting off). Both arms use the same QoS (express, `RealTime`, `Drop`), the
//! same payload sizes, answer from the ponger's callback and stamp the pinger's receive time
//! in its callback:
//!
//! - **raw**: the ping is opaque bytes of the size of an encoded [`Probe`] (the sequence
//!   number in its first 8 bytes); the pong copies the sequence number into a buffer of the
//!   size of an encoded [`ProbeReply`];
//! - **probe**: [`Probe`] and [`ProbeReply`] as the programs send them: through
//!   [`crate::codec`] and [`TypedPublisher::put_sealed`], [`Link::serve_probes`] (which
//!   answers a probe only when its tag verifies, as the slave's session gate does) and
//!   [`Link::subscribe_raw_with`] into a [`Mailbox`], the reply's tag verified before it is
//!   stored (as the master's bench does). Both ends hold the keys of a real handshake
//!   ([`crate::auth::Initiator`] and [`crate::auth::Responder`], run in-process before the
//!   first ping), so the arm's round trip carries authentication's whole cost: an HMAC to
//!   tag and one to check in each direction.
//!
//! The arms alternate in rounds so that the machine's load falls on both alike. One ping is
//! in flight at a time; a pong missing after `reply_timeout` counts as lost.

use super::{Link, LinkConfig, LinkError, SessionMode, TypedPublisher};
use crate::auth::{Initiator, MacKey, PublicKey, Responder, SessionKeys};
use crate::codec::encode_to_vec;
use crate::keys::KeySpace;
use crate::mailbox::Mailbox;
use crate::stats::{summarize, HistogramSummary, HISTOGRAM_MAX_NS};
use crate::time::monotonic_ns;
use crate::SessionTag;
use crate::{Probe, ProbeReply};
use hdrhistogram::Histogram;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct PingPongConfig {
    /// Measured pings per arm (over all rounds).
    pub samples: usize,
    /// Unmeasured pings per arm before the first round.
    pub warmup: usize,
    /// Number of alternations between the arms.
    pub rounds: usize,
    /// Pause between a pong and the next ping (zero: back to back).
    pub interval: Duration,
    /// How long to wait for a pong before counting it lost.
    pub reply_timeout: Duration,
    /// The TCP endpoint the ponger listens on (`tcp/127.0.0.1:<port>`); `None` picks a free
    /// loopback port.
    pub endpoint: Option<String>,
}

impl Default for PingPongConfig {
    fn default() -> Self {
        PingPongConfig {
            samples: 10_000,
            warmup: 1_000,
            rounds: 10,
            interval: Duration::ZERO,
            reply_timeout: Duration::from_millis(100),
            endpoint: None,
        }
    }
}

/// The result of one arm.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ArmReport {
    /// `raw zenoh` or `probe`.
    pub name: &'static str,
    /// Ping payload size, bytes.
    pub ping_bytes: usize,
    /// Pong payload size, bytes.
    pub pong_bytes: usize,
    /// Round-trip times.
    pub rtt: HistogramSummary,
    /// Pings without a pong within the timeout.
    pub lost: u64,
}

/// The result of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PingPongReport {
    /// The loopback endpoint used.
    pub endpoint: String,
    /// Pause between pings, microseconds.
    pub interval_us: u64,
    /// The raw zenoh arm.
    pub raw: ArmReport,
    /// The protocol's probe arm (sealed and verified with the session keys).
    pub probe: ArmReport,
    /// Probes the ponger refused because their tag failed (0 unless something is broken).
    pub probes_unauthenticated: u64,
    /// Replies the pinger dropped because their tag failed (0 unless something is broken).
    pub replies_unauthenticated: u64,
    /// `probe.p50 / raw.p50`.
    pub p50_ratio: f64,
    /// `probe.p99 / raw.p99`.
    pub p99_ratio: f64,
}

fn free_loopback_endpoint() -> Result<String, LinkError> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| LinkError::Open {
        reason: format!("cannot find a free loopback port: {e}"),
    })?;
    let port = listener
        .local_addr()
        .map_err(|e| LinkError::Open {
            reason: crate::link::zenoh_reason(e),
        })?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

/// One side of the raw arm and one of the probe arm, ready to ping.
struct Arms {
    raw_ping: zenoh::pubsub::Publisher<'static>,
    raw_pongs: Arc<Mailbox<(u64, u64)>>,
    probe_ping: TypedPublisher<Probe>,
    probe_pongs: Arc<Mailbox<super::Received<ProbeReply>>>,
    /// The session the probes name and the master's key that tags them.
    session: crate::SessionId,
    probe_key: MacKey,
    probes_refused: Arc<AtomicU64>,
    replies_refused: Arc<AtomicU64>,
    ping_bytes: usize,
    pong_bytes: usize,
    // Kept alive for the run.
    _keep: Vec<Box<dyn std::any::Any + Send>>,
}

async fn control_publisher(
    link: &Link,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, LinkError> {
    link.session()
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| LinkError::Declare {
            what: "publisher",
            key,
            reason: crate::link::zenoh_reason(e),
        })
}

fn declare_error<'k>(
    what: &'static str,
    key: &'k str,
) -> impl FnOnce(zenoh::Error) -> LinkError + 'k {
    move |e| LinkError::Declare {
        what,
        key: key.to_owned(),
        reason: crate::link::zenoh_reason(e),
    }
}

/// The session keys of one real handshake, as the master and the slave each derive them
/// (no identities: the demo's key agreement), and the session's id and tag.
fn session_keys() -> Result<(SessionKeys, SessionKeys, crate::SessionId, SessionTag), LinkError> {
    let fail = |e: crate::auth::AuthError| LinkError::Open {
        reason: format!("the bench's key agreement failed: {e}"),
    };
    let (session, tag) = (crate::SessionId([0x5e; 16]), SessionTag(0x5e55_1011));
    let hello = crate::Hello {
        role: crate::Role::Master,
        robot: "bench".into(),
        arm: "loopback".into(),
        software_version: env!("CARGO_PKG_VERSION").into(),
        software_name: "bench".into(),
        zid: "bench".into(),
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    };
    let welcome = crate::Welcome {
        role: crate::Role::Slave,
        robot: "bench".into(),
        arm: "loopback".into(),
        software_version: env!("CARGO_PKG_VERSION").into(),
        verdict: crate::Verdict::Accepted,
        joints: Vec::new(),
        session,
        session_tag: tag,
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: PublicKey::NONE,
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    };
    let initiator = Initiator::new(hello, None, None).map_err(fail)?;
    let sent: crate::Hello =
        crate::codec::decode(initiator.hello_bytes()).map_err(|e| LinkError::Open {
            reason: format!("the bench's hello does not decode: {e}"),
        })?;
    let (welcome_bytes, slave_keys) = Responder::new(None)
        .accept(initiator.hello_bytes(), &sent, welcome)
        .map_err(fail)?;
    let (_, master_keys) = initiator.finish(&welcome_bytes).map_err(fail)?;
    Ok((master_keys, slave_keys, session, tag))
}

async fn set_up(pinger: &Link, ponger: &Link) -> Result<Arms, LinkError> {
    let keys = KeySpace::new("bench", "loopback")?;
    let (master_keys, slave_keys, session, tag) = session_keys()?;
    let typical_probe = Probe {
        seq: 1_000,
        sent_ns: 10_000_000_000,
        ..Probe::default()
    };
    let ping_bytes = encode_to_vec(&typical_probe)?.len();
    let pong_bytes = encode_to_vec(&ProbeReply {
        session_tag: crate::SessionTag(u64::MAX / 3),
        seq: 1_000,
        echo_sent_ns: 10_000_000_000,
        recv_ns: 10_000_000_000,
        sent_ns: 10_000_000_000,
    })?
    .len();
    let raw_ping_key = format!("{}/bench/raw_ping", keys.prefix());
    let raw_pong_key = format!("{}/bench/raw_pong", keys.prefix());

    // Raw ponger: copy the sequence number into a pong of the probe reply's size.
    let pong_pub = Arc::new(control_publisher(ponger, raw_pong_key.clone()).await?);
    let raw_ponger = ponger
        .session()
        .declare_subscriber(raw_ping_key.clone())
        .callback(move |sample| {
            let ping = sample.payload().to_bytes();
            let mut pong = vec![0u8; pong_bytes];
            let n = ping.len().min(8);
            pong[..n].copy_from_slice(&ping[..n]);
            let _ = pong_pub.put(pong).wait();
        })
        .await
        .map_err(declare_error("subscriber", &raw_ping_key))?;
    // Raw pinger: stamp the pong's arrival.
    let raw_pongs = Arc::new(Mailbox::<(u64, u64)>::new());
    let cb_pongs = Arc::clone(&raw_pongs);
    let raw_pong_sub = pinger
        .session()
        .declare_subscriber(raw_pong_key.clone())
        .callback(move |sample| {
            let recv_ns = monotonic_ns();
            let bytes = sample.payload().to_bytes();
            let mut seq = [0u8; 8];
            let n = bytes.len().min(8);
            seq[..n].copy_from_slice(&bytes[..n]);
            cb_pongs.store((u64::from_le_bytes(seq), recv_ns));
        })
        .await
        .map_err(declare_error("subscriber", &raw_pong_key))?;
    let raw_ping = control_publisher(pinger, raw_ping_key).await?;

    // Probe arm: the protocol's own path, authenticated as the programs' is. The ponger
    // answers a probe of the session whose tag verifies, tagging its reply (the slave's
    // gate, without its session table); the pinger keeps only replies whose tag verifies.
    let probes_refused = Arc::new(AtomicU64::new(0));
    let cb_refused = Arc::clone(&probes_refused);
    let SessionKeys {
        master_to_slave: slave_check,
        slave_to_master: reply_key,
    } = slave_keys;
    let responder = ponger
        .serve_probes(&keys, move |p, payload| {
            if p.session == session && slave_check.verify(payload) {
                Some((tag, Some(reply_key.clone())))
            } else {
                cb_refused.fetch_add(1, Ordering::Relaxed);
                None
            }
        })
        .await?;
    let probe_pongs = Arc::new(Mailbox::<super::Received<ProbeReply>>::new());
    let replies_refused = Arc::new(AtomicU64::new(0));
    let (cb_pongs, cb_refused) = (Arc::clone(&probe_pongs), Arc::clone(&replies_refused));
    let SessionKeys {
        master_to_slave: probe_key,
        slave_to_master: reply_check,
    } = master_keys;
    let probe_sub = pinger
        .subscribe_raw_with::<ProbeReply, _>(&keys.probe_reply(), move |r, payload| {
            if r.msg.session_tag == tag && reply_check.verify(payload) {
                cb_pongs.store(*r);
            } else {
                cb_refused.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await?;
    let probe_ping = pinger.publisher::<Probe>(&keys.probe()).await?;

    // Wait until every declaration has reached the other session.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let raw_ready = raw_ping.matching_status().await.is_ok_and(|s| s.matching());
        if raw_ready && probe_ping.has_subscribers().await {
            break;
        }
        if tokio::time::Instant::now() > deadline {
            return Err(LinkError::Open {
                reason: "the two bench sessions did not see each other within 10 s".into(),
            });
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok(Arms {
        raw_ping,
        raw_pongs,
        probe_ping,
        probe_pongs,
        session,
        probe_key,
        probes_refused,
        replies_refused,
        ping_bytes,
        pong_bytes,
        _keep: vec![
            Box::new(raw_ponger),
            Box::new(raw_pong_sub),
            Box::new(responder),
            Box::new(probe_sub),
        ],
    })
}

/// Spins (yielding now and then) until `done` or `timeout`.
fn spin_until(timeout: Duration, mut done: impl FnMut() -> Option<u64>) -> Option<u64> {
    let deadline = std::time::Instant::now() + timeout;
    let mut spins = 0u32;
    loop {
        if let Some(v) = done() {
            return Some(v);
        }
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(64) {
            if std::time::Instant::now() > deadline {
                return None;
            }
            std::thread::yield_now();
        } else {
            core::hint::spin_loop();
        }
    }
}

struct Arm {
    rtt: Histogram<u64>,
    lost: u64,
    seq: u64,
}

impl Arm {
    fn new() -> Arm {
        Arm {
            rtt: Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, 3)
                .expect("constant histogram bounds are valid"),
            lost: 0,
            seq: 0,
        }
    }
}

fn ping_raw(arms: &Arms, arm: &mut Arm, n: usize, cfg: &PingPongConfig, record: bool) {
    let mut payload = vec![0u8; arms.ping_bytes];
    for _ in 0..n {
        arm.seq += 1;
        let seq = arm.seq;
        payload[..8].copy_from_slice(&seq.to_le_bytes());
        let sent_ns = monotonic_ns();
        if arms.raw_ping.put(payload.as_slice()).wait().is_err() {
            arm.lost += u64::from(record);
            continue;
        }
        let got = spin_until(cfg.reply_timeout, || {
            arms.raw_pongs
                .load()
                .filter(|(s, _)| *s == seq)
                .map(|(_, recv_ns)| recv_ns)
        });
        match got {
            Some(recv_ns) if record => {
                arm.rtt.saturating_record(recv_ns.saturating_sub(sent_ns));
            }
            None if record => arm.lost += 1,
            _ => {}
        }
        if !cfg.interval.is_zero() {
            std::thread::sleep(cfg.interval);
        }
    }
}

fn ping_probe(arms: &Arms, arm: &mut Arm, n: usize, cfg: &PingPongConfig, record: bool) {
    for _ in 0..n {
        arm.seq += 1;
        let seq = arm.seq;
        let sent_ns = monotonic_ns();
        if arms
            .probe_ping
            .put_sealed(
                &Probe {
                    session: arms.session,
                    seq,
                    sent_ns,
                },
                &arms.probe_key,
            )
            .is_err()
        {
            arm.lost += u64::from(record);
            continue;
        }
        let got = spin_until(cfg.reply_timeout, || {
            arms.probe_pongs
                .load()
                .filter(|r| r.msg.seq == seq)
                .map(|r| r.recv_ns)
        });
        match got {
            Some(recv_ns) if record => {
                arm.rtt.saturating_record(recv_ns.saturating_sub(sent_ns));
            }
            None if record => arm.lost += 1,
            _ => {}
        }
        if !cfg.interval.is_zero() {
            std::thread::sleep(cfg.interval);
        }
    }
}

/// Runs the side-by-side ping-pong (builds its own tokio runtime: call it from plain code,
/// not from inside an async runtime).
pub fn run_ping_pong(cfg: &PingPongConfig) -> Result<PingPongReport, LinkError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| LinkError::Runtime {
            reason: crate::link::zenoh_reason(e),
        })?;
    let endpoint = match &cfg.endpoint {
        Some(e) => e.clone(),
        None => free_loopback_endpoint()?,
    };
    let (pinger, ponger, arms) = runtime.block_on(async {
        let ponger = Link::open(&LinkConfig {
            mode: Some(SessionMode::Peer),
            listen: vec![endpoint.clone()],
            multicast_scouting: Some(false),
            ..LinkConfig::default()
        })
        .await?;
        let pinger = Link::open(&LinkConfig {
            mode: Some(SessionMode::Peer),
            connect: vec![endpoint.clone()],
            multicast_scouting: Some(false),
            ..LinkConfig::default()
        })
        .await?;
        let arms = set_up(&pinger, &ponger).await?;
        Ok::<_, LinkError>((pinger, ponger, arms))
    })?;

    let mut raw = Arm::new();
    let mut probe = Arm::new();
    ping_raw(&arms, &mut raw, cfg.warmup, cfg, false);
    ping_probe(&arms, &mut probe, cfg.warmup, cfg, false);
    let rounds = cfg.rounds.max(1);
    let per_round = cfg.samples.div_ceil(rounds);
    for _ in 0..rounds {
        ping_raw(&arms, &mut raw, per_round, cfg, true);
        ping_probe(&arms, &mut probe, per_round, cfg, true);
    }
    let (ping_bytes, pong_bytes) = (arms.ping_bytes, arms.pong_bytes);
    let probes_unauthenticated = arms.probes_refused.load(Ordering::Relaxed);
    let replies_unauthenticated = arms.replies_refused.load(Ordering::Relaxed);
    drop(arms);
    runtime.block_on(async {
        let _ = pinger.close().await;
        let _ = ponger.close().await;
    });

    let raw = ArmReport {
        name: "raw zenoh",
        ping_bytes,
        pong_bytes,
        rtt: summarize(&raw.rtt),
        lost: raw.lost,
    };
    let probe = ArmReport {
        name: "probe",
        ping_bytes,
        pong_bytes,
        rtt: summarize(&probe.rtt),
        lost: probe.lost,
    };
    let ratio = |a: i64, b: i64| if b > 0 { a as f64 / b as f64 } else { f64::NAN };
    Ok(PingPongReport {
        endpoint,
        interval_us: cfg.interval.as_micros() as u64,
        p50_ratio: ratio(probe.rtt.p50_ns, raw.rtt.p50_ns),
        p99_ratio: ratio(probe.rtt.p99_ns, raw.rtt.p99_ns),
        raw,
        probe,
        probes_unauthenticated,
        replies_unauthenticated,
    })
}
