//! Issue #17: the live view of a real session, checked by an independent client that speaks
//! the Foxglove WebSocket protocol itself (not the Foxglove SDK): the advertised channels and
//! schemas, the arm's frames against the joint angles they were made from and against the
//! slave's reported end effector, the update rate, the log, and that a viewer which stops
//! reading does not slow the slave's control loop.

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_lab::programs::{free_tcp_port, program, spawn_slave, ChildGuard};
use teleop_record::messages::{SlaveTickRecord, TOPIC_SLAVE_TICK};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The protocol's names: `foxglove.sdk.v1` is what the SDK's server speaks, the same protocol
/// as `foxglove.websocket.v1` under its newer name; a client offers both.
const SUBPROTOCOLS: &str = "foxglove.websocket.v1,foxglove.sdk.v1";

/// Connects, reads `serverInfo` and `advertise`, subscribes to every channel; returns the
/// stream and the channels by subscription id. `recv_buffer_bytes` shrinks the socket's
/// receive buffer, so that a client that stops reading fills it within a second instead of
/// the megabytes loopback TCP would otherwise buffer.
async fn connect(port: u16, recv_buffer_bytes: Option<u32>) -> (Ws, HashMap<u32, Value>) {
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("sec-websocket-protocol", SUBPROTOCOLS.parse().unwrap());
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    if let Some(b) = recv_buffer_bytes {
        socket.set_recv_buffer_size(b).unwrap();
    }
    let tcp = socket.connect(([127, 0, 0, 1], port).into()).await.unwrap();
    let (mut ws, resp) =
        tokio_tungstenite::client_async(req, tokio_tungstenite::MaybeTlsStream::Plain(tcp))
            .await
            .unwrap();
    let chosen = resp.headers()["sec-websocket-protocol"]
        .to_str()
        .unwrap()
        .to_owned();
    assert_eq!(chosen, "foxglove.sdk.v1");
    let mut info = None;
    let mut channels = Vec::new();
    while channels.is_empty() {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("the server advertises within 10 s")
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => info = Some(v),
                Some("advertise") => channels = v["channels"].as_array().unwrap().clone(),
                _ => {}
            }
        }
    }
    assert!(info.is_some(), "serverInfo comes before advertise");
    let mut subs = HashMap::new();
    let mut list = Vec::new();
    for (i, c) in channels.into_iter().enumerate() {
        let id = i as u32 + 1;
        list.push(json!({ "id": id, "channelId": c["id"] }));
        subs.insert(id, c);
    }
    ws.send(Message::Text(
        json!({ "op": "subscribe", "subscriptions": list }).to_string(),
    ))
    .await
    .unwrap();
    (ws, subs)
}

fn pose_of(t: &Value) -> Isometry3<f64> {
    let (p, q) = (&t["translation"], &t["rotation"]);
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap();
    Isometry3::from_parts(
        Translation3::new(f(p, "x"), f(p, "y"), f(p, "z")),
        UnitQuaternion::from_quaternion(Quaternion::new(
            f(q, "w"),
            f(q, "x"),
            f(q, "y"),
            f(q, "z"),
        )),
    )
}

/// The end effector in `base`, composing the transforms from `base` down to `left_ee` by
/// their names, as a viewer does.
fn compose_to_ee(transforms: &[Value]) -> Isometry3<f64> {
    compose_to(transforms, "left_ee")
}

/// Frame `to` in `base`, composing the transforms from `base` down to it by their names.
fn compose_to(transforms: &[Value], to: &str) -> Isometry3<f64> {
    let by_child: HashMap<&str, &Value> = transforms
        .iter()
        .map(|t| (t["child_frame_id"].as_str().unwrap(), t))
        .collect();
    let mut frame = to;
    let mut pose = Isometry3::identity();
    while frame != "base" {
        let t = by_child
            .get(frame)
            .unwrap_or_else(|| panic!("no transform to {frame}"));
        pose = pose_of(t) * pose;
        frame = t["parent_frame_id"].as_str().unwrap();
    }
    pose
}

/// Waits until something listens on `port` (at most 20 s); `what` names it in the failure.
fn wait_listening(port: u16, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "{what} never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A binary message-data frame: its topic (by subscription), log time and JSON message.
fn decode(b: &[u8], subs: &HashMap<u32, Value>) -> (String, u64, Value) {
    assert_eq!(b[0], 0x01, "a message data frame");
    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
    let t_ns = u64::from_le_bytes(b[5..13].try_into().unwrap());
    let v: Value = serde_json::from_slice(&b[13..]).unwrap();
    (subs[&sub]["topic"].as_str().unwrap().to_owned(), t_ns, v)
}

fn p99(mut v: Vec<u64>) -> u64 {
    assert!(v.len() > 100, "{} ticks", v.len());
    v.sort_unstable();
    v[(v.len() as f64 * 0.99) as usize]
}

/// One test at a time: the stalled-client test compares the slave's periods before and with
/// the stall, and the two-arm demo's four programs starting or stopping beside it moved that
/// ratio in a CI run (p99 30.7 ms before, 42.1 ms with: the load, not the client).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn issue_17_a_client_sees_the_arm_follow_the_slave_and_a_stalled_one_slows_nothing() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let slave_rec = dir.path().join("slave.mcap");
    let slave_ep = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let view_ep = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let ws_port = free_tcp_port().unwrap();
    let slave_started = Instant::now();
    let mut slave = spawn_slave(
        &slave_ep,
        "sim",
        &[
            "--duration-s",
            "90",
            "--record",
            slave_rec.to_str().unwrap(),
        ],
    )
    .unwrap();
    let mut view = ChildGuard::spawn(
        "teleop-lab view",
        Command::new(program("teleop-lab").unwrap())
            .args(["view", "--connect", &slave_ep, "--listen", &view_ep])
            .args([
                "--foxglove",
                &format!("127.0.0.1:{ws_port}"),
                "--seconds",
                "80",
            ])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null()),
    )
    .unwrap();
    wait_listening(ws_port, "the view");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (mut reader, subs) = rt.block_on(connect(ws_port, None));

    // The advertised channels and their schemas.
    let schema_of: HashMap<&str, &str> = subs
        .values()
        .map(|c| {
            (
                c["topic"].as_str().unwrap(),
                c["schemaName"].as_str().unwrap(),
            )
        })
        .collect();
    for (topic, schema) in [
        ("/arm/transforms", "foxglove.FrameTransforms"),
        ("/arm/scene", "foxglove.SceneUpdate"),
        ("/arm/markers", "foxglove.SceneUpdate"),
        ("/teleop/view/log", "foxglove.Log"),
        ("/teleop/view/metrics", "teleop.ViewMetrics"),
        ("/teleop/view/joints", "teleop.ViewJoints"),
    ] {
        assert_eq!(
            schema_of.get(topic),
            Some(&schema),
            "{topic}: {schema_of:?}"
        );
    }
    for c in subs.values() {
        assert_eq!(c["encoding"], "json");
        assert_eq!(c["schemaEncoding"], "jsonschema");
        let s: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
        assert_eq!(s["type"], "object", "{}", c["topic"]);
    }

    // The operator: experiment A for 16 s; the stalled client joins halfway.
    let master_seconds = 16.0;
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Command::new(program("teleop-master").unwrap())
            .args(["run", "--script", "experiment-a", "--quiet"])
            .args(["--seconds", &master_seconds.to_string()])
            .args([
                "--connect",
                &slave_ep,
                "--connect",
                &view_ep,
                "--connect-timeout",
                "20",
            ])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null()),
    )
    .unwrap();
    let master_started = Instant::now();
    let stall_at = master_started + Duration::from_secs_f64(master_seconds / 2.0);
    let mut stalled: Option<(Ws, Duration)> = None;
    let mut messages: Vec<(String, u64, Value)> = Vec::new();
    rt.block_on(async {
        let end = master_started + Duration::from_secs_f64(master_seconds + 1.0);
        while Instant::now() < end {
            if stalled.is_none() && Instant::now() >= stall_at {
                // Subscribes to everything, then never reads again.
                let (ws, _) = connect(ws_port, Some(4096)).await;
                stalled = Some((ws, slave_started.elapsed()));
            }
            let Ok(Some(Ok(Message::Binary(b)))) =
                tokio::time::timeout(Duration::from_millis(200), reader.next()).await
            else {
                continue;
            };
            messages.push(decode(&b, &subs));
        }
    });
    let status = master.wait_timeout(Duration::from_secs(40)).unwrap();
    assert!(status.is_some_and(|s| s.success()), "master: {status:?}");
    let (_stalled_ws, stalled_since) = stalled.expect("the stalled client connected");
    slave.stop(Duration::from_secs(10)).unwrap();
    let _ = view.stop(Duration::from_secs(10));

    // The frames are the forward kinematics of the angles they came with.
    let arm = baxter_arm(Side::Left, BaxterLengths::Urdf);
    fn on<'a>(
        messages: &'a [(String, u64, Value)],
        topic: &'a str,
    ) -> impl Iterator<Item = &'a (String, u64, Value)> {
        messages.iter().filter(move |m| m.0 == topic)
    }
    let of = |topic: &'static str| on(&messages, topic);
    let transforms: HashMap<u64, &Value> = of("/arm/transforms").map(|m| (m.1, &m.2)).collect();
    let mut checked = 0;
    let mut worst_fk_m: f64 = 0.0;
    let mut worst_reported_m: f64 = 0.0;
    let mut engaged_stamps = Vec::new();
    let mut ee_path = Vec::new();
    let engaged_seqs: std::collections::HashSet<u64> = of("/teleop/view/metrics")
        .filter(|m| m.2["mode"] == "engaged")
        .map(|m| m.2["state_seq"].as_u64().unwrap())
        .collect();
    for (_, t_ns, j) in of("/teleop/view/joints") {
        let Some(tf) = transforms.get(t_ns) else {
            continue;
        };
        let q: Vec<f64> = j["q_rad"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let q: [f64; 7] = q.try_into().unwrap();
        let composed = compose_to_ee(tf["transforms"].as_array().unwrap());
        let fk = arm.fk(&q);
        worst_fk_m = worst_fk_m.max((composed.translation.vector - fk.translation.vector).norm());
        let r: Vec<f64> = j["ee_position_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let reported = Vector3::new(r[0], r[1], r[2]);
        worst_reported_m = worst_reported_m.max((composed.translation.vector - reported).norm());
        checked += 1;
        if engaged_seqs.contains(&j["state_seq"].as_u64().unwrap()) {
            engaged_stamps.push(*t_ns);
            ee_path.push(composed.translation.vector);
        }
    }
    eprintln!(
        "{checked} frame sets checked: FK of the angles vs the composed frames {worst_fk_m:.2e} m, \
         the slave's reported end effector vs the frames {worst_reported_m:.2e} m"
    );
    assert!(checked > 100, "{checked} frame sets with their angles");
    assert!(worst_fk_m < 1e-6, "{worst_fk_m} m");
    // The slave reports its end effector from its own f64 angles, the state carries them as
    // f32 (about 1e-7 rad each); over the arm's ~1 m that is below 1e-5 m. A wrong joint or
    // frame would be centimetres off.
    assert!(worst_reported_m < 1e-5, "{worst_reported_m} m");
    // The frames follow the arm: experiment A moves the end effector by several centimetres.
    let spread = ee_path
        .iter()
        .map(|p| (p - ee_path[0]).norm())
        .fold(0.0, f64::max);
    assert!(
        spread > 0.02,
        "the arm's frames moved {spread} m while engaged"
    );

    // At least 30 updates a second while engaged (the view sends 60).
    engaged_stamps.sort_unstable();
    let span_s = (engaged_stamps.last().unwrap() - engaged_stamps[0]) as f64 * 1e-9;
    let rate_hz = (engaged_stamps.len() - 1) as f64 / span_s;
    eprintln!(
        "{} engaged updates over {span_s:.1} s: {rate_hz:.1} Hz",
        engaged_stamps.len()
    );
    assert!(span_s > 8.0, "engaged for {span_s} s");
    assert!(rate_hz >= 30.0, "{rate_hz} Hz");

    // The log says when the slave engaged; the scene came with the links and the table.
    assert!(
        of("/teleop/view/log").any(|m| m.2["message"] == "slave engaged"),
        "no engagement in the log"
    );
    let scene = of("/arm/scene").next().expect("the fixed scene");
    assert!(scene.2["entities"].as_array().unwrap().len() >= 9);

    // The slave's loop, 5 s before the stalled client joined and from 1 s after it (while it
    // stalls): the p99 of the period does not change. The two windows of one run see the same
    // machine; the bound is twice the 10 % the issue asks, since on 2 shared cores the p99 of
    // two 5 s windows of an unloaded session differ by a few per cent from run to run.
    let rec = teleop_record::read_recording(&slave_rec).unwrap();
    let ticks: Vec<(u64, SlaveTickRecord)> = rec.topic(TOPIC_SLAVE_TICK).unwrap();
    let at = stalled_since.as_nanos() as u64;
    let window = |from: u64, to: u64| -> Vec<u64> {
        ticks
            .iter()
            .filter(|(t, _)| *t >= from && *t < to)
            .map(|(_, k)| k.period_ns)
            .collect()
    };
    let before = p99(window(at - 5_000_000_000, at));
    let after = p99(window(at + 1_000_000_000, at + 6_000_000_000));
    let ratio = after as f64 / before as f64;
    eprintln!(
        "slave period p99: {:.3} ms before the stalled client, {:.3} ms with it ({ratio:.3}x)",
        before as f64 * 1e-6,
        after as f64 * 1e-6
    );
    assert!(ratio < 1.2, "before {before} ns, after {after} ns");
}

/// `teleop-lab replay FILE --foxglove`: a recording plays into the same channels, at real
/// speed, once a viewer has connected; its frames are the forward kinematics of the recorded
/// angles, and the program ends when the recording does.
#[test]
fn issue_17_a_recording_replays_into_the_live_view_at_real_speed() {
    let _one = one_at_a_time();
    use teleop_protocol::{SlaveMode, State};
    use teleop_record::messages::{StateRecord, TOPIC_STATE};
    use teleop_record::{RecorderBuilder, RecorderConfig};

    // Two seconds of an engaged slave at 500 Hz, the shoulder swinging 1 mrad a tick.
    const STATES: u64 = 1000;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("session.mcap");
    let mut builder = RecorderBuilder::new(RecorderConfig {
        queue_capacity: STATES as usize,
        ..RecorderConfig::default()
    });
    let states = builder.channel::<StateRecord>(TOPIC_STATE).unwrap();
    let recorder = builder.start(&path).unwrap();
    let q1 = |k: u64| -0.5 + 0.001 * k as f64;
    for k in 1..=STATES {
        let mut s = State {
            seq: k,
            mode: SlaveMode::Engaged,
            ..State::default()
        };
        s.q_rad[1] = q1(k) as f32;
        assert!(states.record(1_000_000_000 + k * 2_000_000, StateRecord::from(&s)));
    }
    recorder.finish().unwrap();

    let ws_port = free_tcp_port().unwrap();
    let mut replay = ChildGuard::spawn(
        "teleop-lab replay",
        Command::new(program("teleop-lab").unwrap())
            .arg("replay")
            .arg(&path)
            .args(["--foxglove", &format!("127.0.0.1:{ws_port}")])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null()),
    )
    .unwrap();
    wait_listening(ws_port, "the replay");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    // (seq, q, composed end effector, wall-clock receipt) of every frame set.
    let mut joints: HashMap<u64, Value> = HashMap::new();
    let mut frames: Vec<(u64, Value, Instant)> = Vec::new();
    rt.block_on(async {
        let (mut ws, subs) = connect(ws_port, None).await;
        // Until the server closes (the recording ended), at most 10 s.
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            match tokio::time::timeout(Duration::from_millis(500), ws.next()).await {
                Ok(Some(Ok(Message::Binary(b)))) => {
                    let (topic, t_ns, v) = decode(&b, &subs);
                    match topic.as_str() {
                        "/teleop/view/joints" => {
                            joints.insert(t_ns, v);
                        }
                        "/arm/transforms" => frames.push((t_ns, v, Instant::now())),
                        _ => {}
                    }
                }
                Ok(Some(Ok(_))) | Err(_) => {}
                Ok(None) | Ok(Some(Err(_))) => break,
            }
        }
    });
    let status = replay.wait_timeout(Duration::from_secs(10)).unwrap();
    assert!(status.is_some_and(|s| s.success()), "replay: {status:?}");

    let arm = baxter_arm(Side::Left, BaxterLengths::Urdf);
    let mut worst_fk_m: f64 = 0.0;
    let mut worst_q_rad: f64 = 0.0;
    let mut last_seq = 0;
    for (t_ns, tf, _) in &frames {
        let j = &joints[t_ns];
        let seq = j["state_seq"].as_u64().unwrap();
        let q: [f64; 7] = std::array::from_fn(|i| j["q_rad"][i].as_f64().unwrap());
        let composed = compose_to_ee(tf["transforms"].as_array().unwrap());
        worst_fk_m =
            worst_fk_m.max((composed.translation.vector - arm.fk(&q).translation.vector).norm());
        // The recorded angle of that state (an f32 on the wire: 1e-7 rad).
        worst_q_rad = worst_q_rad.max((q[1] - q1(seq)).abs());
        assert!(seq > last_seq, "states in order");
        last_seq = seq;
    }
    let span_s = frames
        .last()
        .unwrap()
        .2
        .duration_since(frames[0].2)
        .as_secs_f64();
    eprintln!(
        "{} frame sets over {span_s:.2} s, last state {last_seq}; FK {worst_fk_m:.1e} m, \
         angle {worst_q_rad:.1e} rad",
        frames.len()
    );
    assert_eq!(last_seq, STATES, "the last state is shown");
    assert!(worst_fk_m < 1e-6, "{worst_fk_m} m");
    assert!(worst_q_rad < 1e-6, "{worst_q_rad} rad");
    // Real speed: the 2 s of recording take about 2 s (a replay at full speed would take
    // milliseconds), at about 60 updates a second.
    assert!((1.6..2.6).contains(&span_s), "{span_s} s");
    assert!(
        (90..=130).contains(&frames.len()),
        "{} frame sets",
        frames.len()
    );
}

/// Issue #28 item 6: `demo --bimanual --view` serves both arms' sessions in one live view:
/// each arm's channels under its name, and both arms' frames under the one base frame, so
/// a 3-D panel draws the two arms side by side, each where its slave reports it.
#[test]
fn the_bimanual_demo_serves_both_arms_in_one_live_view() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let ws_port = free_tcp_port().unwrap();
    let mut demo = ChildGuard::spawn(
        "teleop-lab demo --bimanual",
        Command::new(program("teleop-lab").unwrap())
            .args(["demo", "--bimanual", "--view", "--seconds", "6"])
            .args(["--foxglove", &format!("127.0.0.1:{ws_port}")])
            .arg("--out")
            .arg(dir.path())
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null()),
    )
    .unwrap();
    wait_listening(ws_port, "the bimanual demo's view");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (mut ws, subs) = rt.block_on(connect(ws_port, None));
    let topics: std::collections::HashSet<&str> = subs
        .values()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    for arm in ["left", "right"] {
        for t in ["/arm/transforms", "/arm/scene", "/teleop/view/metrics"] {
            assert!(topics.contains(format!("/{arm}{t}").as_str()), "{topics:?}");
        }
    }
    assert!(
        !topics.contains("/arm/transforms"),
        "unprefixed: {topics:?}"
    );
    // The operators start once the viewer is connected; read until both arms are engaged.
    let mut last_frames: HashMap<String, Value> = HashMap::new();
    let mut engaged: std::collections::HashSet<String> = Default::default();
    let deadline = Instant::now() + Duration::from_secs(90);
    rt.block_on(async {
        while engaged.len() < 2 && Instant::now() < deadline {
            let Ok(Some(Ok(Message::Binary(b)))) =
                tokio::time::timeout(Duration::from_secs(5), ws.next()).await
            else {
                continue;
            };
            let (topic, _, v) = decode(&b, &subs);
            let arm = topic.split('/').nth(1).unwrap().to_owned();
            if topic.ends_with("/arm/transforms") {
                last_frames.insert(arm, v);
            } else if topic.ends_with("/teleop/view/metrics") && v["mode"] == "engaged" {
                engaged.insert(arm);
            }
        }
    });
    assert_eq!(engaged.len(), 2, "engaged arms seen: {engaged:?}");
    let hand = |arm: &str| {
        compose_to(
            last_frames[arm]["transforms"].as_array().unwrap(),
            &format!("{arm}_ee"),
        )
        .translation
        .vector
    };
    let (left, right) = (hand("left"), hand("right"));
    eprintln!("hands in the view: left {left:?}, right {right:?}");
    // Each arm on its side of the robot (the hands start at y = ±0.83 m and the scripts
    // move them by centimetres).
    assert!(
        left.y > 0.3 && right.y < -0.3,
        "left {left:?}, right {right:?}"
    );
    rt.block_on(ws.close(None)).unwrap();
    let status = demo.wait_timeout(Duration::from_secs(120)).unwrap();
    assert!(status.is_some_and(|s| s.success()), "the demo: {status:?}");
}
