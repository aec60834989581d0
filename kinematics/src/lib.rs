#![doc = include_str!("../README.md")]
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

extern crate alloc;

pub mod baxter;
pub mod capsules;
pub mod clik;
pub mod dh;
mod error;
pub mod force;
pub mod frame_tree;
pub mod frames;
pub mod ik;
pub mod joint_map;
pub mod mapping;
mod math;
pub mod omni;
pub mod rng;
pub mod workspace;

pub use error::KinematicsError;
/// The linear-algebra crate every signature here uses, so callers need no version of their own.
pub use nalgebra;
