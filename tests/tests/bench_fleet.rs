//! A short `teleop-lab bench fleet` in CI (issue #28): the direct pair and a generated session
//! peer to peer, then one and two real pairs through a real zenohd, and the report's fields checked for sense and against the
//! figures measured on this machine.
//!
//! The bounds are about twice what was measured (below), not targets: this machine has 2
//! cores shared with builds and other runs (its load average was 8.5-9.6 while the figures
//! were taken, and the debug build of the programs runs here), so the figures move by tens of
//! percent from run to run; twice the measured lets that noise pass and still fails on a
//! router that queues (a p99 of 100 ms), loses a share of the states, or costs a core. The
//! run's own lines are printed (`--nocapture`) for comparison with docs/fleet.md.
//!
//! Needs `zenohd` 1.10.2 (`deploy_common`; `.ci/setup` installs it) and the built
//! `teleop-lab`, `teleop-slave` and `teleop-master`.

mod deploy_common;

use std::process::Command;

use serde_json::Value;

/// Measured: p50 1.4-5.2 ms over the rows of three runs.
const P50_BOUND_MS: f64 = 11.0;
/// Measured: p99 7.8-19.0 ms.
const P99_BOUND_MS: f64 = 40.0;
/// Measured: 1.3-9.0 % of the states lost (the states' Drop congestion control on a busy
/// machine).
const STATE_LOSS_BOUND: f64 = 0.18;
/// The router's share of one core per pair it routes, bound. Measured: 5.7-9.0 % in all for
/// one or two pairs on an idle machine; 12.0 % for one pair and 20.4 % for two in CI, where
/// the debug programs and the build around them contend for the two cores. Twice CI's
/// per-pair figure.
const ROUTER_CPU_PER_PAIR_BOUND_PERCENT: f64 = 24.0;
/// Measured: 14.9-15.3 MiB resident.
const ROUTER_RSS_BOUND_MIB: f64 = 32.0;
/// Measured: 2,267-2,473 commands per master over the 5 s of a row, 3,000 by the generated
/// session over its 3 measured seconds.
const COMMANDS_SENT_MIN: f64 = 1_000.0;
/// Measured: 0.35-0.73 % of the generated session's commands lost peer to peer, and up to
/// 6.4 % for one generated session on the busiest run (Drop congestion control when the
/// machine is saturated; loss is the noisiest figure): twice the latter.
const COMMAND_LOSS_BOUND: f64 = 0.13;

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The checks every row passes.
fn sane(row: &Value) {
    let (p50, p99) = (f(row, "command_age_p50_ms"), f(row, "command_age_p99_ms"));
    assert!(p50 > 0.0 && p99 >= p50, "{row}");
    assert!(p50 <= P50_BOUND_MS, "command age p50 {p50} ms: {row}");
    assert!(p99 <= P99_BOUND_MS, "command age p99 {p99} ms: {row}");
    let loss = f(row, "state_loss");
    assert!(
        (0.0..=STATE_LOSS_BOUND).contains(&loss),
        "state loss {loss}: {row}"
    );
    let sessions = row["per_session"].as_array().expect("per_session");
    assert_eq!(
        sessions.len() as u64,
        row["sessions"].as_u64().unwrap(),
        "{row}"
    );
    for s in sessions {
        assert!(s["kind"] == "program" || s["kind"] == "generator", "{row}");
        assert!(f(s, "commands_sent") >= COMMANDS_SENT_MIN, "{s}");
    }
}

#[test]
fn a_short_fleet_run_reports_sane_figures_near_the_measured_ones() {
    let Some(zenohd) = deploy_common::zenohd("a_short_fleet_run_reports_sane_figures") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("fleet.json");
    let out = Command::new(teleop_lab::programs::program("teleop-lab").unwrap())
        .args([
            "bench",
            "fleet",
            "--sessions",
            "1,2",
            "--seconds",
            "3",
            "--warmup-s",
            "2",
            "--no-mesh",
            "--json",
        ])
        .arg(&json)
        .arg("--zenohd")
        .arg(&zenohd)
        .env("RUST_LOG", "warn")
        .output()
        .expect("teleop-lab runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert!(
        out.status.success(),
        "bench fleet failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let direct = &report["direct"];
    assert_eq!(direct["setup"], "direct");
    assert!(direct["cost"].is_null(), "the direct row has no router");
    // One real pair and one generated session, both peer to peer.
    assert_eq!(direct["programs"].as_u64(), Some(1), "{direct}");
    assert_eq!(direct["generated"].as_u64(), Some(1), "{direct}");
    let gen_loss = f(direct, "command_loss");
    assert!((0.0..=COMMAND_LOSS_BOUND).contains(&gen_loss), "{direct}");
    sane(direct);
    let rows = report["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 2);
    assert!(report["mesh"].as_array().unwrap().is_empty(), "--no-mesh");
    for (row, n) in rows.iter().zip([1u64, 2]) {
        assert_eq!(row["setup"], "one router");
        assert_eq!(row["sessions"].as_u64(), Some(n), "{row}");
        assert_eq!(row["programs"].as_u64(), Some(n), "{row}");
        assert_eq!(row["generated"].as_u64(), Some(0), "{row}");
        sane(row);
        // The added age is the row's programs' p99 minus the direct pair's.
        let added = f(row, "added_p99_over_direct_ms");
        let expected = f(row, "program_command_age_p99_ms") - f(direct, "command_age_p99_ms");
        assert!((added - expected).abs() < 1e-9, "{row}");
        let cost = &row["cost"];
        let cpu = cost["cpu_percent"][0].as_f64().expect("the router's CPU");
        let rss = cost["rss_mib"][0].as_f64().expect("the router's RSS");
        assert!(
            cpu > 0.0 && cpu <= ROUTER_CPU_PER_PAIR_BOUND_PERCENT * n as f64,
            "router CPU {cpu} %: {row}"
        );
        assert!(
            rss > 2.0 && rss <= ROUTER_RSS_BOUND_MIB,
            "router RSS {rss} MiB: {row}"
        );
        let busy = f(cost, "machine_busy_percent");
        assert!((0.0..=100.0).contains(&busy), "{row}");
    }
}
