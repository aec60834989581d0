//! A user-space link emulator: a UDP datagram proxy and a TCP stream proxy that put an
//! [`Impairment`](crate::link_model::Impairment) between a zenoh endpoint and its peer.
//!
//! This kernel has no `netem` qdisc, so delay, jitter, loss and blackouts are applied here, on
//! loopback, by the same [`Impairer`](crate::link_model::Impairer) that the deterministic
//! harness uses on its virtual clock — a harness run and a real run with the same settings are
//! comparable.
//!
//! Each direction has its own impairment and a [`Scheduler`] thread that releases packets at
//! their arrival time (coarse sleep, then a short spin, so the proxy itself adds only tens of
//! microseconds). TCP cannot lose bytes: a "lost" segment is delivered after a retransmission
//! timeout instead, and everything behind it waits — the head-of-line blocking a real TCP link
//! shows under loss.
//!
//! Every proxy is bounded in time (it stops at its deadline or when dropped) and binds only to
//! loopback addresses.

mod scheduler;
mod tcp;
mod udp;

pub use scheduler::Scheduler;
pub use tcp::TcpProxy;
pub use udp::UdpProxy;

use crate::link_model::Impairment;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What to emulate between `listen` and `upstream`.
#[derive(Debug, Clone)]
pub struct ProxyConfig {
    /// Where the proxy listens (the address the connecting side is given). Must be loopback.
    pub listen: SocketAddr,
    /// Where it forwards to (the real listener). Must be loopback.
    pub upstream: SocketAddr,
    /// Impairment of packets from the connecting side to upstream.
    pub forward: Impairment,
    /// Impairment of packets from upstream back to the connecting side.
    pub backward: Impairment,
    /// Seed of both directions' random decisions (the backward one uses `seed + 1`).
    pub seed: u64,
    /// The proxy stops by itself after this long.
    pub max_duration: Duration,
    /// For TCP: the extra delay of a segment the model "loses" (a retransmission timeout).
    pub tcp_retransmit_s: f64,
}

/// Errors setting up a proxy.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NetemError {
    /// An address is not on loopback; this tool never sends traffic elsewhere.
    #[error("{which} address {addr} is not a loopback address; the emulator only runs on 127.0.0.0/8 or ::1")]
    NotLoopback {
        /// `listen` or `upstream`.
        which: &'static str,
        /// The address.
        addr: SocketAddr,
    },
    /// The impairment is invalid.
    #[error("{direction} impairment: {source}")]
    Impairment {
        /// `forward` or `backward`.
        direction: &'static str,
        /// What is wrong.
        #[source]
        source: crate::link_model::ImpairmentError,
    },
    /// A socket operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

impl ProxyConfig {
    /// Checks addresses and impairments.
    pub fn validate(&self) -> Result<(), NetemError> {
        for (which, addr) in [("listen", self.listen), ("upstream", self.upstream)] {
            if !addr.ip().is_loopback() {
                return Err(NetemError::NotLoopback { which, addr });
            }
        }
        self.forward
            .validate()
            .map_err(|source| NetemError::Impairment {
                direction: "forward",
                source,
            })?;
        self.backward
            .validate()
            .map_err(|source| NetemError::Impairment {
                direction: "backward",
                source,
            })?;
        Ok(())
    }
}

/// Counters of one direction of a proxy.
#[derive(Debug, Default)]
pub struct DirectionCounters {
    /// Packets (or TCP segments) received from the sender.
    pub received: AtomicU64,
    /// Packets the model dropped (UDP) or delayed as retransmitted (TCP).
    pub lost: AtomicU64,
    /// Packets delivered (duplicates included).
    pub delivered: AtomicU64,
    /// Bytes delivered.
    pub bytes: AtomicU64,
}

/// A snapshot of [`DirectionCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DirectionStats {
    /// Packets received from the sender.
    pub received: u64,
    /// Packets lost (UDP) or retransmitted (TCP).
    pub lost: u64,
    /// Packets delivered.
    pub delivered: u64,
    /// Bytes delivered.
    pub bytes: u64,
}

impl DirectionCounters {
    /// A snapshot.
    pub fn snapshot(&self) -> DirectionStats {
        DirectionStats {
            received: self.received.load(Ordering::Relaxed),
            lost: self.lost.load(Ordering::Relaxed),
            delivered: self.delivered.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
        }
    }
}

/// Both directions' counters.
#[derive(Debug, Default, Clone)]
pub struct ProxyCounters {
    /// Connecting side → upstream.
    pub forward: Arc<DirectionCounters>,
    /// Upstream → connecting side.
    pub backward: Arc<DirectionCounters>,
}

/// Maps an OS error of `what` into [`NetemError::Io`].
pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> NetemError {
    let what = what.into();
    move |source| NetemError::Io { what, source }
}

/// Nanoseconds since `origin`, the proxy's clock for the impairment model.
pub(crate) fn ns_since(origin: Instant) -> u64 {
    origin.elapsed().as_nanos() as u64
}

pub mod selftest;

#[cfg(test)]
mod tests;
