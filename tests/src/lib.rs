//! Test harness and lab tooling of the teleoperation system.
#![warn(missing_docs)]

pub mod baxter_emulator;
pub mod experiments;
pub mod figures;
pub mod harness;
pub mod lab;
pub mod link_model;
pub mod netem;
pub mod observer;
pub mod procs;
pub mod watch;
