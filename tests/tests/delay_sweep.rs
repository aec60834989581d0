//! The delay sweep's rows on the deterministic harness, at 50 ms, 200 ms and a second of round
//! trip: the two-port scheme (pools and grants) keeps the channel's stored energy at or above
//! zero in every tick, comes to rest after the move and keeps the contact force, where the
//! one-port scheme keeps the stylus still by taking the stiffness away at long delays.

use teleop_lab::experiments::delay_sweep::{run_delay_sweep, sweep_links, SweepRow};

fn rows(rtt_ms: f64) -> (SweepRow, SweepRow) {
    let links: Vec<_> = sweep_links()
        .into_iter()
        .filter(|l| l.rtt_ms == rtt_ms && l.name.ends_with(" ms"))
        .collect();
    assert_eq!(links.len(), 1, "{rtt_ms} ms");
    // 30 s covers the 20 s contact hold (4 s to 24 s) and its release.
    let sweep = run_delay_sweep(&links, 30.0).expect("the sweep runs");
    let row = |scheme: &str| {
        sweep
            .rows
            .iter()
            .find(|r| r.scheme == scheme)
            .unwrap()
            .clone()
    };
    let (one, two) = (row("one-port"), row("two-port"));
    eprintln!("{one:?}\n{two:?}");
    (one, two)
}

/// Passive: the channel never ends a tick below zero. Measured exactly 0 J in every row
/// (both pools start empty; the channel's stored energy is a sum of non-negative terms).
/// Removing the master's pool limit (writing the renderer's force whatever it costs) makes
/// the 50 ms row give out 48 µJ (tried); the slave's limit is pinned by
/// `the_slave_never_spends_more_than_the_master_granted`.
fn assert_passive(two: &SweepRow) {
    assert!(
        two.min_channel_energy_j >= 0.0,
        "the channel gave out {} J",
        -two.min_channel_energy_j
    );
}

#[test]
fn at_50_ms_the_two_port_scheme_is_passive_at_rest_and_keeps_the_contact_force() {
    let (one, two) = rows(50.0);
    assert_passive(&two);
    // At rest after the move: measured 2.73 s; bound 2×.
    let rest = two.at_rest_after_s.expect("the stylus comes to rest");
    assert!(rest <= 5.5, "at rest only after {rest} s");
    // The contact force: measured 1.09 N (two-port) and 1.13 N (one-port); within 20 %.
    assert!(
        (two.contact_force_mean_n - one.contact_force_mean_n).abs()
            <= 0.2 * one.contact_force_mean_n,
        "{} N against {} N",
        two.contact_force_mean_n,
        one.contact_force_mean_n
    );
}

#[test]
fn at_200_ms_the_two_port_scheme_is_passive_at_rest_and_keeps_more_force() {
    let (one, two) = rows(200.0);
    assert_passive(&two);
    // At rest after the move: measured 4.25 s; bound 2×.
    let rest = two.at_rest_after_s.expect("the stylus comes to rest");
    assert!(rest <= 8.5, "at rest only after {rest} s");
    // The contact force: measured 1.07 N (two-port) against 0.66 N (one-port, whose damping
    // schedule takes stiffness away); and its RMS error against the undelayed run 0.044 N
    // against 0.478 N. Bounds: two-port above the one-port's force, error under half its.
    assert!(
        two.contact_force_mean_n > one.contact_force_mean_n,
        "{} N against {} N",
        two.contact_force_mean_n,
        one.contact_force_mean_n
    );
    assert!(
        two.contact_force_rms_error_n < 0.5 * one.contact_force_rms_error_n,
        "{} N against {} N",
        two.contact_force_rms_error_n,
        one.contact_force_rms_error_n
    );
}

#[test]
fn at_one_second_the_two_port_scheme_is_passive_and_keeps_the_contact_force() {
    let (one, two) = rows(1000.0);
    assert_passive(&two);
    // At rest after the move: measured 5.80 s; bound 2×.
    let rest = two.at_rest_after_s.expect("the stylus comes to rest");
    assert!(rest <= 11.6, "at rest only after {rest} s");
    // The contact force: measured 1.13 N (two-port) against 0.20 N (one-port); bounds at
    // half and twice those.
    assert!(
        two.contact_force_mean_n >= 0.55,
        "{} N",
        two.contact_force_mean_n
    );
    assert!(
        one.contact_force_mean_n <= 0.4,
        "{} N",
        one.contact_force_mean_n
    );
}

/// At the slave's own books: what its port gave out net, plus what it granted the master,
/// never exceeds what the master had granted it by then (f32 rounding aside; bound 1 µJ).
/// Measured: the smallest margin is 0 J in both 50 ms runs (the pool is spent to the last
/// joule); without the slave's limit (the target moved whatever it costs) the slave
/// overspends by 3.2 mJ in the free-motion run (tried). The sweep's channel sum alone would
/// not catch that: the master's spring store covers it there.
#[test]
fn the_slave_never_spends_more_than_the_master_granted() {
    use teleop_lab::experiments::delay_sweep::{contact_scenario, free_scenario};
    use teleop_lab::harness::{self, SchemeName};
    let link = sweep_links()
        .into_iter()
        .find(|l| l.rtt_ms == 50.0)
        .unwrap();
    for scenario in [
        free_scenario(SchemeName::TwoPort, &link.free),
        contact_scenario(SchemeName::TwoPort, &link.contact, 30.0),
    ] {
        let run = harness::run(&scenario).expect("the run");
        let mut worst = f64::INFINITY;
        let mut sent_grant = 0.0f64;
        let mut commands = run.commands.iter().peekable();
        for (t, state) in &run.states {
            while let Some((tc, c)) = commands.peek() {
                if tc > t {
                    break;
                }
                sent_grant = sent_grant.max(c.energy.granted_j());
                commands.next();
            }
            let e = state.energy;
            let spent = e.output_j() - e.input_j() + e.granted_j();
            worst = worst.min(sent_grant - spent);
        }
        eprintln!("{}: smallest margin {worst} J", scenario.name);
        assert!(worst >= -1e-6, "{}: overspent {} J", scenario.name, -worst);
    }
}
