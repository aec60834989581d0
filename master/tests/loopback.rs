//! The master binary over real zenoh on loopback, against a small in-test slave that lags
//! behind the commands: master and slave engage, the slave follows, the master's force is
//! non-zero and points toward the slave; handshake refusals and a missing slave end the
//! program with their exit codes; `bench` measures the link with probes.

mod common;

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::peer::{free_port, run_peer, PeerOptions};
use teleop_kinematics::baxter::Side;

const MASTER: &str = env!("CARGO_BIN_EXE_teleop-master");

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn wait_with_timeout(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("teleop-master did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn start_peer(
    rt: &tokio::runtime::Runtime,
    port: u16,
    side: Side,
) -> (
    Arc<AtomicBool>,
    tokio::task::JoinHandle<common::peer::PeerReport>,
) {
    let stop = Arc::new(AtomicBool::new(false));
    let opts = PeerOptions {
        listen: format!("tcp/127.0.0.1:{port}"),
        lag_s: 0.15,
        state_rate_hz: 500.0,
        welcome_side: side,
    };
    let handle = rt.spawn(run_peer(opts, Arc::clone(&stop)));
    std::thread::sleep(Duration::from_millis(300));
    (stop, handle)
}

#[test]
fn master_engages_the_slave_follows_and_the_force_points_toward_it() {
    let rt = runtime();
    let port = free_port();
    let (stop, peer) = start_peer(&rt, port, Side::Left);
    let dir = tempfile::tempdir().unwrap();
    let summary_path = dir.path().join("summary.json");
    // Eq. 10 as the paper renders it (the default contact model renders no force in free
    // space): the lagging slave's error is the force.
    let config_path = dir.path().join("eq10.toml");
    std::fs::write(
        &config_path,
        "[force]\ndesired = \"current\"\n[force.damping]\nenabled = true\n[force.passivity]\nscheme = \"one-port\"\n",
    )
    .unwrap();
    let mut child = Command::new(MASTER)
        .args([
            "run",
            "--device",
            "sim",
            "--script",
            "experiment-a",
            "--seconds",
            "6",
            "--quiet",
        ])
        .arg("--config")
        .arg(&config_path)
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .arg("--summary-json")
        .arg(&summary_path)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_with_timeout(&mut child, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let report = rt.block_on(peer).unwrap();
    assert!(status.success(), "exit {status:?}");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    let num = |path: &[&str]| {
        let mut v = &summary;
        for p in path {
            v = &v[*p];
        }
        v.as_f64()
            .unwrap_or_else(|| panic!("{path:?} in {summary}"))
    };
    // Engaged once, and the slave followed the translation of experiment A (60 mm at the
    // stylus, about a quarter of a metre at the slave with the paper's scale).
    assert_eq!(num(&["final_engage_epoch"]), 1.0);
    assert_eq!(report.epochs_engaged, vec![1]);
    assert!(report.max_travel_m > 0.15, "{report:?}");
    // The peer samples the newest command at its own 500 Hz.
    assert!(report.commands_seen > 2000, "{report:?}");
    // The operator's departure was sent, not left to the watchdog.
    assert_eq!(report.last_operator_present, Some(false));
    // The lagging slave produced a force, and it points toward the slave: the angle is
    // measured against the reported error, which the default (current) variant adds only the
    // motion made during the round trip to, here about a millisecond of it.
    assert!(num(&["totals", "max_force_n"]) > 0.2, "{summary}");
    assert!(num(&["totals", "aligned_ticks"]) > 500.0, "{summary}");
    assert!(
        num(&["totals", "worst_force_error_angle_deg"]) < 0.5,
        "{summary}"
    );
    assert!(
        num(&["totals", "max_tracking_error_m"]) > 0.005,
        "{summary}"
    );
    // The servo wakes the publisher every tick: at 1 kHz for 6 s, minus the handshake, about
    // 5500 on an idle machine. A publisher late for its CPU sends the newest command once for
    // several ticks (no queue), so a loaded machine sends fewer; the session's 5 ms poll would
    // send 1200.
    assert!(num(&["commands_sent"]) > 3000.0, "{summary}");
    // Timing and link figures are there.
    assert!(num(&["states_received"]) > 1000.0);
    assert!(num(&["loop_timing", "ticks"]) > 5000.0);
    assert!(num(&["rtt", "p50_us"]) > 0.0);
}

#[test]
fn a_lower_command_rate_is_kept_by_skipping_servo_ticks() {
    let rt = runtime();
    let port = free_port();
    let (stop, peer) = start_peer(&rt, port, Side::Left);
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("master.toml");
    std::fs::write(&config, "[link]\ncommand_rate_hz = 200.0\n").unwrap();
    let summary_path = dir.path().join("summary.json");
    let mut child = Command::new(MASTER)
        .args(["run", "--script", "hold", "--seconds", "3", "--quiet"])
        .arg("--config")
        .arg(&config)
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .arg("--summary-json")
        .arg(&summary_path)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let status = wait_with_timeout(&mut child, Duration::from_secs(60));
    stop.store(true, Ordering::Relaxed);
    let report = rt.block_on(peer).unwrap();
    assert!(status.success(), "exit {status:?}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    let sent = summary["commands_sent"].as_f64().unwrap();
    // 200 Hz from a 1 kHz servo: never more than the rate allows over the 3 s, and the rate
    // is kept once the handshake is done.
    assert!(
        sent <= 3.0 * 200.0 * 1.05,
        "{sent} commands in 3 s at 200 Hz"
    );
    assert!(sent >= 200.0, "{sent} commands in 3 s at 200 Hz");
    assert!(report.commands_seen > 100, "{report:?}");
}

#[test]
fn a_slave_of_another_arm_is_refused_with_a_clear_message() {
    let rt = runtime();
    let port = free_port();
    let (stop, peer) = start_peer(&rt, port, Side::Right);
    let out = Command::new(MASTER)
        .args([
            "run",
            "--script",
            "hold",
            "--quiet",
            "--connect-timeout",
            "20",
        ])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let report = rt.block_on(peer).unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(
        stderr.contains("right_s0") && stderr.contains("left_s0"),
        "{stderr}"
    );
    assert_eq!(
        report.commands_seen, 0,
        "no command before an accepted handshake"
    );
}

#[test]
fn no_slave_means_exit_code_5() {
    let port = free_port();
    let start = Instant::now();
    let out = Command::new(MASTER)
        .args(["run", "--quiet", "--connect-timeout", "1"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(5),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(start.elapsed() < Duration::from_secs(15));
}

#[test]
fn bench_measures_the_link_with_probes() {
    let rt = runtime();
    let port = free_port();
    let (stop, peer) = start_peer(&rt, port, Side::Left);
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let out = Command::new(MASTER)
        .args(["bench", "--rate", "200", "--seconds", "1.5"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .arg("--json")
        .arg(&json)
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let report = rt.block_on(peer).unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("rtt") && stdout.contains("p99"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let answers = v["link"]["answers"].as_f64().unwrap();
    assert!(answers > 150.0, "{v}");
    assert!(v["link"]["rtt"]["p50_ns"].as_f64().unwrap() > 0.0, "{v}");
    assert!(report.probes_answered as f64 >= answers);
}
