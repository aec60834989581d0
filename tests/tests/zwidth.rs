//! Issue 16's Z-width on the deterministic harness: the envelope `teleop-lab experiment
//! zwidth` draws is where the chain really changes from stable to not. At 50 ms of round trip
//! and no damping the bisection put the stiffest stable wall at K_f = 15.4 N/m (63 N/m at the
//! stylus); here a strike at half of it must be stable and one at twice it must not, and
//! 2 N·s/m of damping must hold a wall ten times as stiff (the envelope's rise with damping;
//! measured 398 N/m at 2 N·s/m).

use teleop_lab::experiments::zwidth::{run_strike, PASSIVE_TOLERANCE_J};

/// The boundary the experiment found at 50 ms, no damping, N/m (`K_f`).
const K_F_MAX_50_MS_N_PER_M: f64 = 15.4;

#[test]
fn issue_16_the_zwidth_boundary_separates_a_stable_wall_from_an_active_one() {
    // Half the boundary: passive (measured −1 µJ given out) and at rest.
    let below = run_strike(50.0, 0.0, 0.5 * K_F_MAX_50_MS_N_PER_M).expect("the strike runs");
    eprintln!("half: {below:?}");
    assert!(below.stable(), "{below:?}");
    // Twice the boundary: the chain turns active (measured 0.59 J given out, the stylus
    // oscillating at up to 0.69 m/s in every tick of the rest window), so both criteria
    // fail, not only one; the bounds sit at ten times the tolerance and half the window.
    let above = run_strike(50.0, 0.0, 2.0 * K_F_MAX_50_MS_N_PER_M).expect("the strike runs");
    eprintln!("twice: {above:?}");
    assert!(!above.stable(), "{above:?}");
    assert!(
        above.min_port_energy_j < -10.0 * PASSIVE_TOLERANCE_J,
        "gave out only {} J",
        -above.min_port_energy_j
    );
    assert!(above.final_moving_fraction > 0.5, "{above:?}");
    // Damping widens the envelope: ten times the undamped boundary is stable at 2 N·s/m.
    let damped = run_strike(50.0, 2.0, 10.0 * K_F_MAX_50_MS_N_PER_M).expect("the strike runs");
    eprintln!("damped: {damped:?}");
    assert!(damped.stable(), "{damped:?}");
}
