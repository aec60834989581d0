//! The delay sweep's rows on the deterministic harness for the programs' default scheme (the
//! two-port pools with the master's contact model), at half a second and a second of round
//! trip and on the Analog-1-like trace, with the perceptual deadband off and on: the channel's
//! stored energy never goes below zero, the stylus comes to rest after the move, the contact
//! force stays near the undelayed run's, and the deadband keeps most messages off the wire.

use teleop_lab::experiments::delay_sweep::{run_delay_sweep, sweep_links, SweepRow, SweepScheme};

/// The default scheme's rows on the link named `name`, deadband off then on.
fn rows(name: &str) -> (SweepRow, SweepRow) {
    let links: Vec<_> = sweep_links()
        .into_iter()
        .filter(|l| l.name == name)
        .collect();
    assert_eq!(links.len(), 1, "{name}");
    // 30 s covers the 20 s contact hold (4 s to 24 s) and its release.
    let sweep = run_delay_sweep(
        &links,
        &[(SweepScheme::Model, false), (SweepScheme::Model, true)],
        30.0,
    )
    .expect("the sweep runs");
    let row = |deadband: bool| {
        sweep
            .rows
            .iter()
            .find(|r| r.deadband == deadband)
            .unwrap()
            .clone()
    };
    let (off, on) = (row(false), row(true));
    eprintln!("{off:?}\n{on:?}");
    (off, on)
}

/// Passive: the channel never ends a tick below zero. Measured exactly 0 J in every row
/// (both pools start empty; the channel's stored energy is a sum of non-negative terms).
fn assert_passive(r: &SweepRow) {
    assert!(
        r.min_channel_energy_j >= 0.0,
        "{} (deadband {}): the channel gave out {} J",
        r.link,
        r.deadband,
        -r.min_channel_energy_j
    );
}

/// At rest after the move, within `bound_s`.
fn assert_at_rest(r: &SweepRow, bound_s: f64) {
    let rest = r.at_rest_after_s.unwrap_or_else(|| {
        panic!(
            "{} (deadband {}): still moving at {} m/s",
            r.link, r.deadband, r.residual_speed_m_s
        )
    });
    assert!(
        rest <= bound_s,
        "{} (deadband {}): at rest only after {rest} s",
        r.link,
        r.deadband
    );
}

/// The contact force is within `fraction` of `reference_n`.
fn assert_force_near(r: &SweepRow, reference_n: f64, fraction: f64) {
    assert!(
        (r.contact_force_mean_n - reference_n).abs() <= fraction * reference_n,
        "{} (deadband {}): {} N against {reference_n} N",
        r.link,
        r.deadband,
        r.contact_force_mean_n
    );
}

/// A row of the default, deadband off and on: passive, at rest 0.10 s after the hand stops
/// (measured, both ways; bound 2×), the contact force within ±20 % of the measured `force_n`,
/// the deadband keeping it within `deadband_fraction` of the row without it, with most
/// messages off the wire (measured 96 % / 92 %; bound 90 %).
fn assert_default_row(name: &str, force_n: f64, deadband_fraction: f64) -> (SweepRow, SweepRow) {
    let (off, on) = rows(name);
    for r in [&off, &on] {
        assert_passive(r);
        assert_at_rest(r, 0.2);
    }
    assert_force_near(&off, force_n, 0.2);
    assert_force_near(&on, off.contact_force_mean_n, deadband_fraction);
    assert!(on.packet_reduction[0] >= 0.9, "{:?}", on.packet_reduction);
    assert!(on.packet_reduction[1] >= 0.9, "{:?}", on.packet_reduction);
    (off, on)
}

#[test]
fn at_500_ms_the_default_is_passive_at_rest_and_keeps_the_contact_force_with_a_tenth_of_the_packets(
) {
    // Measured 0.88 N (0.90 N undelayed, 0.35 N with the one-port scheme); the deadband
    // 0.90 N (+2 %; bound 10 %, the issue's).
    assert_default_row("500 ms", 0.88, 0.1);
}

#[test]
fn at_one_second_the_default_is_passive_at_rest_and_keeps_the_contact_force() {
    // Measured 0.86 N (one-port: 0.20 N); the deadband 0.88 N (+2 %; bound 10 %, the
    // issue's).
    let (off, on) = assert_default_row("1000 ms", 0.86, 0.1);
    // The firm hand of the simulated operator (300 N/m) feels what the rendering gives, where
    // the barely holding one (100 N/m in series) hides it: measured 0.93 N at 1 s against
    // 1.63 N undelayed. A contact model that let go on a state a round trip old (the arm a few
    // millimetres up as the slave's pool eased its press) gave 0.27 N; the bound sits between.
    for r in [&off, &on] {
        assert!(
            r.contact_force_firm_hand_n > 0.6,
            "deadband {}: the firm hand felt {} N",
            r.deadband,
            r.contact_force_firm_hand_n
        );
    }
}

/// The Analog-1-like trace's dropouts (1 s and 3 s during the contact hold) no longer end
/// the press: the master renders its contact model through them and the slave goes on with
/// the same press when the link is back, so the force is felt through the whole hold.
/// Measured 0.91 N without the deadband (0.15 N when a dropout ended the press) and 0.89 N
/// with it (0.16 N when a short hold mid-stroke re-captured the offsets above the table),
/// against 0.90 N undelayed: both within the 30 %.
#[test]
fn on_the_analog_1_like_trace_the_default_is_passive_at_rest_and_keeps_the_force() {
    let (off, on) = assert_default_row("Analog-1-like", 0.91, 0.3);
    let undelayed = rows("0 ms").0;
    for r in [&off, &on] {
        assert_force_near(r, undelayed.contact_force_mean_n, 0.3);
        // Engaged through the dropouts: 25.4 s and 23.5 s of the contact run's 30 (a press
        // that ended at the first dropout gave 7.6 s).
        assert!(r.slave_engaged_s[1] > 20.0, "{:?}", r.slave_engaged_s);
    }
}

/// At the slave's own books: what its port gave out net, plus what it granted the master,
/// never exceeds what the master had granted it by then (f32 rounding aside; bound 1 µJ).
/// Without the slave's limit (the target moved whatever it costs) the slave overspends in
/// the contact run (tried). The sweep's channel sum alone would not catch that: the master's
/// spring store covers it there.
#[test]
fn the_slave_never_spends_more_than_the_master_granted() {
    use teleop_lab::experiments::delay_sweep::{contact_scenario, free_scenario};
    use teleop_lab::harness;
    let link = sweep_links()
        .into_iter()
        .find(|l| l.rtt_ms == 500.0)
        .unwrap();
    for scheme in [SweepScheme::TwoPort, SweepScheme::Model] {
        for scenario in [
            free_scenario(scheme, &link.free),
            contact_scenario(scheme, &link.contact, 30.0),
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
}

/// After the press at 50 ms with the deadband, the arm comes back up to the command: measured
/// 0.0 mm from it from 2 s after the lift to the end of the run. The slave's pool, rounded an
/// ulp under zero by the press, had cut every later step of the target to nothing, and the
/// arm stayed 90 mm below the command for the remaining 35 s. Bound 1 mm (the arm at rest on
/// its target is within 0.1 mm).
#[test]
fn after_a_press_with_the_deadband_the_arm_comes_back_to_the_command() {
    use teleop_lab::experiments::delay_sweep::contact_scenario;
    use teleop_lab::harness::{self, LinkScenario};
    use teleop_lab::link_model::Impairment;
    let link = LinkScenario::symmetric(Impairment::delay(0.025, 0.0));
    let mut s = contact_scenario(SweepScheme::Model, &link, 30.0);
    s.deadband = teleop_protocol::deadband::DeadbandConfig {
        enabled: true,
        ..Default::default()
    };
    let run = harness::run(&s).expect("the run");
    let worst_m = run
        .states
        .iter()
        .filter(|(t, _)| *t as f64 * 1e-9 >= 27.0)
        .map(|(_, st)| f64::from(st.tracking_error_m))
        .fold(0.0, f64::max);
    assert!(
        worst_m < 1e-3,
        "the arm was {:.1} mm from the command in the last 3 s (slave drift {:.1} mm)",
        worst_m * 1e3,
        run.metrics.final_drift_m * 1e3
    );
}
