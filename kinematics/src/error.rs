//! The one error type of the crate: what can be wrong with a model or an input.

/// What is wrong with a model, a configuration or an input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KinematicsError {
    /// A value that must be a finite number is NaN or infinite.
    #[error("{what} is not finite (got {value})")]
    NonFinite {
        /// Which value (a field or argument name).
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A joint's lower limit lies above its upper limit.
    #[error("joint {joint}: lower limit {lower_rad} rad lies above upper limit {upper_rad} rad")]
    InvertedLimits {
        /// Joint index (0-based).
        joint: usize,
        /// The lower limit.
        lower_rad: f64,
        /// The upper limit.
        upper_rad: f64,
    },
    /// A slice of joint values has the wrong length.
    #[error("wrong joint count: the model has {expected} joints, got {got} values")]
    WrongJointCount {
        /// Joints of the model.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A joint value lies outside the joint's limits.
    #[error("joint {joint}: {value_rad} rad is outside its limits [{lower_rad}, {upper_rad}] rad")]
    OutOfLimits {
        /// Joint index (0-based).
        joint: usize,
        /// The value.
        value_rad: f64,
        /// The lower limit.
        lower_rad: f64,
        /// The upper limit.
        upper_rad: f64,
    },
    /// A parameter is outside its valid range.
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must satisfy.
        reason: &'static str,
    },
}

pub(crate) fn check_finite(what: &'static str, value: f64) -> Result<(), KinematicsError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(KinematicsError::NonFinite { what, value })
    }
}
