//! The master's port of the two-port controller, from outside: the pool's leak
//! (`force.passivity.pool_time_constant_s`), which keeps energy the channel stored long ago
//! from feeding an oscillation later. The slave's port has the same test
//! (`the_pool_leaks_at_its_time_constant` in `slave/src/control/passivity.rs`).

use nalgebra::Vector3;
use teleop_master::control::{MasterPort, PortSettings};

const DT_S: f64 = 1e-3;

fn settings(pool_time_constant_s: f64) -> PortSettings {
    PortSettings {
        stiffness_n_per_m: 200.0,
        // No harvest and an infinite reserve: nothing enters the pool but the grant, and
        // nothing leaves it as a grant back to the slave; only the leak can change it.
        harvest_n_s_per_m: 0.0,
        reserve_j: f64::INFINITY,
        pool_time_constant_s,
        max_force_n: 3.0,
    }
}

/// A port granted `granted_j` by the slave, then `ticks` ticks of a still stylus asking for
/// no force: what is left in its pool.
fn pool_after(granted_j: f64, ticks: usize, s: &PortSettings) -> f64 {
    let mut port = MasterPort::default();
    port.observe_peer_input(granted_j);
    for _ in 0..ticks {
        port.step(&Vector3::zeros(), &Vector3::zeros(), DT_S, s);
        port.account(&Vector3::zeros());
    }
    port.pool_j()
}

#[test]
fn the_masters_pool_leaks_at_its_time_constant() {
    // Granted 10 mJ with nothing to spend it on: after one time constant (0.5 s, 500 ticks)
    // e⁻¹ of it is left, after three e⁻³. The leak is exact (a factor e^(−dt/τ) per tick),
    // so the bound is rounding, not a margin.
    let s = settings(0.5);
    for (ticks, left) in [(500, (-1.0f64).exp()), (1500, (-3.0f64).exp())] {
        let pool = pool_after(0.01, ticks, &s);
        assert!(
            (pool - 0.01 * left).abs() < 1e-12,
            "after {ticks} ticks: {pool} J, expected {} J",
            0.01 * left
        );
    }
}

#[test]
fn without_a_time_constant_the_masters_pool_keeps_what_it_was_granted() {
    // 0 (and an infinite time constant) mean no leak: the grant is all there after 2 s.
    for tau in [0.0, f64::INFINITY] {
        let pool = pool_after(0.01, 2000, &settings(tau));
        assert_eq!(pool, 0.01, "time constant {tau}");
    }
}

#[test]
fn the_default_time_constant_lets_a_grant_go_within_seconds() {
    // The default (5 s, as `default_config.toml` ships it): 10 mJ granted and unspent is down to
    // e⁻¹ after 5 s, so it cannot feed a force long after the contact that stored it.
    let tau = teleop_master::control::PassivityConfig::default().pool_time_constant_s;
    assert_eq!(tau, 5.0);
    let pool = pool_after(0.01, 5000, &settings(tau));
    assert!(
        (pool - 0.01 * (-1.0f64).exp()).abs() < 1e-12,
        "after 5 s: {pool} J"
    );
}
