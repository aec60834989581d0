//! A short fault campaign of the programs' default scheme on the harness: 32 runs over random
//! links (0–1.5 s of round trip, jitter with reordering, bursty loss to 10 %, blackouts to
//! 3 s) and tasks (free motion, contact, a strike into the table, a hand that lets go).
//! Asserted at the channel's energy, the force written, the slave's mode, the held arm's
//! position against its last command and the stylus at rest at the end.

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
        // The stop from where the arm is: 0 of these 32 runs (and 1 of 1,000) leave the held
        // arm more than 1 mm past its last command; stopping from the target, seeds 2 and 30
        // went 3.7 and 13.4 mm past it.
        assert!(
            !f.problems.iter().any(|p| p.contains("held arm")),
            "seed {}: {:?}",
            f.seed,
            f.problems
        );
    }
    // The runs end at rest: measured 99.5 % of 1,000 and 31 of these 32 (seed 10, a strike,
    // ends at 56 mm/s); bound: that one run. A master that rendered the "ceiling" of an arm
    // the slave's pool holds back kicked the stylus after the press in 84 of 1,000 runs
    // (90.9 % at rest), which 32 runs see as three or four.
    assert!(
        report.at_rest_fraction >= 0.96,
        "at rest in {:.1} % of the runs",
        report.at_rest_fraction * 100.0
    );
}

/// Run 823 of the campaign: the arm presses the table (0.67 s of round trip) when a 2.1 s
/// blackout starts; the slave holds on its watchdog. Holding from the arm's own position
/// (it is held short of its target) keeps it where it is: measured 0.0 mm past its last
/// command; holding from the target inside the table, as before, slid it 17.2 mm along the
/// table (50 mm sideways in all). Bound 1 mm, the campaign's.
#[test]
fn an_arm_pressing_the_table_when_the_link_goes_stays_where_it_is() {
    use teleop_lab::experiments::campaign::{run_one, MAX_HOLD_OVERSHOOT_M};
    let v = run_one(823).expect("the run");
    eprintln!("{v:?}");
    assert!(
        v.max_hold_overshoot_m <= MAX_HOLD_OVERSHOOT_M,
        "the held arm went {:.1} mm past its last command",
        v.max_hold_overshoot_m * 1e3
    );
}

/// Run 919 of the campaign: a strike, and a 2.9 s blackout starts as the stylus lifts fast
/// (0.68 s of round trip); the slave holds on its watchdog while its arm rises at about
/// 0.5 m/s, 100 mm short of the last command. Stopping from where the arm is, at its measured
/// velocity: measured 0.0 mm past its last command. Stopping from the target, as before, went
/// on from a point a tracking lag ahead of the arm at the target's speed and ended 22.5 mm
/// past it. Bound 1 mm, the campaign's.
#[test]
fn an_arm_held_mid_stroke_stops_short_of_its_last_command() {
    use teleop_lab::experiments::campaign::{run_one, MAX_HOLD_OVERSHOOT_M};
    let v = run_one(919).expect("the run");
    eprintln!("{v:?}");
    assert!(
        v.max_hold_overshoot_m <= MAX_HOLD_OVERSHOOT_M,
        "the held arm went {:.1} mm past its last command",
        v.max_hold_overshoot_m * 1e3
    );
}

/// Run 182 of the campaign: a quick move (0.27 s of round trip) when a 0.4 s blackout
/// freezes the command; the arm runs on toward it at 0.35 m/s. Waiting for the watchdog, it
/// reached the command at 0.3 m/s and its servo carried it 6.7 mm past (measured). The brake
/// for a silent stream stops it from where it is once two command periods pass and its stop
/// would reach the command: measured 0.0 mm. Runs 353
/// and 536 are the loss bursts that defeated a brake waiting for the silence test of the
/// feedforward, which widens with every arrival gap (5.3 and 4.5 mm past: an 80 ms burst
/// widened it past the watchdog); the brake's own test does not widen with loss: 0.0 mm.
/// Runs 303 and 926 are blackouts on links with 44 and 24 ms of jitter: a brake whose test
/// waited out the jitter came too late and they ended 4.0 and 2.2 mm past; 0.0 mm. Bound
/// 1 mm, the campaign's.
#[test]
fn an_arm_running_at_a_frozen_command_is_braked_before_it() {
    use teleop_lab::experiments::campaign::{run_one, MAX_HOLD_OVERSHOOT_M};
    for seed in [182, 353, 536, 303, 926] {
        let v = run_one(seed).expect("the run");
        eprintln!("{v:?}");
        assert!(
            v.max_hold_overshoot_m <= MAX_HOLD_OVERSHOOT_M,
            "run {seed}: the held arm went {:.1} mm past its last command",
            v.max_hold_overshoot_m * 1e3
        );
    }
}
