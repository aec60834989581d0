//! `teleop-master bench`: the latency of the real link, measured with the protocol's probes
//! before anyone operates (what the operator runs on the laptop against the robot's slave).
//!
//! Probes go out at a fixed rate on the control QoS; each reply closes a four-timestamp
//! exchange recorded into the protocol's `LinkStats` (RTT, network RTT, clock offset,
//! one-way estimates, jitter, loss). Replies are handed from zenoh's callback to a recorder
//! task through a channel, so the callback only stores.
//!
//! The slave answers only the probes of its current session, so the benchmark handshakes
//! first (a slave held by another master answers `Busy`, and the benchmark says so), stamps
//! its session into every probe, keeps only replies with its session's tag, and releases the
//! session at the end.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use teleop_kinematics::baxter::Side;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig, Received};
use teleop_protocol::master_to_slave::Probe;
use teleop_protocol::master_to_slave::Release;
use teleop_protocol::slave_to_master::ProbeReply;
use teleop_protocol::stats::{LinkStats, LinkSummary};
use teleop_protocol::time::monotonic_ns;

use crate::net::{check_welcome, hello, NetError};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// How to open the zenoh session.
    pub link: LinkConfig,
    /// Robot name in the key space.
    pub robot: String,
    /// Arm.
    pub arm: Side,
    /// Probes per second.
    pub rate_hz: f64,
    /// How long to measure.
    pub duration: Duration,
    /// How long to wait for the first reply before giving up.
    pub answer_timeout: Duration,
    /// The operator's identity and the robot key's trust.
    pub auth: crate::auth::MasterAuth,
}

/// The result.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchReport {
    /// Key the probes went to.
    pub key: String,
    /// Probe rate, Hz.
    pub rate_hz: f64,
    /// Measured time, s.
    pub seconds: f64,
    /// Probes sent while measuring.
    pub sent: u64,
    /// Link statistics of the replies.
    pub link: LinkSummary,
}

impl BenchReport {
    /// A human summary.
    pub fn text(&self) -> String {
        let ms = |ns: i64| ns as f64 / 1e6;
        let l = &self.link;
        format!(
            "{} probes at {} Hz over {:.1} s on {}: {} replies, {} lost ({:.2} %)\n\
             rtt      p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  p99.9 {:.3} ms  max {:.3} ms\n\
             network  p50 {:.3} ms  p99 {:.3} ms   (slave hold removed)\n\
             one-way  forward p50 {:.3} ms  backward p50 {:.3} ms   clock offset {}\n\
             jitter   {:.1} µs",
            self.sent,
            self.rate_hz,
            self.seconds,
            self.key,
            l.answers,
            l.lost,
            l.loss_ratio * 100.0,
            ms(l.rtt.p50_ns),
            ms(l.rtt.p90_ns),
            ms(l.rtt.p99_ns),
            ms(l.rtt.p999_ns),
            ms(l.rtt.max_ns),
            ms(l.network_rtt.p50_ns),
            ms(l.network_rtt.p99_ns),
            ms(l.forward.p50_ns),
            ms(l.backward.p50_ns),
            l.clock_offset_ns
                .map_or("n/a".to_string(), |o| format!("{:+.1} µs", o as f64 / 1e3)),
            l.jitter_ns / 1e3,
        )
    }
}

/// Errors of the benchmark.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BenchError {
    /// The network side failed.
    #[error(transparent)]
    Net(#[from] NetError),
    /// Nobody answered.
    #[error("no answer to probes on `{key}` within {timeout_ms} ms: is the slave running and reachable?")]
    NoAnswer {
        /// Probe key.
        key: String,
        /// How long we waited.
        timeout_ms: u64,
    },
}

/// Runs the benchmark.
pub async fn run(cfg: &BenchConfig) -> Result<BenchReport, BenchError> {
    let keys =
        KeySpace::new(&cfg.robot, cfg.arm.as_str()).map_err(|e| NetError::Keys(e.to_string()))?;
    let link = Link::open(&cfg.link).await.map_err(NetError::from)?;
    let robot_arm = format!("{}/{}", keys.robot(), keys.arm());
    let initiator = cfg
        .auth
        .initiator(hello(&keys, &link.zid()), &robot_arm)
        .map_err(NetError::from)?;
    let (welcome, session_keys) = link
        .handshake_as(&keys, &initiator, cfg.answer_timeout)
        .await
        .map_err(NetError::from)?;
    check_welcome(&welcome, cfg.arm)?;
    cfg.auth
        .accepted(&welcome, &robot_arm)
        .map_err(NetError::from)?;
    let (session, tag) = (welcome.session, welcome.session_tag);
    let _token = link
        .declare_holder_alive(&keys, &session, &session_keys)
        .await
        .map_err(NetError::from)?;
    let reply_key = session_keys.slave_to_master.clone();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Received<ProbeReply>>();
    let replies = Arc::new(AtomicU64::new(0));
    let cb_replies = Arc::clone(&replies);
    let _sub = link
        .subscribe_raw_with::<ProbeReply, _>(&keys.probe_reply(), move |r, payload| {
            // Only our session's authentic replies are measured.
            if r.msg.session_tag == tag && reply_key.verify(payload) {
                cb_replies.fetch_add(1, Ordering::Relaxed);
                let _ = tx.send(*r);
            }
        })
        .await
        .map_err(NetError::from)?;
    let probes = link
        .publisher::<Probe>(&keys.probe())
        .await
        .map_err(NetError::from)?;

    // Warm-up: until the first reply, one probe every 50 ms (not measured).
    let mut seq = 0u64;
    let give_up = monotonic_ns() + cfg.answer_timeout.as_nanos() as u64;
    while replies.load(Ordering::Relaxed) == 0 {
        if monotonic_ns() > give_up {
            release(&link, &keys, session, &session_keys).await;
            let _ = link.close().await;
            return Err(BenchError::NoAnswer {
                key: keys.probe(),
                timeout_ms: cfg.answer_timeout.as_millis() as u64,
            });
        }
        seq += 1;
        let _ = probes.put_sealed(
            &Probe {
                session,
                seq,
                sent_ns: monotonic_ns(),
            },
            &session_keys.master_to_slave,
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    while rx.try_recv().is_ok() {}
    let first_measured = seq + 1;

    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let rec_done = Arc::clone(&done);
    let recorder = tokio::spawn(async move {
        let mut stats = LinkStats::new();
        loop {
            match tokio::time::timeout(Duration::from_millis(100), rx.recv()).await {
                Ok(Some(r)) => {
                    if r.msg.seq >= first_measured {
                        stats.record_probe_reply(&r.msg, r.recv_ns);
                    }
                }
                Ok(None) => break,
                Err(_) if rec_done.load(Ordering::Relaxed) => break,
                Err(_) => {}
            }
        }
        stats
    });

    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let start = monotonic_ns();
    let end = start + cfg.duration.as_nanos() as u64;
    let mut sent = 0;
    while monotonic_ns() < end {
        interval.tick().await;
        seq += 1;
        if probes
            .put_sealed(
                &Probe {
                    session,
                    seq,
                    sent_ns: monotonic_ns(),
                },
                &session_keys.master_to_slave,
            )
            .is_ok()
        {
            sent += 1;
        }
    }
    let seconds = (monotonic_ns() - start) as f64 * 1e-9;
    // Late replies.
    tokio::time::sleep(Duration::from_millis(300)).await;
    done.store(true, Ordering::Relaxed);
    let stats = recorder.await.unwrap_or_default();
    drop(_sub);
    release(&link, &keys, session, &session_keys).await;
    let _ = link.close().await;
    Ok(BenchReport {
        key: keys.probe(),
        rate_hz: cfg.rate_hz,
        seconds,
        sent,
        link: stats.summary(),
    })
}

/// Gives the session back (best effort: the slave's command timeout frees it anyway).
async fn release(
    link: &Link,
    keys: &KeySpace,
    session: teleop_protocol::SessionId,
    session_keys: &teleop_protocol::SessionKeys,
) {
    if let Ok(p) = link.publisher::<Release>(&keys.release()).await {
        let _ = p.put_sealed(&Release { session }, &session_keys.master_to_slave);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
