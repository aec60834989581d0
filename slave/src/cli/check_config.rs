//! `teleop-slave check-config FILE`.

use std::path::Path;
use teleop_kinematics::baxter::Side;
use teleop_slave::config::RawConfig;

use super::{Failure, EXIT_USAGE};

pub(crate) fn check(file: &Path, side: Side) -> Result<(), Failure> {
    match RawConfig::from_file(file).and_then(|raw| raw.validate(side)) {
        Ok(cfg) => {
            println!(
                "{}: valid ({} Hz, cmd_timeout {} ms, {:?} task)",
                file.display(),
                cfg.rate_hz,
                cfg.control.cmd_timeout_ns as f64 * 1e-6,
                cfg.control.clik.task
            );
            Ok(())
        }
        Err(e) => Err(Failure::new(
            EXIT_USAGE,
            anyhow::anyhow!("{}: {e}", file.display()),
        )),
    }
}
