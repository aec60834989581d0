//! One log format for every program that speaks this protocol (`teleop-master`,
//! `teleop-slave`, `teleop-lab`): one line per event on stderr, colour only on a terminal,
//! and zenoh's own records at `warn` unless `RUST_LOG` says otherwise.
//!
//! zenoh logs every session's id, its scouting and its gossip at `info`; in a session's log
//! those lines bury the program's own events, so they are left out by default.

use tracing_subscriber::EnvFilter;

/// The filter when `RUST_LOG` is not set: this system at `info`, zenoh (and the transport
/// crates under it) at `warn`. The peer router's warning that gossip is off (it is, on
/// purpose: peers connect only to the endpoints they are given) is about de-duplicating
/// traffic across region gateways, which these deployments do not have; every session
/// printed it at start, so that module is at `error`.
pub const DEFAULT_FILTER: &str = "info,zenoh=warn,zenoh::net::routing::hat::peer=error,\
zenoh_transport=warn,zenoh_link=warn,zenoh_config=warn,zenoh_plugin_trait=warn,zenoh_util=warn,\
quinn=warn,rustls=warn";

/// Installs the process's log subscriber. `RUST_LOG` (tracing's filter syntax) replaces
/// [`DEFAULT_FILTER`] when set; an invalid one is reported and the default used.
pub fn init() {
    let filter = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => EnvFilter::try_new(&spec).unwrap_or_else(|e| {
            eprintln!("RUST_LOG `{spec}` is not a valid filter ({e}); using `{DEFAULT_FILTER}`");
            EnvFilter::new(DEFAULT_FILTER)
        }),
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}
