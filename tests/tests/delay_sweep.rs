//! The delay sweep's long-delay row on the deterministic harness: at a second of round trip the
//! two-port scheme keeps the channel passive and the contact force, where the one-port scheme
//! keeps it passive by taking the stiffness away. (At 0–200 ms the two-port scheme is not yet
//! passive: README, "The delay sweep"; it stays off by default.)

use teleop_lab::experiments::delay_sweep::{run_delay_sweep, sweep_links, SweepRow};

#[test]
fn at_one_second_the_two_port_scheme_is_passive_and_keeps_the_contact_force() {
    let links: Vec<_> = sweep_links()
        .into_iter()
        .filter(|l| l.rtt_ms == 1000.0)
        .collect();
    assert_eq!(links.len(), 1);
    // 30 s covers the 20 s contact hold (4 s to 24 s) and its release.
    let sweep = run_delay_sweep(&links, 30.0).expect("the sweep runs");
    let row =
        |scheme: &str| -> &SweepRow { sweep.rows.iter().find(|r| r.scheme == scheme).unwrap() };
    let (one, two) = (row("one-port"), row("two-port"));
    eprintln!("{one:?}\n{two:?}");
    // Passive to rounding: measured −0.003 mJ (the f32 reports' rounding and the harness's
    // exact bookkeeping differ by that); bound twice it. Without the master's port
    // controller the channel gives out 0.89 J here (tried); the slave's controller makes no
    // difference at this delay (tried too: the master's bound is what holds).
    assert!(
        two.min_channel_energy_j >= -6e-6,
        "the channel gave out {} J",
        -two.min_channel_energy_j
    );
    // At rest after the move: measured 5.48 s; bound 2×.
    let rest = two.at_rest_after_s.expect("the stylus comes to rest");
    assert!(rest <= 11.0, "at rest only after {rest} s");
    // The contact force: measured 1.00 N (two-port) against 0.20 N (one-port, whose damping
    // schedule takes the stiffness away at this delay); bounds at half and twice those.
    assert!(
        two.contact_force_mean_n >= 0.5,
        "{} N",
        two.contact_force_mean_n
    );
    assert!(
        one.contact_force_mean_n <= 0.4,
        "{} N",
        one.contact_force_mean_n
    );
}
