//! The energy each end of the teleoperation channel has exchanged with it, and the energy it
//! has granted the other end: the bookkeeping of the two-port time-domain passivity approach
//! (Ryu, Artigas et al., the time-delay power network), shared by the master's and the
//! slave's controllers and carried in every [`crate::Command`] and [`crate::State`].
//!
//! The network between the operator's hand and the arm is a two-port: power enters or leaves
//! it at the master's port (the stylus: the force written against the stylus's motion) and at
//! the slave's port (the commanded target's motion against the coupling force between target
//! and arm). Each port adds up, separately, the energy that flowed *into* the channel and the
//! energy that flowed *out of* it since the engagement began ([`PortEnergy`]).
//!
//! Each end also keeps a **pool**, the energy it may spend, and **grants** the other end
//! energy from it; `granted_j` is the sum of its grants. An end spends only from its pool (its
//! own earnings and what the other end granted), never below zero, so the energy stored in the
//! channel is a sum of non-negative terms whatever the delay:
//!
//! ```text
//! E_in_m + E_in_s − E_out_m − E_out_s
//!     = pool_m + stored_m + pool_s + (granted_m − received_s) + (granted_s − received_m) ≥ 0
//! ```
//!
//! (`stored_m`: the energy held by the master's rendering spring; the grants in flight are
//! non-negative because a receiver only counts the largest sum it has seen). The grants are
//! monotonic sums, so a lost, late or skipped message only delays what the other end may
//! spend, never inflates it: the bookkeeping stays exact whatever the link does, which is
//! what lets a deadband skip messages.

use crate::codec::{check_f64, DecodeError, EncodeError, Reader, Writer};
use serde::{Deserialize, Serialize};

/// Largest energy sum a message may carry, J. A haptic device exchanges millijoules; a sum
/// this large means a broken peer, not an engagement.
pub const MAX_ENERGY_J: f64 = 1.0e6;

/// Energy one end of the channel exchanged with it since the engagement began, J. Both sums
/// are non-negative and never decrease within an engagement.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PortEnergy {
    /// Energy that flowed into the channel at this port, J.
    pub input_j: f64,
    /// Energy that flowed out of the channel at this port, J.
    pub output_j: f64,
}

impl PortEnergy {
    /// Nothing exchanged yet.
    pub const ZERO: PortEnergy = PortEnergy {
        input_j: 0.0,
        output_j: 0.0,
    };

    /// Adds `energy_into_channel_j` (negative: energy out of the channel) to the sum of its
    /// sign. A non-finite value is ignored (the sums must stay usable).
    pub fn account(&mut self, energy_into_channel_j: f64) {
        if !energy_into_channel_j.is_finite() {
            return;
        }
        if energy_into_channel_j >= 0.0 {
            self.input_j += energy_into_channel_j;
        } else {
            self.output_j -= energy_into_channel_j;
        }
    }

    /// Input minus output, J: what this port has put into the channel net.
    pub fn net_j(&self) -> f64 {
        self.input_j - self.output_j
    }

    /// The sums as a message carries them, rounded so that the receiver never sees more
    /// input or less output than there was (input rounded down, output up).
    pub fn report(&self) -> EnergyReport {
        self.report_with_grant(0.0)
    }

    /// The sums and `granted_j`, the energy this end has granted the other, as a message
    /// carries them (the grant rounded down: the receiver never spends more than was granted).
    pub fn report_with_grant(&self, granted_j: f64) -> EnergyReport {
        EnergyReport {
            input_j: round_f32_down(self.input_j.clamp(0.0, MAX_ENERGY_J)),
            output_j: round_f32_up(self.output_j.clamp(0.0, MAX_ENERGY_J)),
            granted_j: round_f32_down(granted_j.clamp(0.0, MAX_ENERGY_J)),
        }
    }
}

/// A port's energy sums and its grant on the wire, J (`f32`: 4 bytes each keeps the messages
/// in their budget; a receiver spends only the grant, which rounding down keeps
/// conservative).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EnergyReport {
    /// Energy that flowed into the channel at the sender's port, J.
    pub input_j: f32,
    /// Energy that flowed out of the channel at the sender's port, J.
    pub output_j: f32,
    /// Energy the sender has granted the receiver's port in this engagement, J: what the
    /// receiver may spend, on top of what it earned itself.
    pub granted_j: f32,
}

impl EnergyReport {
    /// Nothing exchanged yet.
    pub const ZERO: EnergyReport = EnergyReport {
        input_j: 0.0,
        output_j: 0.0,
        granted_j: 0.0,
    };

    /// The input, widened, J.
    pub fn input_j(&self) -> f64 {
        f64::from(self.input_j)
    }

    /// The output, widened, J.
    pub fn output_j(&self) -> f64 {
        f64::from(self.output_j)
    }

    /// The grant, widened, J.
    pub fn granted_j(&self) -> f64 {
        f64::from(self.granted_j)
    }
}

fn round_f32_down(x: f64) -> f32 {
    let r = x as f32;
    if f64::from(r) > x {
        r.next_down()
    } else {
        r
    }
}

fn round_f32_up(x: f64) -> f32 {
    let r = x as f32;
    if f64::from(r) < x {
        r.next_up()
    } else {
        r
    }
}

/// The field names of one message's energy report.
pub(crate) struct EnergyFields {
    pub(crate) input: &'static str,
    pub(crate) output: &'static str,
    pub(crate) granted: &'static str,
}

/// Writes both sums and the grant (3 × f32), checked non-negative and at most
/// [`MAX_ENERGY_J`].
pub(crate) fn write_energy(
    w: &mut Writer<'_>,
    e: &EnergyReport,
    names: &EnergyFields,
) -> Result<(), EncodeError> {
    check_f64(names.input, None, e.input_j(), 0.0, MAX_ENERGY_J)?;
    check_f64(names.output, None, e.output_j(), 0.0, MAX_ENERGY_J)?;
    check_f64(names.granted, None, e.granted_j(), 0.0, MAX_ENERGY_J)?;
    w.f32(names.input, e.input_j)?;
    w.f32(names.output, e.output_j)?;
    w.f32(names.granted, e.granted_j)
}

/// Reads both sums and the grant and checks them as [`write_energy`] does.
pub(crate) fn read_energy(
    r: &mut Reader<'_>,
    names: &EnergyFields,
) -> Result<EnergyReport, DecodeError> {
    let e = EnergyReport {
        input_j: r.f32(names.input, None)?,
        output_j: r.f32(names.output, None)?,
        granted_j: r.f32(names.granted, None)?,
    };
    check_f64(names.input, None, e.input_j(), 0.0, MAX_ENERGY_J)?;
    check_f64(names.output, None, e.output_j(), 0.0, MAX_ENERGY_J)?;
    check_f64(names.granted, None, e.granted_j(), 0.0, MAX_ENERGY_J)?;
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn energy_goes_to_the_sum_of_its_sign() {
        let mut e = PortEnergy::ZERO;
        e.account(0.25);
        e.account(-0.125);
        e.account(0.0);
        e.account(f64::NAN);
        e.account(f64::NEG_INFINITY);
        assert_eq!(
            e,
            PortEnergy {
                input_j: 0.25,
                output_j: 0.125
            }
        );
        assert_eq!(e.net_j(), 0.125);
    }

    #[test]
    fn a_report_never_shows_more_input_or_less_output_than_there_was() {
        for x in [0.1, 1.0 / 3.0, 2.0e-7, 12.345_678_9, 0.0, 0.5] {
            let r = PortEnergy {
                input_j: x,
                output_j: x,
            }
            .report();
            assert!(r.input_j() <= x && x - r.input_j() <= x * 1.2e-7, "{x}");
            assert!(r.output_j() >= x && r.output_j() - x <= x * 1.2e-7, "{x}");
            let g = PortEnergy::ZERO.report_with_grant(x);
            assert!(g.granted_j() <= x && x - g.granted_j() <= x * 1.2e-7, "{x}");
        }
    }
}
