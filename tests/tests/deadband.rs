//! Issue 16's perceptual deadband on the deterministic harness: with the Weber fraction at
//! 10 % both directions carry at least 90 % fewer messages than 1 kHz / 500 Hz on
//! experiments A and B and the contact task, with the tracking error within 2× and the
//! contact force within 10 % of the deadband-off run; and the real programs, configured with
//! their `[deadband]` tables, do the same over loopback zenoh.

use teleop_lab::experiments::deadband::{run_deadband, CONTACT_TASK_S};
use teleop_lab::programs::{free_tcp_port, program, spawn_slave};
use teleop_protocol::deadband::DeadbandConfig;

#[test]
fn issue_16_the_deadband_keeps_nine_in_ten_messages_off_the_wire_at_no_noticeable_cost() {
    let report = run_deadband(DeadbandConfig::on(), CONTACT_TASK_S).expect("the tasks run");
    assert_eq!(report.rows.len(), 3);
    for row in &report.rows {
        eprintln!("{row:?}");
        // The reduction: measured 96.2–96.5 % of the commands and 92.8–93.2 % of the states
        // (the 25 Hz keep-alive alone leaves 97.5 % and 95 %). The issue's 90 % is the bound;
        // without the gate (every message admitted) both are 0 % (tried).
        let [m2s, s2m] = row.packet_reduction;
        assert!(m2s >= 0.90, "{}: commands reduced by {m2s}", row.task);
        assert!(s2m >= 0.90, "{}: states reduced by {s2m}", row.task);
        // The rates themselves, a deterministic count on the scripted tasks (the harness is
        // bit-for-bit reproducible, so this is not a timing): measured 35.4, 38.0 and 36.9
        // commands a second (a, b, contact) and 33.9, 36.0 and 35.0 states; a 2× regression
        // of the largest fails.
        assert!(row.packets_per_s_m2s[1] <= 76.0, "{row:?}");
        assert!(row.packets_per_s_s2m[1] <= 72.0, "{row:?}");
        // And not more than the keep-alive allows: a gate that sent nothing would fail the
        // watchdogs (measured ≥ 34 messages a second each way; 25 Hz is the floor).
        assert!(row.packets_per_s_m2s[1] >= 25.0, "{row:?}");
        assert!(row.packets_per_s_s2m[1] >= 25.0, "{row:?}");
        // The tracking error: measured ×1.00–1.01 of the deadband-off run; the issue's
        // bound is 2×.
        assert!(
            row.error_ratio <= 2.0,
            "{}: tracking error ×{}",
            row.task,
            row.error_ratio
        );
    }
    let contact = report.rows.iter().find(|r| r.task == "contact").unwrap();
    // The force felt during the hold: measured 1.3 % RMS of the deadband-off run's mean
    // (1.13 N); the issue's bound is 10 %.
    let e = contact
        .contact_force_error
        .expect("the contact task has a force error");
    assert!(e <= 0.10, "contact force differs by {e}");
    let [off_n, on_n] = contact.contact_force_mean_n.unwrap();
    assert!(
        off_n > 0.5,
        "the contact task touches the table ({off_n} N)"
    );
    assert!(
        (on_n - off_n).abs() <= 0.1 * off_n,
        "{on_n} N against {off_n} N"
    );
}

/// One real session (master and slave processes over loopback zenoh, experiment A for 8 s)
/// with both programs' deadband as `deadband` says; the master's summary.
fn real_session(deadband: bool) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let table = format!("[deadband]\nenabled = {deadband}\n");
    let (master_cfg, slave_cfg) = (
        dir.path().join("master.toml"),
        dir.path().join("slave.toml"),
    );
    std::fs::write(&master_cfg, &table).unwrap();
    std::fs::write(&slave_cfg, &table).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let slave_cfg = slave_cfg.to_str().unwrap().to_owned();
    let mut slave = spawn_slave(
        &endpoint,
        "sim",
        &["--duration-s", "40", "--config", &slave_cfg],
    )
    .unwrap();
    let summary_path = dir.path().join("summary.json");
    let status = std::process::Command::new(program("teleop-master").unwrap())
        .args([
            "run",
            "--script",
            "experiment-a",
            "--seconds",
            "8",
            "--quiet",
        ])
        .arg("--config")
        .arg(&master_cfg)
        .args(["--connect", &endpoint, "--connect-timeout", "20"])
        .arg("--summary-json")
        .arg(&summary_path)
        .env("RUST_LOG", "warn")
        .status()
        .unwrap();
    slave.stop(std::time::Duration::from_secs(5)).unwrap();
    assert!(status.success(), "master exit {status:?}");
    serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap()
}

#[test]
fn issue_16_real_programs_with_the_deadband_send_a_tenth_and_track_as_well() {
    let off = real_session(false);
    let on = real_session(true);
    let per_s = |s: &serde_json::Value, key: &str| {
        s[key].as_f64().unwrap() / s["seconds"].as_f64().unwrap()
    };
    let (cmd_off, cmd_on) = (per_s(&off, "commands_sent"), per_s(&on, "commands_sent"));
    let (st_off, st_on) = (
        per_s(&off, "states_received"),
        per_s(&on, "states_received"),
    );
    eprintln!(
        "commands/s {cmd_off:.0} → {cmd_on:.0} ({} held), states/s {st_off:.0} → {st_on:.0}",
        on["commands_held"]
    );
    // Far fewer each way: measured 718 → 49 commands/s (93 %) and 499 → 45 states/s (91 %;
    // a state goes out when a new command moves the target, so the states follow the
    // commands). The issue's 90 % is pinned on the deterministic harness above; here, where
    // the real loops' timing varies with the machine's load, the bound is 85 %. And no fewer
    // than the 25 Hz keep-alive (a gate that sent nothing would let the watchdogs fire).
    assert!(cmd_on <= 0.15 * cmd_off, "commands/s {cmd_off} → {cmd_on}");
    assert!(st_on <= 0.15 * st_off, "states/s {st_off} → {st_on}");
    assert!(cmd_on >= 20.0 && st_on >= 20.0, "{cmd_on} {st_on}");
    assert!(on["commands_held"].as_u64().unwrap() > 0);
    // What the deadband must not cost: the slave stays engaged as long, and tracks within 2×
    // (the issue's bound; measured 2.46 → 2.49 mm RMS).
    let t = |s: &serde_json::Value, key: &str| s["totals"][key].as_f64().unwrap();
    let (eng_off, eng_on) = (t(&off, "engaged_ticks"), t(&on, "engaged_ticks"));
    assert!(
        eng_on >= 0.95 * eng_off,
        "engaged ticks {eng_off} → {eng_on}"
    );
    let (rms_off, rms_on) = (
        t(&off, "rms_tracking_error_m"),
        t(&on, "rms_tracking_error_m"),
    );
    eprintln!("tracking RMS {:.2} → {:.2} mm", rms_off * 1e3, rms_on * 1e3);
    assert!(rms_on <= 2.0 * rms_off, "tracking RMS {rms_off} → {rms_on}");
}
