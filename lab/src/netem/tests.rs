use super::*;
use crate::link_model::{Blackout, LossModel};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};

fn udp_echo() -> (
    SocketAddr,
    Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let addr = sock.local_addr().unwrap();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s2 = stop.clone();
    let h = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while !s2.load(Ordering::Acquire) {
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                let _ = sock.send_to(&buf[..n], from);
            }
        }
    });
    (addr, stop, h)
}

fn config(upstream: SocketAddr, forward: Impairment, backward: Impairment) -> ProxyConfig {
    ProxyConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        upstream,
        forward,
        backward,
        seed: 5,
        max_duration: Duration::from_secs(30),
        tcp_retransmit_s: 0.2,
    }
}

#[test]
fn udp_delay_is_applied_in_both_directions() {
    let (echo, stop, h) = udp_echo();
    let proxy = UdpProxy::start(config(
        echo,
        Impairment::delay(0.010, 0.0),
        Impairment::delay(0.015, 0.0),
    ))
    .unwrap();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_secs(1)))
        .unwrap();
    let mut buf = [0u8; 64];
    let mut rtts = Vec::new();
    for i in 0..20u8 {
        let t0 = Instant::now();
        client.send_to(&[i; 32], proxy.local_addr()).unwrap();
        let n = client.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], &[i; 32]);
        rtts.push(t0.elapsed().as_secs_f64());
    }
    for rtt in &rtts {
        assert!(*rtt >= 0.025, "rtt {rtt} below the emulated 25 ms");
    }
    // The median, not each sample: one echo in twenty came back 27 ms late once while the
    // whole suite ran on two loaded cores (a scheduling outlier, not the proxy's delay). The
    // median sits about 0.5 ms above the emulated 25 ms; 10 ms above it means the proxy
    // added delay of its own.
    rtts.sort_by(f64::total_cmp);
    let median_s = rtts[rtts.len() / 2];
    assert!(
        median_s < 0.035,
        "median rtt {median_s} s far above the emulated 25 ms"
    );
    assert_eq!(proxy.counters().forward.snapshot().delivered, 20);
    stop.store(true, Ordering::Release);
    h.join().unwrap();
}

#[test]
fn udp_loss_drops_about_the_configured_fraction() {
    let (echo, stop, h) = udp_echo();
    let lossy = Impairment {
        loss: LossModel::Random { probability: 0.3 },
        ..Impairment::default()
    };
    let proxy = UdpProxy::start(config(echo, lossy, Impairment::perfect())).unwrap();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_millis(30)))
        .unwrap();
    let mut buf = [0u8; 64];
    let mut answered = 0;
    for i in 0..400u32 {
        client
            .send_to(&i.to_le_bytes(), proxy.local_addr())
            .unwrap();
        if client.recv(&mut buf).is_ok() {
            answered += 1;
        }
    }
    let lost = proxy.counters().forward.snapshot().lost;
    assert!((80..=160).contains(&lost), "lost {lost} of 400 at p = 0.3");
    assert_eq!(answered, 400 - lost as usize);
    stop.store(true, Ordering::Release);
    h.join().unwrap();
}

#[test]
fn udp_blackout_delivers_nothing_inside_the_window() {
    let (echo, stop, h) = udp_echo();
    let dark = Impairment {
        blackouts: vec![Blackout {
            start_s: 0.0,
            duration_s: 0.3,
        }],
        ..Impairment::default()
    };
    let proxy = UdpProxy::start(config(echo, dark, Impairment::perfect())).unwrap();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut buf = [0u8; 8];
    client.send_to(b"x", proxy.local_addr()).unwrap();
    assert!(client.recv(&mut buf).is_err(), "nothing through a blackout");
    std::thread::sleep(Duration::from_millis(350));
    client.send_to(b"y", proxy.local_addr()).unwrap();
    assert_eq!(
        client.recv(&mut buf).unwrap(),
        1,
        "traffic resumes after it"
    );
    stop.store(true, Ordering::Release);
    h.join().unwrap();
}

#[test]
fn non_loopback_addresses_are_refused() {
    let cfg = ProxyConfig {
        upstream: "192.0.2.1:7447".parse().unwrap(),
        ..config(
            "127.0.0.1:1".parse().unwrap(),
            Impairment::perfect(),
            Impairment::perfect(),
        )
    };
    let err = UdpProxy::start(cfg).unwrap_err().to_string();
    assert!(err.contains("not a loopback"), "{err}");
}

#[test]
fn tcp_stream_arrives_whole_in_order_and_late_under_loss() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let upstream = listener.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        while got.len() < 100 * 100 {
            let n = s.read(&mut buf).unwrap();
            if n == 0 {
                break;
            }
            got.extend_from_slice(&buf[..n]);
        }
        got
    });
    let lossy = Impairment {
        loss: LossModel::Random { probability: 0.2 },
        ..Impairment::delay(0.005, 0.0)
    };
    let proxy = TcpProxy::start(ProxyConfig {
        tcp_retransmit_s: 0.05,
        ..config(upstream, lossy, Impairment::perfect())
    })
    .unwrap();
    let mut client = TcpStream::connect(proxy.local_addr()).unwrap();
    client.set_nodelay(true).unwrap();
    let mut sent = Vec::new();
    for i in 0..100u32 {
        let chunk = vec![(i % 251) as u8; 100];
        client.write_all(&chunk).unwrap();
        sent.extend_from_slice(&chunk);
        std::thread::sleep(Duration::from_millis(2));
    }
    let got = server.join().unwrap();
    assert_eq!(got, sent, "a stream loses nothing and keeps its order");
    assert!(
        proxy.counters().forward.snapshot().lost > 0,
        "some segments were retransmitted"
    );
}

/// What the debug build's proxy adds to a round trip at p50 on this machine, µs: measured
/// 23–36 µs alone and 50 µs with the whole test suite running beside it.
const DEBUG_ADDED_RTT_P50_US: f64 = 50.0;

#[test]
fn the_proxy_adds_little_latency() {
    let report = selftest::run(300).unwrap();
    eprintln!(
        "the proxy adds {:.0} µs per round trip at p50, {:.0} µs one way at p99",
        report.added_rtt_p50_us, report.added_one_way_p99_us
    );
    // The median, at twice what the suite's load lets it reach: a proxy that queued or
    // polled would add its queue or its poll interval to every packet. The p99 of 300 samples
    // on a shared two-core machine measures the machine's other load (14–205 µs alone, 3.8 ms
    // beside a compile), so it is printed, not bounded; the figure in docs/results.md is the release
    // build's one-way p99 on a quiet machine (`cargo lab netem selftest`).
    assert!(
        report.added_rtt_p50_us < 2.0 * DEBUG_ADDED_RTT_P50_US,
        "proxy adds {} µs per round trip at p50",
        report.added_rtt_p50_us
    );
}
