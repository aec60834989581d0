//! The energy each end of the teleoperation channel has exchanged with it: the bookkeeping of
//! the two-port time-domain passivity approach (Ryu, Artigas et al., the time-delay power
//! network), shared by the master's and the slave's controllers and carried in every
//! [`crate::Command`] and [`crate::State`].
//!
//! The network between the operator's hand and the arm is a two-port: power enters or leaves
//! it at the master's port (the stylus: the force written against the stylus velocity) and at
//! the slave's port (the commanded target against the coupling force between target and
//! arm). Each port adds up, separately, the energy that flowed *into* the channel and the
//! energy that flowed *out of* it since the engagement began. The channel is passive if at
//! every instant it has given out no more than it took in; with a delay, each end can only
//! check that its own output does not exceed the input the other end *reported*, which is an
//! older, hence smaller, value of a sum that only grows:
//!
//! ```text
//! E_out_master(t) ≤ E_in_slave(t − T_back)   and   E_out_slave(t) ≤ E_in_master(t − T_fwd)
//!   ⇒  E_in_master(t) + E_in_slave(t) − E_out_master(t) − E_out_slave(t) ≥ 0
//! ```
//!
//! Each end enforces its inequality with its own passivity controller (damping at the master,
//! a velocity correction at the slave). The sums are monotonic, so a lost, late or skipped
//! message only delays the budget the other end sees, never inflates it: the bookkeeping stays
//! exact whatever the link does, which is what lets a deadband skip messages.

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

    /// What this port may still give out against `peer_input_j` (the input the other end
    /// reported) and an initial `credit_j`: `peer_input_j + credit_j − output_j`, J.
    pub fn budget_j(&self, peer_input_j: f64, credit_j: f64) -> f64 {
        peer_input_j + credit_j - self.output_j
    }

    /// The sums as a message carries them, rounded so that the receiver never sees more
    /// input or less output than there was (input rounded down, output up).
    pub fn report(&self) -> EnergyReport {
        EnergyReport {
            input_j: round_f32_down(self.input_j.clamp(0.0, MAX_ENERGY_J)),
            output_j: round_f32_up(self.output_j.clamp(0.0, MAX_ENERGY_J)),
        }
    }
}

/// A port's energy sums on the wire, J (`f32`: 4 bytes each keeps the messages in their
/// budget; a receiver uses them only as a budget, which rounding down keeps conservative).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EnergyReport {
    /// Energy that flowed into the channel at the sender's port, J.
    pub input_j: f32,
    /// Energy that flowed out of the channel at the sender's port, J.
    pub output_j: f32,
}

impl EnergyReport {
    /// Nothing exchanged yet.
    pub const ZERO: EnergyReport = EnergyReport {
        input_j: 0.0,
        output_j: 0.0,
    };

    /// The input, widened, J.
    pub fn input_j(&self) -> f64 {
        f64::from(self.input_j)
    }

    /// The output, widened, J.
    pub fn output_j(&self) -> f64 {
        f64::from(self.output_j)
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

/// Writes both sums (2 × f32), checked non-negative and at most [`MAX_ENERGY_J`].
pub(crate) fn write_energy(
    w: &mut Writer<'_>,
    e: &EnergyReport,
    input_field: &'static str,
    output_field: &'static str,
) -> Result<(), EncodeError> {
    check_f64(input_field, None, e.input_j(), 0.0, MAX_ENERGY_J)?;
    check_f64(output_field, None, e.output_j(), 0.0, MAX_ENERGY_J)?;
    w.f32(input_field, e.input_j)?;
    w.f32(output_field, e.output_j)
}

/// Reads both sums and checks them as [`write_energy`] does.
pub(crate) fn read_energy(
    r: &mut Reader<'_>,
    input_field: &'static str,
    output_field: &'static str,
) -> Result<EnergyReport, DecodeError> {
    let e = EnergyReport {
        input_j: r.f32(input_field, None)?,
        output_j: r.f32(output_field, None)?,
    };
    check_f64(input_field, None, e.input_j(), 0.0, MAX_ENERGY_J)?;
    check_f64(output_field, None, e.output_j(), 0.0, MAX_ENERGY_J)?;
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
        assert_eq!(e.budget_j(0.5, 0.01), 0.5 + 0.01 - 0.125);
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
        }
    }
}
