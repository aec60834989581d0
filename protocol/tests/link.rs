//! Two zenoh sessions in one process (peer mode, loopback TCP on a free port, explicit
//! endpoints, scouting off): commands and states with statistics, the handshake, a
//! wrong-version peer, a garbage-sending peer, liveliness. Every test is bounded in time.

use std::sync::{Arc, Mutex};
use std::time::Duration;
use teleop_protocol::link::{
    GrantAll, GrantEach, HandshakeError, HandshakeEvent, Link, LinkConfig, PeerPresence, Received,
    SessionMode,
};
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::stats::LinkStats;
use teleop_protocol::time::monotonic_ns;
use teleop_protocol::*;

const TEST_BOUND: Duration = Duration::from_secs(30);

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.local_addr().unwrap().port()
}

/// A slave-side session listening on a free loopback port and a master-side one connected
/// to it, waiting until they see each other.
async fn pair() -> (Link, Link) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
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
        connect: vec![endpoint],
        multicast_scouting: Some(false),
        ..LinkConfig::default()
    })
    .await
    .unwrap();
    for _ in 0..500 {
        if master.connected_peers().await > 0 && slave.connected_peers().await > 0 {
            return (slave, master);
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("sessions did not connect");
}

fn keys() -> keys::KeySpace {
    keys::KeySpace::new("baxter", "left").unwrap()
}

/// Waits until `cond` holds, polling every millisecond, at most `within`.
async fn eventually(within: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = tokio::time::Instant::now() + within;
    while tokio::time::Instant::now() < deadline {
        if cond() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    cond()
}

fn command(seq: u64) -> Command {
    Command {
        seq,
        sent_ns: monotonic_ns(),
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        engage_epoch: 1,
        ..Command::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_and_states_flow_with_statistics() {
    tokio::time::timeout(TEST_BOUND, async {
        let (slave, master) = pair().await;
        let k = keys();

        // Slave: echo the newest command in a state every millisecond.
        let commands = slave.subscribe::<Command>(&k.cmd()).await.unwrap();
        let states_out = Arc::new(slave.publisher::<State>(&k.state()).await.unwrap());
        let states_ready = Arc::clone(&states_out);
        let go = Arc::new(tokio::sync::Notify::new());
        let slave_go = Arc::clone(&go);
        let slave_task = tokio::spawn(async move {
            slave_go.notified().await;
            let mut seen = 0;
            let mut seq = 0;
            let mut last: Option<Received<Command>> = None;
            let mut tick = tokio::time::interval(Duration::from_millis(1));
            for _ in 0..2_000 {
                tick.tick().await;
                if let Some((v, c)) = commands.mailbox().load_newer(seen) {
                    seen = v;
                    last = Some(c);
                }
                let Some(c) = last else { continue };
                seq += 1;
                let mut s = State {
                    seq,
                    echo_seq: c.msg.seq,
                    echo_sent_ns: c.msg.sent_ns,
                    slave_recv_ns: c.recv_ns,
                    mode: SlaveMode::Engaged,
                    ..State::default()
                };
                s.set_position_error_m([0.001, 0.0, 0.0]);
                s.slave_sent_ns = monotonic_ns();
                states_out.put(&s).unwrap();
                if c.msg.seq == 300 {
                    break;
                }
            }
            (commands.counts(), seq)
        });

        // Master: record every state into the statistics from the subscriber's callback.
        let stats = Arc::new(Mutex::new(LinkStats::new()));
        let tap = Arc::clone(&stats);
        let newest = Arc::new(Mailbox::new());
        let store = Arc::clone(&newest);
        let states = master
            .subscribe_with::<State, _>(&k.state(), move |r| {
                tap.lock().unwrap().record_state(&r.msg, r.recv_ns);
                store.store(*r);
            })
            .await
            .unwrap();
        let commands_out = master.publisher::<Command>(&k.cmd()).await.unwrap();
        assert!(
            commands_out
                .wait_for_subscribers(Duration::from_secs(5))
                .await
        );
        assert!(
            states_ready
                .wait_for_subscribers(Duration::from_secs(5))
                .await
        );
        go.notify_one();
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        for seq in 1..=300 {
            tick.tick().await;
            commands_out.put(&command(seq)).unwrap();
            if let Some(latest) = newest.load() {
                let age = monotonic_ns() - latest.recv_ns;
                stats.lock().unwrap().record_state_age(age);
            }
        }
        let (slave_counts, states_sent) = slave_task.await.unwrap();
        drop(states_ready);
        // Control traffic is sent with `Drop` congestion control: on a loaded machine a few
        // messages may be dropped, and the statistics must account for every one of them.
        eventually(Duration::from_secs(2), || {
            states.counts().decoded == states_sent
        })
        .await;
        assert_eq!(commands_out.sent(), 300);
        assert_eq!(slave_counts.decode_errors, 0);
        // Loss bounds are loose: the machine may be busy; the accounting must be exact.
        assert!(slave_counts.decoded >= 200, "{slave_counts:?}");

        let summary = stats.lock().unwrap().summary();
        println!("{}", stats.lock().unwrap().to_json());
        let decoded = states.counts().decoded;
        assert!(
            decoded * 100 >= states_sent * 80,
            "{decoded} of {states_sent}"
        );
        assert_eq!(summary.answers, decoded);
        let expected = stats.lock().unwrap().sequence().expected();
        assert_eq!(summary.lost, expected - decoded);
        assert!(expected <= states_sent);
        // The slave answers its newest command each millisecond, so some commands are
        // never echoed; each echoed one gives one RTT sample.
        assert!(summary.rtt.count >= 50, "{summary:?}");
        assert!(summary.rtt.count <= slave_counts.decoded);
        assert!(summary.network_rtt.count >= summary.rtt.count);
        assert!(summary.network_rtt.p50_ns <= summary.rtt.p50_ns);
        assert!(summary.rtt.p50_ns > 0 && summary.rtt.p50_ns < 50_000_000);
        // One process, one clock: the estimated offset is within the network RTT.
        let offset = summary.clock_offset_ns.unwrap();
        assert!(
            offset.abs() < summary.network_rtt.max_ns.max(1_000_000),
            "{offset}"
        );
        assert!(summary.state_age.count > 0);
        let latest = newest.load().unwrap();
        assert_eq!(latest.msg.mode, SlaveMode::Engaged);
        assert!((latest.msg.tracking_error_m - 0.001).abs() < 1e-6);
        master.close().await.unwrap();
        slave.close().await.unwrap();
    })
    .await
    .expect("test took too long");
}

fn welcome() -> Welcome {
    Welcome {
        role: Role::Slave,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "test".into(),
        verdict: Verdict::Accepted,
        joints: vec![JointInfo {
            name: "left_s0".into(),
            lower_rad: -1.70168,
            upper_rad: 1.70168,
            max_velocity_rad_s: 1.5,
        }],
        session: SessionId::NONE,
        session_tag: SessionTag::NONE,
        holder_software: String::new(),
        holder_zid: String::new(),
        holder_key: PublicKey::NONE,
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    }
}

fn hello() -> Hello {
    Hello {
        role: Role::Master,
        robot: "baxter".into(),
        arm: "left".into(),
        software_version: "test".into(),
        software_name: "test-master".into(),
        zid: "a1".into(),
        ephemeral_key: PublicKey::NONE,
        identity_key: PublicKey::NONE,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handshake_and_liveliness() {
    tokio::time::timeout(TEST_BOUND, async {
        let (slave, master) = pair().await;
        let k = keys();
        let robot = teleop_protocol::auth::Identity::generate();
        let gate = Arc::new(GrantEach::default());
        let server = slave
            .serve_handshake_as(&k, welcome(), Some(robot.clone()), Arc::clone(&gate))
            .await
            .unwrap();
        let slave_watch = master.watch_peer(&k, Role::Slave).await.unwrap();
        let master_watch = slave.watch_masters(&k).await.unwrap();
        let master_alive = |name: String, want: bool| {
            let w = &master_watch;
            async move {
                for _ in 0..500 {
                    if w.is_alive(&name) == want {
                        return true;
                    }
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                false
            }
        };
        assert_eq!(slave_watch.presence(), PeerPresence::NeverSeen);

        let token = slave.declare_slave_alive(&k).await.unwrap();
        assert!(
            slave_watch
                .wait_for(PeerPresence::Alive, Duration::from_secs(5))
                .await
        );

        // The authenticated handshake: the pinned robot key answers, both ends hold the
        // same session keys.
        let initiator =
            teleop_protocol::auth::Initiator::new(hello(), None, Some(robot.public())).unwrap();
        let (w, session_keys) = master
            .handshake_as(&k, &initiator, Duration::from_secs(5))
            .await
            .unwrap();
        assert_eq!(w.joints[0].name, "left_s0");
        assert_eq!(w.identity_key, robot.public());
        let granted = gate.last().expect("the gate granted a session");
        assert_eq!((granted.session, &granted.keys), (w.session, &session_keys));
        // The master's token names its session (derived from the keys), not its zenoh id.
        let master_token = master
            .declare_holder_alive(&k, &w.session, &session_keys)
            .await
            .unwrap();
        let token_name = session_keys.presence_name(&w.session);
        assert_eq!(
            master_token.key(),
            format!("{}/alive/master/{token_name}", k.prefix())
        );
        assert_ne!(token_name, master.zid());
        assert!(
            master_alive(token_name.clone(), true).await,
            "the master's own token is seen"
        );
        assert_eq!(server.accepted(), 1);
        assert_eq!(
            server.last_event(),
            Some(HandshakeEvent::Accepted(initiator.hello().clone()))
        );
        // Another robot key pinned: the answer is refused by name.
        let impostor_pin = teleop_protocol::auth::Identity::generate().public();
        let other =
            teleop_protocol::auth::Initiator::new(hello(), None, Some(impostor_pin)).unwrap();
        let err = master
            .handshake_as(&k, &other, Duration::from_secs(5))
            .await
            .unwrap_err();
        assert!(
            err.to_string().contains("is not the pinned robot key"),
            "{err}"
        );

        // A hello for another arm is rejected and says so.
        let err = master
            .handshake(
                &k,
                &Hello {
                    arm: "right".into(),
                    ..hello()
                },
                Duration::from_secs(5),
            )
            .await
            .unwrap_err();
        assert!(
            matches!(
                err,
                HandshakeError::Rejected {
                    verdict: Verdict::WrongArm,
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(server.rejected(), 1);

        // The slave withdraws its token: the master sees the loss.
        drop(token);
        assert!(
            slave_watch
                .wait_for(PeerPresence::Lost, Duration::from_secs(5))
                .await
        );
        assert_eq!(slave_watch.losses(), 1);
        assert_eq!(slave_watch.appearances(), 1);

        // The master's session closes: the slave sees the loss at once.
        master.close().await.unwrap();
        assert!(master_alive(token_name.clone(), false).await);
        assert!(master_watch.was_seen(&token_name));
        drop(master_token);
        slave.close().await.unwrap();
    })
    .await
    .expect("test took too long");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_slave_means_no_answer() {
    tokio::time::timeout(TEST_BOUND, async {
        let (_slave, master) = pair().await;
        let err = master
            .handshake(&keys(), &hello(), Duration::from_millis(300))
            .await
            .unwrap_err();
        assert!(matches!(err, HandshakeError::NoAnswer { .. }), "{err:?}");
    })
    .await
    .expect("test took too long");
}

/// A protocol version one above ours.
const NEXT_VERSION: u8 = PROTOCOL_VERSION as u8 + 1;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_version_peers_are_rejected_by_name() {
    tokio::time::timeout(TEST_BOUND, async {
        let (slave, master) = pair().await;
        let k = keys();

        // A master of the next version talks to our slave: the slave rejects and records both versions.
        let server = slave
            .serve_handshake(&k, welcome(), GrantAll)
            .await
            .unwrap();
        let mut next_hello = encode_to_vec(&hello()).unwrap();
        next_hello[0] = NEXT_VERSION;
        let err = master
            .handshake_raw(&k, next_hello, Duration::from_secs(5))
            .await
            .unwrap_err();
        assert!(
            matches!(
                err,
                HandshakeError::Rejected {
                    verdict: Verdict::VersionMismatch,
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(server.rejected(), 1);
        assert_eq!(server.accepted(), 0);
        match server.last_event() {
            Some(HandshakeEvent::Rejected {
                error:
                    Some(DecodeError::VersionMismatch {
                        ours: PROTOCOL_VERSION,
                        theirs,
                    }),
                ..
            }) if theirs == u16::from(NEXT_VERSION) => {}
            other => panic!("{other:?}"),
        }
        drop(server);

        // A slave of the next version answers our master: the error names both versions.
        let other_keys = keys::KeySpace::new("baxter", "right").unwrap();
        let queryable = slave
            .session()
            .declare_queryable(other_keys.hello())
            .await
            .unwrap();
        let fake_slave = tokio::spawn(async move {
            let query = queryable.recv_async().await.unwrap();
            let mut w = encode_to_vec(&Welcome {
                arm: "right".into(),
                ..welcome()
            })
            .unwrap();
            w[0] = NEXT_VERSION;
            query.reply(query.key_expr().clone(), w).await.unwrap();
        });
        let err = master
            .handshake(
                &other_keys,
                &Hello {
                    arm: "right".into(),
                    ..hello()
                },
                Duration::from_secs(5),
            )
            .await
            .unwrap_err();
        assert_eq!(
            err,
            HandshakeError::VersionMismatch {
                ours: PROTOCOL_VERSION,
                theirs: u16::from(NEXT_VERSION)
            }
        );
        assert!(err.to_string().contains(&format!(
            "ours is {PROTOCOL_VERSION}, the peer's is {NEXT_VERSION}"
        )));
        fake_slave.await.unwrap();
    })
    .await
    .expect("test took too long");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_garbage_sending_peer_leaves_the_receiver_working() {
    tokio::time::timeout(TEST_BOUND, async {
        let (slave, master) = pair().await;
        let k = keys();
        let commands = slave.subscribe::<Command>(&k.cmd()).await.unwrap();
        // The sending side uses Block congestion control so that nothing is dropped on a busy
        // machine and the receiver's counters can be checked exactly. The misbehaving peer
        // publishes raw bytes on the same key.
        let sender = || async {
            master
                .session()
                .declare_publisher(k.cmd())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap()
        };
        let valid = sender().await;
        let garbage = sender().await;
        for p in [&valid, &garbage] {
            assert!(
                eventually(Duration::from_secs(5), || {
                    zenoh::Wait::wait(p.matching_status()).is_ok_and(|m| m.matching())
                })
                .await
            );
        }
        let mut next = encode_to_vec(&command(0)).unwrap();
        next[0] = NEXT_VERSION;
        let mut trailing = encode_to_vec(&command(0)).unwrap();
        trailing.push(0);
        let payloads: Vec<Vec<u8>> = vec![
            vec![],
            vec![0xff; 3],
            next,
            trailing,
            encode_to_vec(&State::default()).unwrap(),
            (0..=255u8).collect(),
        ];
        let mut tick = tokio::time::interval(Duration::from_millis(2));
        for seq in 1..=60u64 {
            tick.tick().await;
            garbage
                .put(payloads[seq as usize % payloads.len()].clone())
                .await
                .unwrap();
            tick.tick().await;
            valid
                .put(encode_to_vec(&command(seq)).unwrap())
                .await
                .unwrap();
        }
        assert!(
            eventually(Duration::from_secs(5), || commands.counts().received == 120).await,
            "{:?}",
            commands.counts()
        );
        let counts = commands.counts();
        assert_eq!(counts.decoded, 60);
        assert_eq!(counts.decode_errors, 60);
        // The next version's command and the 0..=255 ramp (version 0) are version mismatches.
        assert_eq!(counts.version_mismatches, 20);
        assert_eq!(commands.latest().unwrap().msg.seq, 60);
        assert_eq!(commands.mailbox().stores(), 60);
    })
    .await
    .expect("test took too long");
}

/// The protocol's probe path, authentication included, costs little on top of raw zenoh:
/// docs/results.md gives its p50 as within 1.2× of raw zenoh's (`cargo lab bench link`).
/// The probes and their replies are sealed and verified with the keys of a real handshake,
/// as the programs' are, so the ratio includes the tags' cost. Both arms are measured in the
/// same run, alternating in rounds, so the machine's load falls on both alike and the ratio
/// is steady where the absolute figures are not.
#[test]
fn side_by_side_ping_pong_measures_both_arms_and_the_probe_path_costs_little() {
    use teleop_protocol::link::bench::{run_ping_pong, PingPongConfig};
    const SAMPLES: u64 = 2000;
    let report = run_ping_pong(&PingPongConfig {
        samples: SAMPLES as usize,
        warmup: 200,
        rounds: 10,
        reply_timeout: Duration::from_millis(200),
        ..PingPongConfig::default()
    })
    .unwrap();
    eprintln!(
        "p50 raw {:.0} µs, probe {:.0} µs: ratio {:.3} (p99 ratio {:.3})",
        report.raw.rtt.p50_ns as f64 * 1e-3,
        report.probe.rtt.p50_ns as f64 * 1e-3,
        report.p50_ratio,
        report.p99_ratio
    );
    for arm in [&report.raw, &report.probe] {
        assert_eq!(arm.rtt.count + arm.lost, SAMPLES, "{arm:?}");
        assert!(arm.rtt.count >= SAMPLES * 3 / 4, "{arm:?}");
        assert!(arm.rtt.p50_ns > 0 && arm.rtt.p50_ns <= arm.rtt.p99_ns);
    }
    assert_eq!(report.raw.ping_bytes, report.probe.ping_bytes);
    // Every probe and every reply was authentic: the tags were made and checked, and none
    // failed (a failure would be an unanswered probe, counted lost).
    assert_eq!(
        (
            report.probes_unauthenticated,
            report.replies_unauthenticated
        ),
        (0, 0)
    );
    // Measured in a test build on 2 shared cores, the probes and replies tagged and checked:
    // 0.98-1.04 (before the tags: 0.99-1.05, up to 1.09 with a build running beside it;
    // with the protocol crate unoptimised, HMAC's generic code made it 1.12-1.22, hence its
    // opt-level in the workspace's dev profile). The bound is the documented 1.2×, about
    // twice the largest overhead seen (9 %): a probe path that adds 30 µs to each round trip
    // fails it.
    assert!(
        report.p50_ratio <= 1.2,
        "the probe path's p50 is {:.2}× raw zenoh's (target ≤ 1.2×)",
        report.p50_ratio
    );
}
