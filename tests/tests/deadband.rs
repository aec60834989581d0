//! Issue 16's perceptual deadband on the deterministic harness: with the Weber fraction at
//! 10 % both directions carry at least 90 % fewer messages than 1 kHz / 500 Hz on
//! experiments A and B and the contact task, with the tracking error within 2× and the
//! contact force within 10 % of the deadband-off run.

use teleop_lab::experiments::deadband::{run_deadband, CONTACT_TASK_S};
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
