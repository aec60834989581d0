//! Link statistics from the timestamps the messages carry.
//!
//! Each [`State`] (and each [`ProbeReply`]) closes an NTP-style exchange of four timestamps:
//! `t1` the master sent the command (master clock, echoed back), `t2` the slave received it
//! and `t3` the slave sent its answer (slave clock), `t4` the master received the answer
//! (master clock). From them, with clocks never assumed equal:
//!
//! - **RTT** = `t4 − t1` (counted once per echoed command: later states echoing the same
//!   command include the wait for the next one), and its **network part** `(t4 − t1) − (t3 − t2)`
//!   (the slave's hold time removed);
//! - **clock offset** θ = `((t2 − t1) + (t3 − t4)) / 2` (slave clock minus master clock), kept
//!   as the offset of the lowest-delay exchange among the last [`OFFSET_FILTER_LEN`] (NTP's
//!   clock filter: the fastest exchange is the most symmetric);
//! - **one-way estimates** forward `t2 − t1 − θ` and backward `t4 − t3 + θ`, with the filtered θ;
//! - **jitter**: RFC 3550's interarrival jitter of the answers (the change of `t4 − t3` from
//!   one answer to the next, smoothed by 1/16), with every change in a histogram;
//! - **loss, reordering, duplicates** from the answers' sequence numbers ([`sequence`]);
//! - **state age** at each force render, recorded by the master's loop shell.
//!
//! Everything goes into HDR histograms (nanoseconds, 3 significant digits, up to 60 s) and is
//! summarised as p50/p90/p99/p99.9/max, as JSON or as one status line.
//!
//! This module is the one link-statistics stack of the workspace. [`LinkStats`] is owned by
//! one task (the probe benchmark); what a real-time thread writes while others read lives in
//! the lock-free submodules: [`atomic`] (bucketed histograms and loop timing, written by a
//! real-time tick: the master's haptic loop and the slave's control loop), [`clock_offset`]
//! (the offset estimate the network side writes and the haptic tick reads) and [`sequence`]
//! (the counts of a stream's sequence numbers, kept from zenoh's callbacks by the master for
//! the states and by the slave for the commands, and by [`LinkStats`] for the answers). All
//! the histograms summarise into one [`HistogramSummary`].

pub mod atomic;
pub mod clock_offset;
pub mod sequence;

pub use sequence::{SeqEvent, SequenceCounter, SessionSequenceFilter};

use crate::slave_to_master::{ProbeReply, State};
use hdrhistogram::Histogram;
use serde::Serialize;

/// Exchanges the clock filter chooses from.
pub const OFFSET_FILTER_LEN: usize = 8;
/// Largest value a histogram holds, nanoseconds (larger values are clamped).
pub const HISTOGRAM_MAX_NS: u64 = 60_000_000_000;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, 3).expect("constant histogram bounds are valid")
}

/// p50/p90/p99/p99.9/max of one distribution, nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct HistogramSummary {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample.
    pub min_ns: i64,
    /// Median.
    pub p50_ns: i64,
    /// 90th percentile.
    pub p90_ns: i64,
    /// 99th percentile.
    pub p99_ns: i64,
    /// 99.9th percentile.
    pub p999_ns: i64,
    /// Largest sample.
    pub max_ns: i64,
    /// Mean.
    pub mean_ns: f64,
}

impl HistogramSummary {
    /// The same summary in microseconds, for reports and status lines that speak µs.
    pub fn us(&self) -> SummaryUs {
        let us = |ns: i64| ns as f64 * 1e-3;
        SummaryUs {
            count: self.count,
            min_us: us(self.min_ns),
            p50_us: us(self.p50_ns),
            p90_us: us(self.p90_ns),
            p99_us: us(self.p99_ns),
            p999_us: us(self.p999_ns),
            max_us: us(self.max_ns),
            mean_us: self.mean_ns * 1e-3,
        }
    }
}

/// A [`HistogramSummary`] in microseconds: the units of the master's end-of-run summary
/// (`rtt.p50_us`, `loop_timing.period_deviation.p99_us`, …), which the lab's reports read.
/// A view, not a second statistic: it comes only from [`HistogramSummary::us`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SummaryUs {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample, µs.
    pub min_us: f64,
    /// Median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest sample, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

/// Serialises a [`HistogramSummary`] as its [`SummaryUs`] (`#[serde(serialize_with = …)]`).
pub fn serialize_us<S: serde::Serializer>(
    h: &HistogramSummary,
    serializer: S,
) -> Result<S::Ok, S::Error> {
    h.us().serialize(serializer)
}

/// Summarises an unsigned histogram.
pub fn summarize(h: &Histogram<u64>) -> HistogramSummary {
    if h.is_empty() {
        return HistogramSummary::default();
    }
    let at = |q: f64| h.value_at_quantile(q) as i64;
    HistogramSummary {
        count: h.len(),
        min_ns: h.min() as i64,
        p50_ns: at(0.5),
        p90_ns: at(0.9),
        p99_ns: at(0.99),
        p999_ns: at(0.999),
        max_ns: h.max() as i64,
        mean_ns: h.mean(),
    }
}

fn record(h: &mut Histogram<u64>, value_ns: u64) {
    h.saturating_record(value_ns.min(HISTOGRAM_MAX_NS));
}

/// An HDR histogram of signed values (two histograms of magnitudes).
#[derive(Debug, Clone)]
pub struct SignedHistogram {
    negative: Histogram<u64>,
    non_negative: Histogram<u64>,
}

impl Default for SignedHistogram {
    fn default() -> Self {
        SignedHistogram {
            negative: histogram(),
            non_negative: histogram(),
        }
    }
}

impl SignedHistogram {
    /// Records one value.
    pub fn record(&mut self, value_ns: i64) {
        if value_ns < 0 {
            record(&mut self.negative, value_ns.unsigned_abs());
        } else {
            record(&mut self.non_negative, value_ns as u64);
        }
    }

    /// Number of samples.
    pub fn len(&self) -> u64 {
        self.negative.len() + self.non_negative.len()
    }

    /// Whether no sample was recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The value at quantile `q` (0..=1) of all samples.
    pub fn value_at_quantile(&self, q: f64) -> i64 {
        let n_neg = self.negative.len();
        let total = self.len();
        if total == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * total as f64).ceil() as u64).clamp(1, total);
        if rank <= n_neg {
            // The k-th smallest negative value has the (n_neg − k + 1)-th smallest magnitude.
            let q_mag = (n_neg - rank + 1) as f64 / n_neg as f64;
            -(self.negative.value_at_quantile(q_mag) as i64)
        } else {
            let n_pos = self.non_negative.len();
            let q_pos = (rank - n_neg) as f64 / n_pos as f64;
            self.non_negative.value_at_quantile(q_pos) as i64
        }
    }

    /// p50/p90/p99/p99.9/max of the samples.
    pub fn summary(&self) -> HistogramSummary {
        if self.is_empty() {
            return HistogramSummary::default();
        }
        let min_ns = if self.negative.is_empty() {
            self.non_negative.min() as i64
        } else {
            -(self.negative.max() as i64)
        };
        let max_ns = if self.non_negative.is_empty() {
            -(self.negative.min() as i64)
        } else {
            self.non_negative.max() as i64
        };
        let sum = self.non_negative.mean() * self.non_negative.len() as f64
            - self.negative.mean() * self.negative.len() as f64;
        HistogramSummary {
            count: self.len(),
            min_ns,
            p50_ns: self.value_at_quantile(0.5),
            p90_ns: self.value_at_quantile(0.9),
            p99_ns: self.value_at_quantile(0.99),
            p999_ns: self.value_at_quantile(0.999),
            max_ns,
            mean_ns: sum / self.len() as f64,
        }
    }
}

/// The four timestamps of one exchange (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// `t1`: sent by us (our clock).
    pub sent_ns: u64,
    /// `t2`: received by the peer (peer clock).
    pub peer_recv_ns: u64,
    /// `t3`: answered by the peer (peer clock).
    pub peer_sent_ns: u64,
    /// `t4`: answer received by us (our clock).
    pub recv_ns: u64,
}

impl Exchange {
    /// `t4 − t1`.
    pub fn rtt_ns(&self) -> i64 {
        self.recv_ns as i64 - self.sent_ns as i64
    }

    /// `t3 − t2`: the peer's hold time.
    pub fn peer_hold_ns(&self) -> i64 {
        self.peer_sent_ns as i64 - self.peer_recv_ns as i64
    }

    /// `(t4 − t1) − (t3 − t2)`.
    pub fn network_rtt_ns(&self) -> i64 {
        self.rtt_ns() - self.peer_hold_ns()
    }

    /// `(t4 − t1) − (t3 − t2)`, or `None` when the timestamps are inconsistent (a negative
    /// hold or round trip: a clock stepped, or a corrupt message).
    pub fn checked_network_rtt_ns(&self) -> Option<u64> {
        let rtt = self.recv_ns.checked_sub(self.sent_ns)?;
        let hold = self.peer_sent_ns.checked_sub(self.peer_recv_ns)?;
        rtt.checked_sub(hold)
    }

    /// θ = `((t2 − t1) + (t3 − t4)) / 2`: peer clock minus our clock.
    pub fn offset_ns(&self) -> i64 {
        let a = self.peer_recv_ns as i128 - self.sent_ns as i128;
        let b = self.peer_sent_ns as i128 - self.recv_ns as i128;
        ((a + b) / 2) as i64
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct OffsetFilter {
    samples: [(i64, i64); OFFSET_FILTER_LEN],
    len: usize,
    next: usize,
}

impl OffsetFilter {
    fn push(&mut self, offset_ns: i64, delay_ns: i64) -> i64 {
        self.samples[self.next] = (offset_ns, delay_ns);
        self.next = (self.next + 1) % OFFSET_FILTER_LEN;
        self.len = (self.len + 1).min(OFFSET_FILTER_LEN);
        self.samples[..self.len]
            .iter()
            .min_by_key(|(_, d)| *d)
            .map_or(offset_ns, |(o, _)| *o)
    }
}

/// All statistics of one link, seen from the side that sends the requests (the master).
#[derive(Debug, Clone)]
pub struct LinkStats {
    rtt: Histogram<u64>,
    network_rtt: Histogram<u64>,
    peer_hold: Histogram<u64>,
    forward: SignedHistogram,
    backward: SignedHistogram,
    offset_samples: SignedHistogram,
    jitter: Histogram<u64>,
    state_age: Histogram<u64>,
    sequence: SequenceCounter,
    offset_filter: OffsetFilter,
    offset_ns: Option<i64>,
    jitter_ns: f64,
    last_transit_ns: Option<i64>,
    last_echo_seq: Option<u64>,
    inconsistent: u64,
}

impl Default for LinkStats {
    fn default() -> Self {
        Self::new()
    }
}

/// A summary of [`LinkStats`], serialisable as JSON.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkSummary {
    /// Answers (states or probe replies) received.
    pub answers: u64,
    /// Answers missing from the sequence.
    pub lost: u64,
    /// `lost / expected`.
    pub loss_ratio: f64,
    /// Answers that arrived out of order.
    pub reordered: u64,
    /// Answers repeating the highest sequence number.
    pub duplicates: u64,
    /// Exchanges whose network RTT came out negative (clock rates differ): not recorded.
    pub inconsistent: u64,
    /// The filtered clock offset, peer clock minus ours, nanoseconds.
    pub clock_offset_ns: Option<i64>,
    /// RFC 3550 interarrival jitter, nanoseconds.
    pub jitter_ns: f64,
    /// Round trip per echoed command.
    pub rtt: HistogramSummary,
    /// Round trip without the peer's hold time.
    pub network_rtt: HistogramSummary,
    /// The peer's hold time `t3 − t2`.
    pub peer_hold: HistogramSummary,
    /// One-way estimate, us → peer.
    pub forward: HistogramSummary,
    /// One-way estimate, peer → us.
    pub backward: HistogramSummary,
    /// Raw (unfiltered) clock offset samples.
    pub clock_offset: HistogramSummary,
    /// Magnitudes of the interarrival transit changes.
    pub jitter: HistogramSummary,
    /// Age of the state used at each force render.
    pub state_age: HistogramSummary,
}

impl LinkStats {
    /// Empty statistics.
    pub fn new() -> Self {
        LinkStats {
            rtt: histogram(),
            network_rtt: histogram(),
            peer_hold: histogram(),
            forward: SignedHistogram::default(),
            backward: SignedHistogram::default(),
            offset_samples: SignedHistogram::default(),
            jitter: histogram(),
            state_age: histogram(),
            sequence: SequenceCounter::default(),
            offset_filter: OffsetFilter::default(),
            offset_ns: None,
            jitter_ns: 0.0,
            last_transit_ns: None,
            last_echo_seq: None,
            inconsistent: 0,
        }
    }

    /// Records a state received at `recv_ns` (our clock). States that echo no command yet
    /// (`echo_sent_ns == 0`) count for the sequence and jitter only.
    pub fn record_state(&mut self, state: &State, recv_ns: u64) {
        self.record_answer(state.seq, state.slave_sent_ns, recv_ns);
        if state.echo_sent_ns == 0 && state.echo_seq == 0 {
            return;
        }
        let new_echo = self.last_echo_seq.is_none_or(|last| state.echo_seq > last);
        if new_echo {
            self.last_echo_seq = Some(state.echo_seq);
        }
        self.record_exchange(
            &Exchange {
                sent_ns: state.echo_sent_ns,
                peer_recv_ns: state.slave_recv_ns,
                peer_sent_ns: state.slave_sent_ns,
                recv_ns,
            },
            new_echo,
        );
    }

    /// Records a probe reply received at `recv_ns` (our clock).
    pub fn record_probe_reply(&mut self, reply: &ProbeReply, recv_ns: u64) {
        self.record_answer(reply.seq, reply.sent_ns, recv_ns);
        self.record_exchange(
            &Exchange {
                sent_ns: reply.echo_sent_ns,
                peer_recv_ns: reply.recv_ns,
                peer_sent_ns: reply.sent_ns,
                recv_ns,
            },
            true,
        );
    }

    fn record_answer(&mut self, seq: u64, peer_sent_ns: u64, recv_ns: u64) {
        if self.sequence.observe(seq).advances() {
            let transit = recv_ns as i64 - peer_sent_ns as i64;
            if let Some(last) = self.last_transit_ns {
                let d = (transit - last).unsigned_abs();
                record(&mut self.jitter, d);
                self.jitter_ns += (d as f64 - self.jitter_ns) / 16.0;
            }
            self.last_transit_ns = Some(transit);
        }
    }

    /// Records one exchange; `count_rtt` adds its total RTT (false for a repeated echo).
    pub fn record_exchange(&mut self, ex: &Exchange, count_rtt: bool) {
        let network = ex.network_rtt_ns();
        if network < 0 || ex.peer_hold_ns() < 0 || ex.rtt_ns() < 0 {
            self.inconsistent += 1;
            return;
        }
        if count_rtt {
            record(&mut self.rtt, ex.rtt_ns() as u64);
        }
        record(&mut self.network_rtt, network as u64);
        record(&mut self.peer_hold, ex.peer_hold_ns() as u64);
        let raw_offset = ex.offset_ns();
        self.offset_samples.record(raw_offset);
        let offset = self.offset_filter.push(raw_offset, network);
        self.offset_ns = Some(offset);
        self.forward
            .record(ex.peer_recv_ns as i64 - ex.sent_ns as i64 - offset);
        self.backward
            .record(ex.recv_ns as i64 - ex.peer_sent_ns as i64 + offset);
    }

    /// Records the age of the state used by one force render.
    pub fn record_state_age(&mut self, age_ns: u64) {
        record(&mut self.state_age, age_ns);
    }

    /// The filtered clock offset (peer clock minus ours), once an exchange was recorded.
    pub fn clock_offset_ns(&self) -> Option<i64> {
        self.offset_ns
    }

    /// The sequence counts of the answers.
    pub fn sequence(&self) -> &SequenceCounter {
        &self.sequence
    }

    /// The RTT histogram (nanoseconds).
    pub fn rtt_histogram(&self) -> &Histogram<u64> {
        &self.rtt
    }

    /// The network-RTT histogram (nanoseconds).
    pub fn network_rtt_histogram(&self) -> &Histogram<u64> {
        &self.network_rtt
    }

    /// The summary of everything.
    pub fn summary(&self) -> LinkSummary {
        LinkSummary {
            answers: self.sequence.received(),
            lost: self.sequence.lost(),
            loss_ratio: self.sequence.loss_ratio(),
            reordered: self.sequence.reordered(),
            duplicates: self.sequence.duplicates(),
            inconsistent: self.inconsistent,
            clock_offset_ns: self.offset_ns,
            jitter_ns: self.jitter_ns,
            rtt: summarize(&self.rtt),
            network_rtt: summarize(&self.network_rtt),
            peer_hold: summarize(&self.peer_hold),
            forward: self.forward.summary(),
            backward: self.backward.summary(),
            clock_offset: self.offset_samples.summary(),
            jitter: summarize(&self.jitter),
            state_age: summarize(&self.state_age),
        }
    }

    /// The summary as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(&self.summary())
            .unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }

    /// One line for a periodic status log.
    pub fn status_line(&self) -> String {
        let s = self.summary();
        let ms = |ns: i64| ns as f64 / 1e6;
        format!(
            "rtt p50 {:.3} ms p99 {:.3} ms | net p50 {:.3} ms p99 {:.3} ms | offset {} | jitter {:.1} us | lost {} ({:.2}%) reordered {} | state age p99 {:.3} ms",
            ms(s.rtt.p50_ns),
            ms(s.rtt.p99_ns),
            ms(s.network_rtt.p50_ns),
            ms(s.network_rtt.p99_ns),
            s.clock_offset_ns.map_or("n/a".to_owned(), |o| format!("{:+.1} us", o as f64 / 1e3)),
            s.jitter_ns / 1e3,
            s.lost,
            s.loss_ratio * 100.0,
            s.reordered,
            ms(s.state_age.p99_ns),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ntp_offset_and_one_way_delays() {
        // Slave clock runs 5 ms ahead; forward 300 us, backward 500 us, hold 200 us.
        let offset = 5_000_000i64;
        let t1 = 1_000_000u64;
        let t2 = (t1 as i64 + 300_000 + offset) as u64;
        let t3 = t2 + 200_000;
        let t4 = (t3 as i64 - offset + 500_000) as u64;
        let ex = Exchange {
            sent_ns: t1,
            peer_recv_ns: t2,
            peer_sent_ns: t3,
            recv_ns: t4,
        };
        assert_eq!(ex.rtt_ns(), 1_000_000);
        assert_eq!(ex.network_rtt_ns(), 800_000);
        // Asymmetry biases θ by half the difference: (300 − 500)/2 = −100 us.
        assert_eq!(ex.offset_ns(), offset - 100_000);
        let mut s = LinkStats::new();
        s.record_exchange(&ex, true);
        let sum = s.summary();
        assert_eq!(sum.clock_offset_ns, Some(offset - 100_000));
        assert_eq!(sum.rtt.count, 1);
        // Forward + backward always add up to the network RTT.
        assert!((sum.forward.p50_ns + sum.backward.p50_ns - 800_000).abs() < 1_000);
    }

    #[test]
    fn offset_filter_prefers_the_fastest_exchange() {
        let mut f = OffsetFilter::default();
        assert_eq!(f.push(100, 50), 100);
        assert_eq!(f.push(900, 500), 100);
        assert_eq!(f.push(120, 40), 120);
        for _ in 0..OFFSET_FILTER_LEN {
            f.push(700, 400);
        }
        // The fast samples aged out of the window.
        assert_eq!(f.push(650, 390), 650);
    }

    fn state(seq: u64, echo_seq: u64, echo_sent_ns: u64, recv: u64, sent: u64) -> State {
        State {
            seq,
            echo_seq,
            echo_sent_ns,
            slave_recv_ns: recv,
            slave_sent_ns: sent,
            ..State::default()
        }
    }

    #[test]
    fn states_give_rtt_once_per_echo_and_network_rtt_every_time() {
        let mut s = LinkStats::new();
        // Same clocks. Command 1 sent at 1000, slave got it at 1100.
        s.record_state(&state(1, 0, 0, 0, 0), 50);
        s.record_state(&state(2, 1, 1_000, 1_100, 1_200), 1_300);
        s.record_state(&state(3, 1, 1_000, 1_100, 2_200), 2_300);
        s.record_state(&state(5, 2, 2_000, 2_100, 3_200), 3_300);
        let sum = s.summary();
        assert_eq!(sum.answers, 4);
        assert_eq!(sum.lost, 1);
        assert_eq!(sum.rtt.count, 2);
        assert_eq!(sum.rtt.max_ns, 1_300);
        assert_eq!(sum.network_rtt.count, 3);
        assert_eq!(sum.network_rtt.max_ns, 200);
        assert_eq!(sum.clock_offset_ns, Some(0));
        // Transit (t4 − t3) is 1300−1200... constant 100 after the first: no jitter.
        assert_eq!(sum.jitter.max_ns, 50);
        assert!(s.status_line().contains("lost 1"));
        let json: serde_json::Value = serde_json::from_str(&s.to_json()).unwrap();
        assert_eq!(json["rtt"]["count"], 2);
        assert_eq!(json["lost"], 1);
    }

    #[test]
    fn inconsistent_exchanges_are_counted_not_recorded() {
        let mut s = LinkStats::new();
        s.record_exchange(
            &Exchange {
                sent_ns: 100,
                peer_recv_ns: 0,
                peer_sent_ns: 1_000,
                recv_ns: 200,
            },
            true,
        );
        assert_eq!(s.summary().inconsistent, 1);
        assert_eq!(s.summary().network_rtt.count, 0);
    }

    #[test]
    fn signed_histogram_quantiles_cross_zero() {
        let mut h = SignedHistogram::default();
        for v in -50..=49 {
            h.record(v * 1_000);
        }
        let s = h.summary();
        assert_eq!(s.count, 100);
        assert!((s.min_ns - -50_000).abs() <= 50);
        assert!((s.max_ns - 49_000).abs() <= 50);
        assert!((s.p50_ns - -1_000).abs() <= 10, "{}", s.p50_ns);
        assert!((s.p90_ns - 39_000).abs() <= 40, "{}", s.p90_ns);
        assert!(s.mean_ns.abs() < 600.0, "{}", s.mean_ns);
        assert!((h.value_at_quantile(0.0) - -50_000).abs() <= 50);
    }

    #[test]
    fn state_age_and_unsigned_summaries() {
        let mut s = LinkStats::new();
        for age in 1..=1000u64 {
            s.record_state_age(age * 1_000);
        }
        let a = s.summary().state_age;
        assert_eq!(a.count, 1000);
        assert!((a.p50_ns - 500_000).abs() < 1_000);
        assert!((a.p99_ns - 990_000).abs() < 1_000);
        assert!((a.p999_ns - 999_000).abs() < 1_000);
        assert!((a.max_ns - 1_000_000).abs() < 1_000);
        s.record_state_age(u64::MAX);
        assert_eq!(s.summary().state_age.count, 1001);
    }
}
