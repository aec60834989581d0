//! `--side left|right`: which Baxter arm, as a command-line value. It is declared here rather
//! than derived on `Side` so that the kinematics crate stays pure math, with no command-line
//! library among its dependencies.

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use teleop_kinematics::baxter::Side;

/// Parses `left` or `right` (and lists both, with their help, in `--help`).
pub fn side_parser() -> impl TypedValueParser<Value = Side> {
    PossibleValuesParser::new([
        PossibleValue::new(Side::Left.as_str()).help("The left arm (the paper's)"),
        PossibleValue::new(Side::Right.as_str()).help("The right arm"),
    ])
    .map(|name| {
        if name == Side::Right.as_str() {
            Side::Right
        } else {
            Side::Left
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, clap::Parser)]
    struct Args {
        #[arg(long, value_parser = side_parser(), default_value = "left")]
        side: Side,
    }

    #[test]
    fn both_arms_parse_the_default_is_left_and_anything_else_is_refused() {
        use clap::Parser as _;
        let side = |argv: &[&str]| Args::try_parse_from(argv).map(|a| a.side);
        assert_eq!(side(&["x"]).unwrap(), Side::Left);
        assert_eq!(side(&["x", "--side", "left"]).unwrap(), Side::Left);
        assert_eq!(side(&["x", "--side", "right"]).unwrap(), Side::Right);
        assert!(side(&["x", "--side", "Right"]).is_err());
        assert!(side(&["x", "--side", "both"]).is_err());
    }
}
