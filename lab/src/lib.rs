//! `teleop-lab`: the tools that look inside the teleoperation system — the demo, the paper's
//! experiments on a deterministic harness (both programs' ticks, the operator, the physics arm
//! and a virtual link on one virtual clock), the link impairment model and its user-space
//! emulator, the WAN and link benchmarks, a Baxter emulator for the ROS 1 interface, figures
//! of any recording, and the helpers that run the real programs as processes.
//!
//! The binary's subcommands live in [`cli`]; each one is a thin shell over a library module
//! here, which the integration tests (the `teleop-tests` package) use as well.
#![warn(missing_docs)]

pub mod baxter_emulator;
pub mod cli;
pub mod deploy_policy;
pub mod experiments;
pub mod export;
pub mod figures;
pub mod harness;
pub mod ik_bench;
pub mod link_model;
pub mod live_view;
pub mod netem;
pub mod programs;
pub mod session_observer;
pub mod state_watcher;
