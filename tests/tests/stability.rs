//! Delay stability of the force feedback, on the deterministic harness with the hand model.
//!
//! The operator moves the stylus 40 mm in 0.4 s and then holds still with a barely holding
//! grip, at 0, 50, 100 and 200 ms of round trip. Plain eq. 10 (the `current` variant: a
//! spring to where the slave is, which the delay turns into an energy source) keeps the
//! stylus moving; the master's rendering (damping scheduled from the measured round trip,
//! and the time-domain passivity controller) lets it come to rest in bounded time, with the
//! observer's energy never negative at the end.

use teleop_lab::harness::run;
use teleop_lab::harness::stability::{
    drag_report, hold_report, hold_scenario, DragReport, HoldCriteria, HoldReport, Rendering,
};

const RTTS_S: [f64; 4] = [0.0, 0.05, 0.1, 0.2];

/// Ours must be at rest within this time of the hand stopping, per round trip of `RTTS_S`, s:
/// twice the measured 0.69, 0.58, 0.60 and 0.86 s (the harness is deterministic; the margin
/// is for changes of the controller, not for noise).
const SETTLE_BOUNDS_S: [f64; 4] = [1.4, 1.2, 1.2, 1.75];

/// The price of passivity, per round trip of `RTTS_S`: the drag felt over the fast half of
/// the move, N. Twice the measured 1.30, 1.64, 1.44 and 1.08 N (docs/force-feedback.md, the
/// stability experiment): more drag than that is a loss of transparency.
const DRAG_BOUNDS_N: [f64; 4] = [2.6, 3.3, 2.9, 2.2];

/// Plain eq. 10 "still moving": the stylus exceeds this speed in the last second of a 6 s
/// hold, four times the rest speed, s.
const STILL_MOVING_M_S: f64 = 0.02;

fn hold(rtt_s: f64, rendering: Rendering) -> HoldReport {
    hold_and_drag(rtt_s, rendering).0
}

fn hold_and_drag(rtt_s: f64, rendering: Rendering) -> (HoldReport, DragReport) {
    let s = hold_scenario(rtt_s, rendering);
    let r = run(&s).expect("harness run");
    // The slave stays engaged throughout (a faulted slave renders no force, and a stylus at
    // rest would prove nothing).
    assert!(
        r.metrics.engaged_s >= s.duration_s - s.move_hold.start_s,
        "{}: the slave was engaged only {} s",
        s.name,
        r.metrics.engaged_s
    );
    let c = HoldCriteria::default();
    let h = hold_report(&r, &s.move_hold, &c);
    let d = drag_report(&r, &s.move_hold, &c);
    eprintln!(
        "{:>4.0} ms RTT, {}: settling {}, last second peak {:.1} mm/s, excursion {:.2} mm, \
         observer energy end {:.2} mJ (min {:.2}), exact port energy end {:.2} mJ, \
         drag {:.2} N ({:.1} N s/m) at a peak speed of {:.3} m/s",
        rtt_s * 1e3,
        rendering.as_str(),
        h.settling_time_s
            .map_or("never".to_string(), |t| format!("{t:.3} s")),
        h.final_peak_speed_m_s * 1e3,
        h.final_excursion_m * 1e3,
        h.final_observed_energy_j * 1e3,
        h.min_observed_energy_j * 1e3,
        h.final_port_energy_j * 1e3,
        d.mean_drag_n,
        d.drag_n_s_per_m,
        d.peak_speed_m_s,
    );
    (h, d)
}

#[test]
fn plain_eq10_keeps_the_stylus_moving_after_the_hand_stops() {
    for rtt in RTTS_S {
        let h = hold(rtt, Rendering::Plain);
        assert_eq!(
            h.settling_time_s, None,
            "{rtt} s RTT: plain eq. 10 came to rest ({h:?})"
        );
        assert!(
            h.final_peak_speed_m_s > STILL_MOVING_M_S,
            "{rtt} s RTT: plain eq. 10 moves at only {} m/s in the last second",
            h.final_peak_speed_m_s
        );
    }
}

#[test]
fn our_rendering_comes_to_rest_and_stays_passive() {
    let mut table = String::new();
    for ((rtt, bound_s), drag_bound_n) in RTTS_S.into_iter().zip(SETTLE_BOUNDS_S).zip(DRAG_BOUNDS_N)
    {
        let (h, d) = hold_and_drag(rtt, Rendering::Passive);
        assert!(
            d.mean_drag_n <= drag_bound_n,
            "{rtt} s RTT: drag {:.2} N",
            d.mean_drag_n
        );
        let settle = h
            .settling_time_s
            .unwrap_or_else(|| panic!("{rtt} s RTT: still moving at the end ({h:?})"));
        assert!(
            settle <= bound_s,
            "{rtt} s RTT: settled only after {settle} s"
        );
        assert!(h.final_peak_speed_m_s < h.rest_speed_m_s);
        // The observer ends with its initial credit (10 mJ) untouched: measured 10.00 mJ at
        // every delay, min 9.78 mJ; plain eq. 10 ends at -0.3 to -550 mJ with delay. The
        // bound is half the credit. The exact port energy ends at 37.6-51.2 mJ (the push puts
        // energy in); the bound is half the lowest of these, where plain eq. 10 ends at
        // -79 mJ (200 ms) and -1629 mJ (50 ms).
        assert!(
            h.final_observed_energy_j >= 0.005,
            "{rtt} s RTT: observer ends at {} J",
            h.final_observed_energy_j
        );
        assert!(h.final_port_energy_j >= 0.018, "{h:?}");
        table.push_str(&format!("| {:.0} ms | {:.3} s |\n", rtt * 1e3, settle));
    }
    eprintln!("| RTT | settling time (ours) |\n|---|---|\n{table}");
}

/// The `echoed` variant, as the master runs it by default: on a LAN it renders echoed, and a
/// light grip comes to rest; over a long round trip, where echoed alone keeps a barely held
/// stylus moving, the master suspends it (renders `current`) and the stylus comes to rest.
#[test]
fn the_echoed_variant_settles_on_a_lan_and_is_suspended_over_long_links() {
    use teleop_lab::harness::{DesiredName, HandScenario, Scenario};
    let echoed = |rtt_s: f64, hand: HandScenario, echoed_max_rtt_ms: f64| {
        let s = Scenario {
            desired: DesiredName::Echoed,
            echoed_max_rtt_ms,
            hand,
            ..hold_scenario(rtt_s, Rendering::Passive)
        };
        let r = run(&s).expect("harness run");
        assert!(r.metrics.engaged_s >= s.duration_s - s.move_hold.start_s);
        let h = hold_report(&r, &s.move_hold, &HoldCriteria::default());
        eprintln!(
            "echoed, {:.0} ms RTT, limit {echoed_max_rtt_ms} ms: settling {:?}, last second \
             peak {:.1} mm/s, observer energy end {:.2} mJ",
            rtt_s * 1e3,
            h.settling_time_s,
            h.final_peak_speed_m_s * 1e3,
            h.final_observed_energy_j * 1e3
        );
        h
    };
    let limit_ms = Scenario::default().echoed_max_rtt_ms;
    assert_eq!(limit_ms, 5.0, "the master's default");
    // A LAN (2 ms, below the limit): echoed renders, and a light grip comes to rest (measured
    // 0.69 s; the bound is twice that).
    let lan = echoed(0.002, HandScenario::light(), limit_ms);
    assert!(lan.settling_time_s.is_some_and(|t| t <= 1.4), "{lan:?}");
    // Its observer ends at the 10 mJ credit (measured 10.00 mJ), as `current`'s does.
    assert!(lan.final_observed_energy_j >= 0.005, "{lan:?}");
    // 100 ms with a barely holding grip: echoed alone keeps moving; suspended, the stylus
    // comes to rest (measured 0.60 s, as with `current`; the bound is twice that) and the
    // observer's energy ends positive.
    let alone = echoed(0.1, HandScenario::barely_holding(), 0.0);
    assert!(alone.final_peak_speed_m_s > STILL_MOVING_M_S, "{alone:?}");
    let suspended = echoed(0.1, HandScenario::barely_holding(), limit_ms);
    assert!(
        suspended.settling_time_s.is_some_and(|t| t <= 1.2),
        "{suspended:?}"
    );
    assert!(suspended.final_observed_energy_j >= 0.005, "{suspended:?}");
}
