//! A path of a second's round trip, with real processes through the user-space emulator:
//! the master's hello is repeated before the answer to the first can arrive, and the slave
//! has already granted that first one. The repeat must get the same session (the slave
//! answers it with the Welcome it already sent), so the master handshakes once and engages;
//! a slave that decided each repeat afresh answered it `Busy` (its holder being this very
//! master) and then took the session over from it, again and again, so the master never
//! commanded.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use teleop_lab::link_model::Impairment;
use teleop_lab::netem::{ProxyConfig, UdpProxy};
use teleop_lab::programs::{free_tcp_port, free_udp_port, program, ChildGuard};

#[test]
fn over_a_second_of_round_trip_the_master_handshakes_once_and_engages() {
    let udp_port = free_udp_port().unwrap();
    let tcp_port = free_tcp_port().unwrap();
    let slave_log = tempfile::NamedTempFile::new().unwrap();
    let slave = ChildGuard::spawn(
        "teleop-slave",
        Command::new(program("teleop-slave").unwrap())
            .args(["run", "--listen", &format!("udp/127.0.0.1:{udp_port}")])
            .args(["--listen", &format!("tcp/127.0.0.1:{tcp_port}")])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(slave_log.reopen().unwrap()),
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", tcp_port)).is_err() {
        assert!(Instant::now() < deadline, "the slave never listened");
        std::thread::sleep(Duration::from_millis(20));
    }
    // 500 ms each way: the master's first hello attempt waits 500 ms, so its answer is
    // always late and the hello is repeated while the slave holds the first grant.
    let wan = Impairment::delay(0.500, 0.010);
    let proxy = UdpProxy::start(ProxyConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        upstream: format!("127.0.0.1:{udp_port}").parse().unwrap(),
        forward: wan.clone(),
        backward: wan,
        seed: 11,
        max_duration: Duration::from_secs(60),
        tcp_retransmit_s: 0.2,
    })
    .unwrap();
    let summary = tempfile::NamedTempFile::new().unwrap();
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Command::new(program("teleop-master").unwrap())
            .args(["run", "--device", "sim", "--script", "circle", "--quiet"])
            .args(["--connect", &format!("udp/{}", proxy.local_addr())])
            .args(["--seconds", "12"])
            .arg("--summary-json")
            .arg(summary.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let status = master
        .wait_timeout(Duration::from_secs(50))
        .unwrap()
        .expect("the master did not finish its 12 s run in time");
    drop(slave);
    assert!(status.success(), "the master failed: {status}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(summary.path()).unwrap()).unwrap();
    let log = std::fs::read_to_string(slave_log.path()).unwrap();
    let grants = log.matches("handshake accepted: a new session").count();
    let takeovers = log.matches("a new master takes over").count();
    assert_eq!(
        (v["handshakes"].as_u64(), grants, takeovers),
        (Some(1), 1, 0),
        "one handshake at the master, one grant and no takeover at the slave; slave log:\n{log}"
    );
    // The circle script engages about 1 s in and runs to the end; the commands cross in
    // 0.5 s: measured 10.5 s engaged of the 12 s. Half of that is the bound: a session lost
    // and handshaken again on the way costs more than 5 s at this round trip.
    let period_s = v["loop_timing"]["nominal_period_us"].as_f64().unwrap() * 1e-6;
    let engaged_s = v["totals"]["engaged_ticks"].as_f64().unwrap() * period_s;
    eprintln!("engaged {engaged_s:.2} s of 12 s over a 1 s round trip");
    assert!(
        engaged_s > 5.2,
        "the master was engaged {engaged_s:.1} s of 12 s"
    );
}
