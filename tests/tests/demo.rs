//! The main job end to end: `teleop-lab demo` runs a real `teleop-slave` (physics simulator)
//! and a real `teleop-master` (simulated operator, experiment A) as two processes over
//! loopback zenoh, and reports a session that engaged, tracked and rendered force.

use std::process::Command;

#[test]
fn demo_runs_two_processes_and_reports_the_session() {
    let out = tempfile::tempdir().unwrap();
    let lab = teleop_lab::programs::program("teleop-lab").unwrap();
    let status = Command::new(lab)
        .args(["demo", "--seconds", "6", "--out"])
        .arg(out.path())
        // The sibling binaries come from this `cargo test` build; no nested cargo build.
        .env_remove("CARGO")
        .status()
        .expect("teleop-lab runs");
    assert!(status.success(), "demo failed: {status}");
    let summary: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.path().join("demo-summary.json")).expect("summary written"),
    )
    .unwrap();
    let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    assert!(f("engaged_s") > 3.0, "engaged only {} s", f("engaged_s"));
    assert!(f("max_error_m") < 0.05, "max error {} m", f("max_error_m"));
    assert!(f("rtt_p50_us") > 0.0 && f("rtt_p50_us") < 50_000.0);
    assert!(f("max_force_n") > 0.0, "no force was rendered");
    for fig in summary["figures"].as_array().unwrap() {
        let p = std::path::Path::new(fig.as_str().unwrap());
        assert!(
            p.metadata().unwrap().len() > 5_000,
            "{} is empty",
            p.display()
        );
    }
    let rec = teleop_record::read_recording(&out.path().join("session.mcap")).unwrap();
    assert!(!rec.truncated);
    // The messages overheard, and the live view's 3-D and plot channels (so the recording
    // opens in Foxglove with the shipped layout).
    assert_eq!(
        rec.topics(),
        [
            "/arm/markers",
            "/arm/scene",
            "/arm/transforms",
            "/teleop/command",
            "/teleop/state",
            "/teleop/view/joints",
            "/teleop/view/log",
            "/teleop/view/metrics",
        ]
        .map(String::from)
        .to_vec()
    );
}
