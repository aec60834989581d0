//! A short fault campaign of the programs' default scheme on the harness: 32 runs over random
//! links (0–1.5 s of round trip, jitter with reordering, bursty loss to 10 %, blackouts to
//! 3 s) and tasks (free motion, contact, a strike into the table, a hand that lets go).
//! Asserted at the channel's energy, the force written and the slave's mode; what the
//! campaign still finds (an arm that goes past its last command while held, a stylus not yet
//! at rest) is reported, with the seeds that replay it.

use teleop_lab::experiments::campaign::{describe_campaign, run_campaign};

#[test]
fn a_campaign_of_32_runs_has_no_passivity_violation_no_force_jump_and_no_fault() {
    let report = run_campaign(32, 1, 2).expect("the campaign runs");
    eprint!("{}", describe_campaign(&report));
    // The pools: measured 0 violations in 200 runs (seeds 1–200).
    assert_eq!(report.passivity_violations, 0);
    for f in &report.failures {
        // The force-rate guard: 0 jumps over 0.5 N in one tick in 200 runs (before it, 40
        // runs had jumps of up to 2.8 N when a surface was found late or the link returned).
        assert!(
            !f.problems.iter().any(|p| p.contains("force jump")),
            "seed {}: {:?}",
            f.seed,
            f.problems
        );
        assert_eq!(f.faults, 0, "seed {}: {:?}", f.seed, f.problems);
    }
    // Most runs end at rest (measured 96.5 % of 200; bound 85 % over these 32).
    assert!(
        report.at_rest_fraction >= 0.85,
        "at rest in {:.1} % of the runs",
        report.at_rest_fraction * 100.0
    );
}
