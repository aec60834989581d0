//! The references each measured row is read against: what the impairment model alone gives
//! (the round trip of the probes, the age of the command the slave acts on), sampled with
//! the same traffic as the real run, and experiment A's error on the deterministic harness
//! with the same impairment.

use crate::harness::{self, ArmBackend, LinkScenario, Scenario};
use crate::link_model::{Fate, Impairer, Impairment, LossModel};

/// The round trip the emulator alone should give the probes: the same impairment model,
/// sampled without loss, with the traffic the real run carries. Jitter without reordering
/// makes a packet wait for the one ahead of it, so the extra packets on a path delay the
/// probes too: forward, the probes (1 ms apart); backward, each reply leaves when its probe
/// arrives, interleaved with the slave's states (`slave_rate_hz`, about 150 bytes).
pub(super) fn emulated_rtt_ms(imp: &Impairment, slave_rate_hz: f64) -> anyhow::Result<[f64; 3]> {
    const PROBES: u64 = 20_000;
    let no_loss = Impairment {
        loss: LossModel::None,
        blackouts: Vec::new(),
        ..imp.clone()
    };
    let mut fwd = Impairer::new(no_loss.clone(), 11, 0)?;
    let mut back = Impairer::new(no_loss, 12, 0)?;
    // Forward arrivals, in order (FIFO, or sorted when jitter may reorder).
    let mut arrivals: Vec<(u64, u64)> = (0..PROBES)
        .filter_map(|i| {
            let t = i * 1_000_000;
            match fwd.decide(t, 30) {
                Fate::Deliver { at_ns, .. } => Some((at_ns, t)),
                _ => None,
            }
        })
        .collect();
    arrivals.sort_unstable();
    let state_period_ns = (1e9 / slave_rate_hz.max(1.0)) as u64;
    let mut next_state_ns = 0u64;
    let mut rtts = Vec::with_capacity(arrivals.len());
    for (arrive_ns, sent_ns) in arrivals {
        while next_state_ns < arrive_ns {
            let _ = back.decide(next_state_ns, 150);
            next_state_ns += state_period_ns;
        }
        if let Fate::Deliver { at_ns, .. } = back.decide(arrive_ns, 30) {
            rtts.push((at_ns - sent_ns) as f64 * 1e-6);
        }
    }
    rtts.sort_by(f64::total_cmp);
    let q = |p: f64| rtts[((rtts.len() - 1) as f64 * p).round() as usize];
    Ok([q(0.5), q(0.99), q(0.999)])
}

/// The command age the emulator alone gives: commands at `command_rate_hz` through the
/// forward impairment (loss included, blackouts not: the slave holds through those and the
/// age is not counted), read by a slave ticking at `slave_rate_hz`, which acts on the newest
/// command that has arrived. p50 / p99 / max, ms. A lost command leaves the previous one in
/// force a period longer, and jitter without reordering bunches arrivals behind a late one;
/// both age commands without any queue, which is why the measured age is compared with this
/// as well as with the simple bound.
pub(super) fn emulated_command_age_ms(
    imp: &Impairment,
    command_rate_hz: f64,
    slave_rate_hz: f64,
) -> anyhow::Result<[f64; 3]> {
    const SECONDS: u64 = 20;
    let no_blackout = Impairment {
        blackouts: Vec::new(),
        ..imp.clone()
    };
    let mut fwd = Impairer::new(no_blackout, 21, 0)?;
    let cmd_period_ns = (1e9 / command_rate_hz.max(1.0)) as u64;
    // The two programs' clocks are independent: the slave's ticks drift through every phase
    // of the master's (here by 1e-4 of a period per tick, twice over the run).
    let nominal_tick_ns = (1e9 / slave_rate_hz.max(1.0)) as u64;
    let tick_ns = nominal_tick_ns + nominal_tick_ns / 10_000;
    let mut arrivals: Vec<(u64, u64)> = (0..SECONDS * 1_000_000_000 / cmd_period_ns)
        .filter_map(|i| {
            let t = i * cmd_period_ns;
            match fwd.decide(t, 120) {
                Fate::Deliver { at_ns, .. } => Some((at_ns, t)),
                _ => None,
            }
        })
        .collect();
    arrivals.sort_unstable();
    let mut ages = Vec::new();
    let mut next = 0;
    let mut newest_sent: Option<u64> = None;
    let mut tick = tick_ns * 37 / 100 + 1_000_000_000;
    while tick < SECONDS * 1_000_000_000 {
        while next < arrivals.len() && arrivals[next].0 <= tick {
            newest_sent = newest_sent.max(Some(arrivals[next].1));
            next += 1;
        }
        if let Some(sent) = newest_sent {
            ages.push((tick - sent) as f64 * 1e-6);
        }
        tick += tick_ns;
    }
    anyhow::ensure!(!ages.is_empty(), "no command arrived in the emulated run");
    ages.sort_by(f64::total_cmp);
    let q = |p: f64| ages[((ages.len() - 1) as f64 * p).round() as usize];
    Ok([q(0.5), q(0.99), q(1.0)])
}

/// Experiment A on the harness (physics arm, virtual link) with `imp` both ways: max and
/// RMS error, mm.
pub(super) fn tracking(imp: &Impairment) -> anyhow::Result<[f64; 2]> {
    let r = harness::run(&Scenario {
        arm: ArmBackend::Physics,
        link: LinkScenario::symmetric(imp.clone()),
        ..Scenario::default()
    })?;
    Ok([r.metrics.max_error_m * 1e3, r.metrics.rms_error_m * 1e3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_emulated_command_age_is_the_delay_plus_the_tick_wait_and_loss_adds_periods() {
        // A plain 10 ms delay: every age is within one tick above it, the wait for the tick
        // spread over the whole period.
        let plain =
            emulated_command_age_ms(&Impairment::delay(0.010, 0.0), 1000.0, 1000.0).unwrap();
        assert!((plain[0] - 10.5).abs() < 0.1, "{plain:?}");
        assert!(plain[1] > 10.95 && plain[2] < 11.0 + 1e-9, "{plain:?}");
        // Jitter without reordering bunches arrivals: the age reaches delay + jitter + a
        // period or so, never more than the bound plus a period.
        let jitter =
            emulated_command_age_ms(&Impairment::delay(0.010, 0.001), 1000.0, 1000.0).unwrap();
        assert!(
            jitter[2] > plain[2] && jitter[2] <= 13.0 + 1e-9,
            "{jitter:?}"
        );
        // 10 % loss: runs of lost commands push the tail past the bound, with no queue.
        let lossy = emulated_command_age_ms(
            &Impairment {
                loss: LossModel::Random { probability: 0.1 },
                ..Impairment::delay(0.010, 0.0)
            },
            1000.0,
            1000.0,
        )
        .unwrap();
        assert!(lossy[2] > 12.0, "{lossy:?}");
        assert!((lossy[0] - plain[0]).abs() < 1.0, "{lossy:?} vs {plain:?}");
    }
}
