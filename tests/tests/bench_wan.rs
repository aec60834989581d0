//! `teleop-lab bench wan` on one emulated path, through real zenoh sessions over UDP: the
//! probes' round trip above what the emulator itself draws for the same traffic is the
//! system's own overhead (the README's and docs/long-distance.md's "+0.3 to +0.7 ms"), and a
//! regression that doubles it fails here.

use std::process::Command;

#[test]
fn the_probe_round_trip_above_the_emulated_path_stays_small() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("wan.json");
    let out = Command::new(teleop_lab::programs::program("teleop-lab").unwrap())
        .args([
            "bench",
            "wan",
            "--only",
            "10±1",
            "--transports",
            "udp",
            "--seconds",
            "5",
            "--no-tracking",
            "--no-session",
            "--no-contact",
            "--json",
        ])
        .arg(&json)
        .env("RUST_LOG", "warn")
        .output()
        .expect("teleop-lab runs");
    assert!(
        out.status.success(),
        "bench wan failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let row = &rows.as_array().expect("a list of rows")[0];
    eprintln!("{row}");
    let overhead_p50_ms = row["overhead_ms"][0].as_f64().unwrap();
    let answers = row["answers"].as_u64().unwrap();
    assert!(answers > 0, "{row}");
    assert!(
        overhead_p50_ms <= OVERHEAD_P50_BOUND_MS,
        "the probes' p50 round trip is {overhead_p50_ms:.2} ms above the emulated path's"
    );
}

/// Measured +0.33 ms at p50 on the release build (docs/long-distance.md) and +0.44 / +0.48 ms
/// on the debug build the tests use (p99 +0.56 / +0.60 ms); bound about twice that.
const OVERHEAD_P50_BOUND_MS: f64 = 1.0;
