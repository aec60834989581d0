//! The master binary against the real slave binary (physics simulation) over loopback
//! zenoh, as two processes: the master engages, receives the slave's states and renders a
//! force that points toward the slave's reported position.

use std::process::Command;
use std::time::{Duration, Instant};

use teleop_lab::programs::{free_tcp_port, program, spawn_slave};

#[test]
fn master_and_slave_processes_engage_and_the_force_points_toward_the_slave() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    // Listening before the master starts; it exits on its own after 40 s at most.
    let mut slave = spawn_slave(&endpoint, "sim", &["--duration-s", "40"]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary_path = dir.path().join("summary.json");
    // Eq. 10 as the paper renders it, whose force points toward the slave's reported error
    // (the default contact model renders none in free space).
    let config_path = dir.path().join("eq10.toml");
    std::fs::write(
        &config_path,
        "[force]\ndesired = \"current\"\n[force.damping]\nenabled = true\n[force.passivity]\nscheme = \"one-port\"\n",
    )
    .unwrap();
    let start = Instant::now();
    let status = Command::new(program("teleop-master").unwrap())
        .args([
            "run",
            "--script",
            "experiment-a",
            "--seconds",
            "8",
            "--quiet",
        ])
        .arg("--config")
        .arg(&config_path)
        .args(["--connect", &endpoint, "--connect-timeout", "20"])
        .arg("--summary-json")
        .arg(&summary_path)
        .env("RUST_LOG", "warn")
        .status()
        .unwrap();
    // The physics ran beside the control loop, on a thread of its own that used the CPU
    // (clock ticks of user and system time, from /proc), not inside the control tick.
    let threads = threads_cpu(slave.id());
    slave.stop(Duration::from_secs(5)).unwrap();
    assert!(status.success(), "master exit {status:?}");
    let cpu = |name: &str| threads.iter().find(|(n, _)| n == name).map(|(_, t)| *t);
    assert!(cpu("control").is_some(), "no control thread: {threads:?}");
    assert!(
        cpu("slave-sim").is_some_and(|t| t > 0),
        "no physics thread that ran: {threads:?}"
    );
    assert!(start.elapsed() < Duration::from_secs(35));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    assert!(s["final_engage_epoch"].as_f64().unwrap() >= 1.0, "{s}");
    assert!(s["states_received"].as_f64().unwrap() > 1000.0, "{s}");
    let t = &s["totals"];
    assert!(t["max_force_n"].as_f64().unwrap() > 0.0, "{s}");
    assert!(t["aligned_ticks"].as_f64().unwrap() > 100.0, "{s}");
    // The force points toward the slave. The angle is measured against the slave's reported
    // error, to which the current variant adds the motion made during the round
    // trip: a few degrees at experiment A's speeds (5.1° worst on the harness, 10.6° once in
    // CI when a 44 ms round trip outlier fell in a fast part of the script). The bound is
    // 15°; a wrong frame or sign would be 90° or more.
    let angle = t["worst_force_error_angle_deg"].as_f64().unwrap();
    eprintln!("worst angle between the force and the reported error: {angle:.1}°");
    assert!(angle < 15.0, "{s}");
}

/// Each thread of process `pid`: its name and the CPU it has used (user + system clock
/// ticks, fields 14 and 15 of /proc/PID/task/TID/stat).
fn threads_cpu(pid: u32) -> Vec<(String, u64)> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("/proc of the slave");
    tasks
        .filter_map(|t| {
            let dir = t.ok()?.path();
            let name = std::fs::read_to_string(dir.join("comm")).ok()?;
            let stat = std::fs::read_to_string(dir.join("stat")).ok()?;
            // The name in field 2 may hold spaces: count the fields after its ')'.
            let after = &stat[stat.rfind(')')? + 2..];
            let fields: Vec<&str> = after.split(' ').collect();
            let ticks =
                fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
            Some((name.trim().to_owned(), ticks))
        })
        .collect()
}
