//! Measures what the emulator itself adds: UDP ping-pong to a local echo server, directly and
//! through a zero-impairment proxy, interleaved in one run so machine noise hits both alike.

use super::{NetemError, ProxyConfig, UdpProxy};
use crate::link_model::Impairment;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Round trips, µs, sorted.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SelfTestReport {
    /// Pings per path.
    pub samples: usize,
    /// Direct path p50, µs.
    pub direct_p50_us: f64,
    /// Direct path p99, µs.
    pub direct_p99_us: f64,
    /// Through the proxy, p50, µs.
    pub proxied_p50_us: f64,
    /// Through the proxy, p99, µs.
    pub proxied_p99_us: f64,
    /// What the proxy adds per round trip (two passes through it) at p50, µs.
    pub added_rtt_p50_us: f64,
    /// What the proxy adds per round trip at p99, µs.
    pub added_rtt_p99_us: f64,
    /// What the proxy adds to one direction at p99 (half the round-trip figure), µs.
    pub added_one_way_p99_us: f64,
}

fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ping(sock: &UdpSocket, to: SocketAddr, buf: &mut [u8]) -> Option<f64> {
    let t0 = Instant::now();
    sock.send_to(&buf[..64], to).ok()?;
    sock.recv(buf).ok()?;
    Some(t0.elapsed().as_secs_f64() * 1e6)
}

/// Runs `samples` pings on each path.
pub fn run(samples: usize) -> Result<SelfTestReport, NetemError> {
    let io = |what: &str| {
        let what = what.to_owned();
        move |source| NetemError::Io { what, source }
    };
    let echo = UdpSocket::bind("127.0.0.1:0").map_err(io("bind echo"))?;
    echo.set_read_timeout(Some(Duration::from_millis(20)))
        .map_err(io("timeout"))?;
    let echo_addr = echo.local_addr().map_err(io("addr"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let echo_thread = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while !stop2.load(Ordering::Acquire) {
            if let Ok((n, from)) = echo.recv_from(&mut buf) {
                let _ = echo.send_to(&buf[..n], from);
            }
        }
    });
    let proxy = UdpProxy::start(ProxyConfig {
        listen: "127.0.0.1:0".parse().expect("literal"),
        upstream: echo_addr,
        forward: Impairment::perfect(),
        backward: Impairment::perfect(),
        seed: 1,
        max_duration: Duration::from_secs(120),
        tcp_retransmit_s: 0.2,
    })?;
    let client = UdpSocket::bind("127.0.0.1:0").map_err(io("bind client"))?;
    client
        .set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(io("timeout"))?;
    let mut buf = [0u8; 2048];
    let (mut direct, mut proxied) = (Vec::new(), Vec::new());
    // Warm-up: let the proxy open its upstream socket and the caches settle.
    for _ in 0..50 {
        let _ = ping(&client, proxy.local_addr(), &mut buf);
        let _ = ping(&client, echo_addr, &mut buf);
    }
    for _ in 0..samples {
        if let Some(us) = ping(&client, echo_addr, &mut buf) {
            direct.push(us);
        }
        if let Some(us) = ping(&client, proxy.local_addr(), &mut buf) {
            proxied.push(us);
        }
    }
    stop.store(true, Ordering::Release);
    let _ = echo_thread.join();
    drop(proxy);
    direct.sort_by(f64::total_cmp);
    proxied.sort_by(f64::total_cmp);
    let (d50, d99) = (quantile(&direct, 0.5), quantile(&direct, 0.99));
    let (p50, p99) = (quantile(&proxied, 0.5), quantile(&proxied, 0.99));
    Ok(SelfTestReport {
        samples,
        direct_p50_us: d50,
        direct_p99_us: d99,
        proxied_p50_us: p50,
        proxied_p99_us: p99,
        added_rtt_p50_us: p50 - d50,
        added_rtt_p99_us: p99 - d99,
        added_one_way_p99_us: (p99 - d99) / 2.0,
    })
}
