//! The slave side of the teleoperation system: it runs next to the Baxter arm, turns the
//! master's commands into safe joint targets, and reports the arm's state back.
#![warn(missing_docs)]
// Joint-indexed loops over several parallel `[f64; 7]` arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

pub mod arm;
pub mod config;
pub mod control;
pub mod net;
pub mod runtime;
