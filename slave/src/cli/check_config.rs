//! `teleop-slave check-config FILE [--zenoh-config ZENOH_FILE]`: the slave's TOML, and the
//! zenoh file it will use (a `tls/` endpoint there gets the warning the session would log:
//! zenoh 1.10's TLS link is unsound under load, see `teleop_protocol::link::transports`).

use std::path::Path;
use teleop_kinematics::baxter::Side;
use teleop_protocol::link::transports;
use teleop_slave::config::{refuse_risky, risky_settings, RawConfig};

use super::{Failure, EXIT_USAGE};

pub(crate) fn check(
    file: &Path,
    side: Side,
    zenoh_config: Option<&Path>,
    allow_risky: bool,
) -> Result<(), Failure> {
    match RawConfig::from_file(file).and_then(|raw| raw.validate(side)) {
        Ok(cfg) => {
            refuse_risky(&risky_settings(&cfg), allow_risky).map_err(|e| {
                Failure::new(EXIT_USAGE, anyhow::anyhow!("{}: {e}", file.display()))
            })?;
            println!(
                "{}: valid ({} Hz, cmd_timeout {} ms, {:?} task)",
                file.display(),
                cfg.rate_hz,
                cfg.control.cmd_timeout_ns as f64 * 1e-6,
                cfg.control.clik.task
            );
        }
        Err(e) => {
            return Err(Failure::new(
                EXIT_USAGE,
                anyhow::anyhow!("{}: {e}", file.display()),
            ))
        }
    }
    if let Some(path) = zenoh_config {
        let (warnings, verdict) =
            transports::report_file(path).map_err(|e| Failure::new(EXIT_USAGE, e))?;
        for w in warnings {
            eprintln!("{w}");
        }
        println!("{verdict}");
    }
    Ok(())
}
