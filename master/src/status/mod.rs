//! The one-line live status and the event log, in two halves: the [`StatusObserver`] on the
//! servo's thread stores each tick's snapshot, totals, state age and events into the shared
//! block (`observer.rs`); the [`StatusReporter`], outside the real-time path, reads them.
//!
//! A thread (or the main thread) calls [`StatusReporter::poll`] a few times per second: it
//! drains the events the observer queued and logs them (`log.rs`: a change as one line, a
//! condition as its begin and its end with how long it lasted), and, when stderr is a
//! terminal, redraws one status line (mode, engagement, loop rate and period deviation, RTT
//! p50/p99, loss, force, tracking error). When stderr is not a terminal it stays quiet.

mod log;
mod observer;

pub use log::{EventLog, LogLine, LINES_PER_CONDITION};
pub use observer::StatusObserver;

use std::io::{IsTerminal, Write};
use std::sync::atomic::Ordering;
use std::sync::Arc;

use crate::net::NetStats;
use crate::shared::Shared;

/// Draws the status line and logs events.
#[derive(Debug)]
pub struct StatusReporter {
    shared: Arc<Shared>,
    net: Arc<NetStats>,
    tty: bool,
    last_ticks: u64,
    last_poll_ns: Option<u64>,
    drew: bool,
    log: EventLog,
    /// The targets' names, when there is more than one to switch between.
    targets: Vec<String>,
}

impl StatusReporter {
    /// A reporter; `force_quiet` suppresses the line even on a terminal.
    pub fn new(shared: Arc<Shared>, net: Arc<NetStats>, force_quiet: bool) -> StatusReporter {
        StatusReporter {
            shared,
            net,
            tty: !force_quiet && std::io::stderr().is_terminal(),
            last_ticks: 0,
            last_poll_ns: None,
            drew: false,
            log: EventLog::default(),
            targets: Vec::new(),
        }
    }

    /// Names the targets (`robot/arm`, in the configuration's order): with more than one,
    /// the line says which arm is driven and the latest switch's ready time.
    pub fn with_targets(mut self, targets: Vec<String>) -> StatusReporter {
        self.targets = targets;
        self
    }

    /// `arm r0/left (ready 8.4 ms)` or `no arm`, when there are targets to switch between.
    fn pairing(&self) -> String {
        if self.targets.len() < 2 {
            return String::new();
        }
        let paired = self.net.paired_target.load(Ordering::Acquire) as usize;
        let ready_ns = self.net.last_ready_ns.load(Ordering::Relaxed);
        match paired.checked_sub(1).and_then(|i| self.targets.get(i)) {
            Some(name) if ready_ns > 0 => {
                format!(" | arm {name} (ready {:.1} ms)", ready_ns as f64 * 1e-6)
            }
            Some(name) => format!(" | arm {name}"),
            None => " | no arm".to_string(),
        }
    }

    /// The program is stopping (a signal, the end of its time): what the slave does next
    /// (it leaves Engaged, its states stop) follows from that and is logged at `info`, not
    /// as a warning. A terminal's Ctrl-C reaches both programs of a demo at once.
    pub fn stopping(&mut self) {
        self.log.stopping();
    }

    /// Logs pending events and redraws the line (call every ~250 ms).
    pub fn poll(&mut self, now_ns: u64) {
        for line in self.log.drain(&self.shared.events) {
            line.emit();
        }
        if self.tty {
            let line = self.line(now_ns);
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K{line}");
            let _ = err.flush();
            self.drew = true;
        }
    }

    /// The status line now.
    pub fn line(&mut self, now_ns: u64) -> String {
        let loop_summary = self.shared.loop_stats.summary();
        let rate = match self.last_poll_ns {
            Some(t) if now_ns > t => {
                (loop_summary.ticks - self.last_ticks) as f64 / ((now_ns - t) as f64 * 1e-9)
            }
            _ => 0.0,
        };
        self.last_ticks = loop_summary.ticks;
        self.last_poll_ns = Some(now_ns);
        let rtt = self.net.rtt.summary();
        let (engagement, force, err_mm, epoch) = match self.shared.telemetry.load() {
            Some(r) => (
                r.telemetry.engagement.as_str(),
                nalgebra::Vector3::from(r.force_n).norm(),
                self.shared
                    .state
                    .load()
                    .map_or(f64::NAN, |s| f64::from(s.msg.tracking_error_m) * 1e3),
                r.telemetry.engage_epoch,
            ),
            None => ("starting", 0.0, f64::NAN, 0),
        };
        let slave = self.shared.state.load().map_or("none".to_string(), |s| {
            format!("{:?}", s.msg.mode).to_lowercase()
        });
        // Passivity observer: energy the port absorbed, and the damping injected when active.
        let passivity = self.shared.telemetry.load().map_or(String::new(), |r| {
            let t = r.telemetry;
            let active = if t.passivity_active { "ACTIVE" } else { "idle" };
            format!(
                " | passivity {active} E {:.1} mJ inj {:.2} N s/m",
                t.observed_energy_j * 1e3,
                t.injected_damping_n_s_per_m
            )
        });
        let pairing = self.pairing();
        format!(
            "{engagement} (epoch {epoch}){pairing} | slave {slave} | loop {rate:.0} Hz, dev p99 {:.0} µs | rtt p50 {:.2} ms p99 {:.2} ms | loss {:.2} % | force {force:.2} N | err {err_mm:.1} mm{passivity}",
            loop_summary.period_deviation.us().p99_us,
            rtt.us().p50_us / 1e3,
            rtt.us().p99_us / 1e3,
            self.net.loss_ratio() * 100.0,
        )
    }

    /// Ends the line (call before printing anything else).
    pub fn finish(&mut self) {
        if self.drew {
            eprintln!();
            self.drew = false;
        }
    }
}
