#![doc = include_str!("../README.md")]
#![warn(missing_docs)]
// Joint-indexed loops over several parallel `[f64; 7]` arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

pub mod arm;
pub mod config;
pub mod control;
pub mod fault_store;
pub mod net;
pub mod runtime;
pub mod session;
pub mod shared;
