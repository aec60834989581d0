//! The impairment model of a network link: delay, jitter (with or without reordering), loss
//! (random or bursty Gilbert–Elliott), duplication, a bandwidth cap and blackout windows.
//!
//! One model, two users: the deterministic harness runs it on a virtual clock
//! ([`VirtualLink`]), and the user-space link emulator runs it on real datagrams, so a harness
//! run and a real run with the same [`Impairment`] settings and seed are comparable. Every
//! random decision comes from a seeded [`SplitMix64`], so the same seed gives the same fate
//! to the same sequence of packets.

mod virtual_link;

/// The kinematics crate's generator: one SplitMix64 for the whole system.
pub use teleop_kinematics::rng::SplitMix64;
pub use virtual_link::VirtualLink;

use serde::{Deserialize, Serialize};

/// How packets are lost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LossModel {
    /// Nothing is lost.
    #[default]
    None,
    /// Each packet is lost independently with probability `probability`.
    Random {
        /// Loss probability in [0, 1].
        probability: f64,
    },
    /// Two-state Gilbert–Elliott bursts: in the good state packets are lost with
    /// `loss_in_good`, in the bad state with `loss_in_bad`; before each packet the chain moves
    /// good→bad with `good_to_bad` and bad→good with `bad_to_good`.
    GilbertElliott {
        /// Probability of entering the bad state, per packet.
        good_to_bad: f64,
        /// Probability of leaving the bad state, per packet.
        bad_to_good: f64,
        /// Loss probability while good.
        loss_in_good: f64,
        /// Loss probability while bad.
        loss_in_bad: f64,
    },
}

impl LossModel {
    /// A Gilbert–Elliott model whose long-run loss is `mean_loss`, in bursts of
    /// `mean_burst_len` packets on average (all packets lost while bad, none while good).
    pub fn bursty(mean_loss: f64, mean_burst_len: f64) -> Self {
        let bad_to_good = 1.0 / mean_burst_len.max(1.0);
        // Stationary P(bad) = g2b / (g2b + b2g) = mean_loss.
        let good_to_bad = if mean_loss >= 1.0 {
            1.0
        } else {
            mean_loss * bad_to_good / (1.0 - mean_loss)
        };
        LossModel::GilbertElliott {
            good_to_bad,
            bad_to_good,
            loss_in_good: 0.0,
            loss_in_bad: 1.0,
        }
    }

    /// The long-run fraction of packets this model loses.
    pub fn mean_loss(&self) -> f64 {
        match *self {
            LossModel::None => 0.0,
            LossModel::Random { probability } => probability,
            LossModel::GilbertElliott {
                good_to_bad,
                bad_to_good,
                loss_in_good,
                loss_in_bad,
            } => {
                let total = good_to_bad + bad_to_good;
                if total <= 0.0 {
                    loss_in_good
                } else {
                    let p_bad = good_to_bad / total;
                    p_bad * loss_in_bad + (1.0 - p_bad) * loss_in_good
                }
            }
        }
    }
}

/// A window of time during which the link delivers nothing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blackout {
    /// Start, seconds since the link was created.
    pub start_s: f64,
    /// Duration in seconds.
    pub duration_s: f64,
}

/// Impairments of one direction of a link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Impairment {
    /// Fixed one-way delay, seconds.
    pub delay_s: f64,
    /// Uniform jitter: each packet's delay is `delay_s + U(-jitter_s, +jitter_s)`, never below 0.
    pub jitter_s: f64,
    /// Whether jitter may reorder packets. When false, a packet is never released before the
    /// one sent ahead of it (jitter then only bunches packets, as a FIFO link does).
    pub reorder: bool,
    /// How packets are lost.
    pub loss: LossModel,
    /// Probability that a delivered packet is delivered twice.
    pub duplicate_probability: f64,
    /// Bandwidth cap in bits per second (`None`: unlimited). Packets queue behind each other.
    pub bandwidth_bps: Option<f64>,
    /// Windows during which every packet is lost.
    pub blackouts: Vec<Blackout>,
}

/// An [`Impairment`] is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ImpairmentError {
    /// A field is negative, not finite, or a probability is outside [0, 1].
    #[error("link impairment field `{field}` = {value} is out of range ({expected})")]
    OutOfRange {
        /// The field's name.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), ImpairmentError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ImpairmentError::OutOfRange {
            field,
            value,
            expected,
        })
    }
}

fn check_probability(field: &'static str, p: f64) -> Result<(), ImpairmentError> {
    check(
        field,
        p,
        (0.0..=1.0).contains(&p),
        "a probability in [0, 1]",
    )
}

impl Impairment {
    /// No impairment: delivery at the instant of sending.
    pub fn perfect() -> Self {
        Self::default()
    }

    /// A delay with uniform jitter, FIFO order, no loss.
    pub fn delay(delay_s: f64, jitter_s: f64) -> Self {
        Self {
            delay_s,
            jitter_s,
            ..Self::default()
        }
    }

    /// A trace like DLR's Analog-1 from the ISS (2019), one way: 400 ms ± 60 ms (about
    /// 800 ms of round trip), 5 % loss in bursts of 8 packets on average, and two dropouts,
    /// 1 s from `first_dropout_s` and 3 s from four seconds later.
    pub fn analog_1_like(first_dropout_s: f64) -> Self {
        Self {
            loss: LossModel::bursty(0.05, 8.0),
            blackouts: vec![
                Blackout {
                    start_s: first_dropout_s,
                    duration_s: 1.0,
                },
                Blackout {
                    start_s: first_dropout_s + 4.0,
                    duration_s: 3.0,
                },
            ],
            ..Self::delay(0.400, 0.060)
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ImpairmentError> {
        check("delay_s", self.delay_s, self.delay_s >= 0.0, "seconds ≥ 0")?;
        check(
            "jitter_s",
            self.jitter_s,
            self.jitter_s >= 0.0,
            "seconds ≥ 0",
        )?;
        check_probability("duplicate_probability", self.duplicate_probability)?;
        if let Some(bps) = self.bandwidth_bps {
            check("bandwidth_bps", bps, bps > 0.0, "bits per second > 0")?;
        }
        match self.loss {
            LossModel::None => {}
            LossModel::Random { probability } => {
                check_probability("loss.probability", probability)?
            }
            LossModel::GilbertElliott {
                good_to_bad,
                bad_to_good,
                loss_in_good,
                loss_in_bad,
            } => {
                check_probability("loss.good_to_bad", good_to_bad)?;
                check_probability("loss.bad_to_good", bad_to_good)?;
                check_probability("loss.loss_in_good", loss_in_good)?;
                check_probability("loss.loss_in_bad", loss_in_bad)?;
            }
        }
        for b in &self.blackouts {
            check(
                "blackouts.start_s",
                b.start_s,
                b.start_s >= 0.0,
                "seconds ≥ 0",
            )?;
            check(
                "blackouts.duration_s",
                b.duration_s,
                b.duration_s >= 0.0,
                "seconds ≥ 0",
            )?;
        }
        Ok(())
    }

    /// The largest one-way delay a delivered packet can see, bandwidth queueing aside.
    pub fn max_delay_s(&self) -> f64 {
        self.delay_s + self.jitter_s
    }
}

/// What the model decided for one packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// The packet is lost.
    Lost,
    /// The packet arrives at `at_ns` (same clock as the send time), `copies` times (1 or 2).
    Deliver {
        /// Arrival time, ns.
        at_ns: u64,
        /// How many copies arrive.
        copies: u8,
    },
}

/// The stateful side of an [`Impairment`]: random state, burst state, the queue tail.
#[derive(Debug, Clone)]
pub struct Impairer {
    config: Impairment,
    rng: SplitMix64,
    origin_ns: u64,
    in_bad_state: bool,
    last_release_ns: u64,
    link_free_at_ns: u64,
}

impl Impairer {
    /// A model of `config`, seeded, with time measured from `origin_ns`.
    pub fn new(config: Impairment, seed: u64, origin_ns: u64) -> Result<Self, ImpairmentError> {
        config.validate()?;
        Ok(Self {
            config,
            rng: SplitMix64::new(seed),
            origin_ns,
            in_bad_state: false,
            last_release_ns: 0,
            link_free_at_ns: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Impairment {
        &self.config
    }

    /// Whether `now_ns` falls in a blackout window.
    pub fn in_blackout(&self, now_ns: u64) -> bool {
        let t_s = now_ns.saturating_sub(self.origin_ns) as f64 * 1e-9;
        self.config
            .blackouts
            .iter()
            .any(|b| t_s >= b.start_s && t_s < b.start_s + b.duration_s)
    }

    fn lost(&mut self) -> bool {
        match self.config.loss {
            LossModel::None => false,
            LossModel::Random { probability } => self.rng.next_f64() < probability,
            LossModel::GilbertElliott {
                good_to_bad,
                bad_to_good,
                loss_in_good,
                loss_in_bad,
            } => {
                let flip = self.rng.next_f64();
                if self.in_bad_state {
                    if flip < bad_to_good {
                        self.in_bad_state = false;
                    }
                } else if flip < good_to_bad {
                    self.in_bad_state = true;
                }
                let p = if self.in_bad_state {
                    loss_in_bad
                } else {
                    loss_in_good
                };
                self.rng.next_f64() < p
            }
        }
    }

    /// Decides the fate of a packet of `size_bytes` sent at `now_ns`.
    ///
    /// Random numbers are drawn in a fixed order per packet (loss, jitter, duplication), so a
    /// change of one setting does not reshuffle the others' decisions more than it must.
    pub fn decide(&mut self, now_ns: u64, size_bytes: usize) -> Fate {
        let lost = self.lost();
        let jitter_u = self.rng.next_f64();
        let dup_u = self.rng.next_f64();
        if lost || self.in_blackout(now_ns) {
            return Fate::Lost;
        }
        // Serialisation on a capped link: the packet starts when the link is free.
        let mut depart_ns = now_ns;
        if let Some(bps) = self.config.bandwidth_bps {
            let start = depart_ns.max(self.link_free_at_ns);
            let tx_ns = (size_bytes as f64 * 8.0 / bps * 1e9).round() as u64;
            self.link_free_at_ns = start + tx_ns;
            depart_ns = start + tx_ns;
        }
        let jitter_s = (2.0 * jitter_u - 1.0) * self.config.jitter_s;
        let delay_s = (self.config.delay_s + jitter_s).max(0.0);
        let mut at_ns = depart_ns + (delay_s * 1e9).round() as u64;
        if !self.config.reorder {
            at_ns = at_ns.max(self.last_release_ns);
        }
        self.last_release_ns = self.last_release_ns.max(at_ns);
        let copies = if dup_u < self.config.duplicate_probability {
            2
        } else {
            1
        };
        Fate::Deliver { at_ns, copies }
    }
}

#[cfg(test)]
mod tests;
