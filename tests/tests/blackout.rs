//! Safety over a bad link, with real processes through the user-space emulator: the master
//! reaches the slave over zenoh/UDP through a proxy that adds WAN delay and then blacks the
//! link out for 2 s. The slave must leave Engaged within `cmd_timeout` (plus a tick and the
//! link's delay) of the blackout's start, hold still through it, and not jump back to the
//! master's target when the link returns. By default the same press then goes on from where
//! the arm is held (`resume_after_link_loss`); with that off, engaging again takes a new
//! operator action.

use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use teleop_lab::link_model::{Blackout, Impairment};
use teleop_lab::netem::{ProxyConfig, UdpProxy};
use teleop_lab::programs::{free_tcp_port, free_udp_port, program, ChildGuard};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::{decode, SlaveMode, State};

fn quiet(cmd: &mut Command) -> &mut Command {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
}

#[test]
fn a_blackout_brings_the_slave_to_hold_and_the_same_press_goes_on_after_without_a_jump() {
    blackout(true);
}

#[test]
fn without_the_resume_a_blackout_holds_until_a_new_operator_action() {
    blackout(false);
}

fn blackout(resume: bool) {
    let config = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(
        config.path(),
        format!("[control]\nresume_after_link_loss = {resume}\n"),
    )
    .unwrap();
    let udp_port = free_udp_port().unwrap();
    let tcp_port = free_tcp_port().unwrap();
    let slave_udp = format!("udp/127.0.0.1:{udp_port}");
    let slave_tcp = format!("tcp/127.0.0.1:{tcp_port}");
    let mut slave = ChildGuard::spawn(
        "teleop-slave",
        quiet(
            Command::new(program("teleop-slave").unwrap())
                .args([
                    "run", "--arm", "sim", "--listen", &slave_udp, "--listen", &slave_tcp,
                ])
                .arg("--config")
                .arg(config.path()),
        ),
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", tcp_port)).is_err() {
        assert!(Instant::now() < deadline, "the slave never listened");
        std::thread::sleep(Duration::from_millis(20));
    }

    // The blackout starts 6 s after the proxy does, which is after the simulated operator
    // has engaged; 10 ms each way otherwise.
    let blackout_start_s = 6.0;
    let wan = Impairment {
        blackouts: vec![Blackout {
            start_s: blackout_start_s,
            duration_s: 2.0,
        }],
        ..Impairment::delay(0.010, 0.001)
    };
    let proxy = UdpProxy::start(ProxyConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        upstream: format!("127.0.0.1:{udp_port}").parse().unwrap(),
        forward: wan.clone(),
        backward: wan,
        seed: 7,
        max_duration: Duration::from_secs(40),
        tcp_retransmit_s: 0.2,
    })
    .unwrap();
    let proxy_started = Instant::now();
    let via_proxy = format!("udp/{}", proxy.local_addr());

    // A watcher on the slave's TCP listener, outside the emulated link.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let seen: Arc<Mutex<Vec<(Instant, State)>>> = Arc::default();
    let seen2 = seen.clone();
    let (session, _sub) = runtime.block_on(async {
        let config = zenoh::Config::from_json5(&format!(
            r#"{{ mode: "peer", connect: {{ endpoints: ["{slave_tcp}"] }},
                 scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
        ))
        .unwrap();
        let session = zenoh::open(config).await.unwrap();
        let keys = KeySpace::new("baxter", "left").unwrap();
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

    let _master = ChildGuard::spawn(
        "teleop-master",
        quiet(
            Command::new(program("teleop-master").unwrap())
                .args(["run", "--device", "sim", "--script", "circle", "--quiet"])
                .args(["--connect", &via_proxy, "--seconds", "14"]),
        ),
    )
    .unwrap();

    let blackout_at = proxy_started + Duration::from_secs_f64(blackout_start_s);
    let end_at = blackout_at + Duration::from_secs(5);
    while Instant::now() < end_at {
        std::thread::sleep(Duration::from_millis(50));
    }
    let states = seen.lock().unwrap().clone();
    let engaged_before = states
        .iter()
        .filter(|(t, s)| *t < blackout_at && s.mode == SlaveMode::Engaged)
        .count();
    assert!(
        engaged_before > 100,
        "the slave was not engaged before the blackout ({engaged_before} engaged states)"
    );
    let left = states
        .iter()
        .find(|(t, s)| *t >= blackout_at && s.mode != SlaveMode::Engaged)
        .map(|(t, _)| *t)
        .expect("the slave never left Engaged during the blackout");
    let gap = left - blackout_at;
    eprintln!("slave left Engaged {gap:?} into the blackout");
    // cmd_timeout 100 ms after the last command (sent up to 10 ms + jitter before the
    // blackout took it), one 2 ms tick, and scheduling slack.
    assert!(
        gap <= Duration::from_millis(100 + 11 + 2 + 40),
        "slave held only {gap:?} after the link went dark"
    );
    // It holds through the blackout: no Engaged state until the link returns.
    let return_at = blackout_at + Duration::from_secs(2);
    let after: Vec<&(Instant, State)> = states.iter().filter(|(t, _)| *t >= left).collect();
    assert!(after.len() > 500, "too few states after the blackout");
    for (t, s) in &after {
        if *t < return_at {
            assert_ne!(s.mode, SlaveMode::Engaged, "engaged during the blackout");
        }
    }
    // No step between consecutive states above the slave's step limit (0.02 rad a tick),
    // from the hold on, across the moment the link returns.
    let max_step_rad = 0.02f32;
    for w in after.windows(2) {
        let step = w[1]
            .1
            .q_rad
            .iter()
            .zip(w[0].1.q_rad.iter())
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            step <= max_step_rad,
            "a step of {step} rad between two states"
        );
    }
    // At rest well before the link returns (the hold decelerates within milliseconds).
    let rest_from = blackout_at + Duration::from_millis(1500);
    let across: Vec<&(Instant, State)> = states.iter().filter(|(t, _)| *t >= rest_from).collect();
    assert!(
        across
            .iter()
            .any(|(t, _)| *t > return_at + Duration::from_secs(2)),
        "no states long after the link returned"
    );
    let rest = across[0].1;
    let moved_from_rest = |s: &State| {
        s.q_rad
            .iter()
            .zip(rest.q_rad.iter())
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
    };
    if resume {
        // The same press goes on once the commands are back (the circle's stylus went on
        // during the dropout, so the offsets are re-captured where the arm is held): engaged
        // again within half a second of the return (measured ~0.1 s: the link's delay and
        // the first fresh command), starting from rest — no jump toward the master's target.
        let (t_back, first) = across
            .iter()
            .find(|(_, s)| s.mode == SlaveMode::Engaged)
            .map(|(t, s)| (*t, s))
            .expect("the same press never went on after the blackout");
        assert!(t_back >= return_at, "engaged before the link returned");
        assert!(
            t_back <= return_at + Duration::from_millis(500),
            "engaged again only {:?} after the return",
            t_back - return_at
        );
        let moved = moved_from_rest(first);
        assert!(
            moved < 1e-3,
            "the first engaged state is {moved} rad from rest"
        );
    } else {
        // Through the return at 2 s and the 3 s after it, with no fresh press, nothing moves.
        for (t, s) in &across {
            let moved = moved_from_rest(s);
            assert!(
                moved < 1e-3,
                "the arm moved {moved} rad, {:?} after the link returned",
                t.saturating_duration_since(return_at)
            );
            assert_ne!(s.mode, SlaveMode::Engaged);
        }
    }
    // The link did come back: the master's commands are echoed again after the return.
    let echo_at_rest = rest.echo_seq;
    assert!(
        across.last().unwrap().1.echo_seq > echo_at_rest,
        "the master's commands never came back after the blackout"
    );
    let _ = runtime.block_on(async { session.close().await });
    let _ = slave.stop(Duration::from_secs(5));
}
