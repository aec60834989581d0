//! One log format for every program that speaks this protocol (`teleop-master`,
//! `teleop-slave`, `teleop-lab`): one line per event on stderr, colour only on a terminal,
//! and zenoh's own records only at `error` unless `RUST_LOG` says otherwise.
//!
//! zenoh logs every session's id, its scouting and its gossip at `info`, and warns at every
//! start about conditions these deployments choose on purpose (`Scouting delay elapsed
//! before start conditions are met` for a peer whose slave is not up yet, `Gossip is
//! disabled`): a user reads a warning as something to fix. What zenoh hides that a user can
//! fix (an endpoint that refuses, a certificate file that is not there) the programs find
//! and say themselves (`link::reach`); `RUST_LOG=info,zenoh=debug` shows zenoh's own view.
//!
//! A program that shows other programs' output beside its own (the lab's demo) names itself
//! on each of its lines ([`init_prefixed`]).

use tracing_subscriber::EnvFilter;

/// The filter when `RUST_LOG` is not set: this system at `info`, zenoh and the transport
/// crates under it at `error`.
pub const DEFAULT_FILTER: &str = "info,zenoh=error,zenoh_transport=error,zenoh_link=error,\
zenoh_config=error,zenoh_plugin_trait=error,zenoh_util=error,quinn=error,rustls=error";

/// Installs the process's log subscriber. `RUST_LOG` (tracing's filter syntax) replaces
/// [`DEFAULT_FILTER`] when set; an invalid one is reported and the default used.
pub fn init() {
    init_prefixed("");
}

/// [`init`], each line starting with `prefix` (e.g. `demo   | `).
pub fn init_prefixed(prefix: &'static str) {
    let filter = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => EnvFilter::try_new(&spec).unwrap_or_else(|e| {
            eprintln!(
                "{prefix}RUST_LOG `{spec}` is not a valid filter ({e}); using `{DEFAULT_FILTER}`"
            );
            EnvFilter::new(DEFAULT_FILTER)
        }),
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .with_writer(move || Prefixed {
            prefix,
            line: Vec::new(),
        })
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// One event's text, written to stderr with the prefix on each of its lines when the
/// formatter drops it (it formats an event and writes it in one go, then drops the writer).
struct Prefixed {
    prefix: &'static str,
    line: Vec<u8>,
}

impl std::io::Write for Prefixed {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.line.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for Prefixed {
    fn drop(&mut self) {
        use std::io::Write;
        let mut out = Vec::with_capacity(self.line.len() + self.prefix.len());
        for line in self.line.split_inclusive(|b| *b == b'\n') {
            out.extend_from_slice(self.prefix.as_bytes());
            out.extend_from_slice(line);
        }
        // One write per event, so that threads' lines do not interleave.
        let _ = std::io::stderr().lock().write_all(&out);
    }
}
