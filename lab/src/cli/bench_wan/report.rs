//! The report of `bench wan`: one Markdown table line per row, as each row ends and in the
//! table printed (and optionally written) at the end.

use super::rows::WanRow;

/// One row as a line of the Markdown table.
pub(super) fn row_line(r: &WanRow) -> String {
    let session = r
        .session
        .as_ref()
        .map_or("no session | — | — | — | — | — | —".into(), |x| {
            format!(
                "{:.1} / {:.1} / {:.1} | {:.1} / {:.1} / {:.1} (≤ {:.1}) | {} | {:.1} / {:.1} | {:.0} / {:.0} | {:.1} | {:.1} / {:.1}",
                x.command_age_ms[0],
                x.command_age_ms[1],
                x.command_age_ms[2],
                x.command_age_emulated_ms[0],
                x.command_age_emulated_ms[1],
                x.command_age_emulated_ms[2],
                x.command_age_bound_ms,
                x.slave_tick_max_ms
                    .map_or("—".into(), |t| format!("{t:.1}")),
                x.state_age_ms[0],
                x.state_age_ms[1],
                x.packets_per_s_m2s,
                x.packets_per_s_s2m,
                x.engaged_s,
                x.tracking_mm[0],
                x.tracking_mm[1],
            ) + &x
                .slave_fault
                .as_ref()
                .map_or(String::new(), |f| format!(", slave fault {f}"))
        });
    format!(
        "| {} | {} | {:.2} / {:.2} / {:.2} / {:.1} | {:.2} / {:.2} | {:+.2} / {:+.2} | {:.2} % / {:.2} % | {} | {} |",
        r.scenario,
        r.transport,
        r.rtt_ms[0],
        r.rtt_ms[1],
        r.rtt_ms[2],
        r.rtt_ms[3],
        r.emulated_rtt_ms[0],
        r.emulated_rtt_ms[1],
        r.overhead_ms[0],
        r.overhead_ms[1],
        r.loss_seen * 100.0,
        r.loss_configured * 100.0,
        r.tracking_mm
            .map_or("—".into(), |t| format!("{:.1} / {:.1}", t[0], t[1])),
        session,
    )
}

/// The whole table with its explanation, for probes at `rate_hz` for `seconds` per row.
pub(super) fn markdown(rows: &[WanRow], rate_hz: f64, seconds: f64) -> String {
    let mut s = format!(
        "Probes at {} Hz for {} s per row, through the user-space emulator (both directions impaired); \
         then a real master runs experiment A through the same path (ages through its clock-offset \
         estimate; the emulated command age is the impairment model's own, with loss and bunching \
         and no queue; the bound is one-way delay + jitter + 2 command periods).\n\n\
         | scenario | transport | RTT p50 / p99 / p99.9 / max (ms) | emulated p50 / p99 (ms) | overhead p50 / p99 (ms) | loss seen / configured | harness exp. A max / RMS (mm) | command age at slave p50 / p99 / max (ms) | emulated p50 / p99 / max (bound) (ms) | slave's longest tick (ms) | state age at render p50 / p99 (ms) | packets/s master→slave / slave→master | real exp. A engaged (s) | real exp. A slave tracking max / RMS (mm) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        rate_hz, seconds
    );
    for r in rows {
        s.push_str(&row_line(r));
        s.push('\n');
    }
    s
}
