//! Kinematics of the teleoperation system: pure math, no I/O.
//!
//! Everything the paper computes lives here: the DH models of the Phantom Omni (Table I) and
//! of the Baxter arms (Table II), forward kinematics and Jacobians, the frame alignment of
//! equation (3), Monte Carlo workspaces, the workspace mapping of equation (5) and its fit,
//! direct joint mapping, CLIK (equation 9 and a damped least-squares variant), a full IK
//! solver, and the force law of equation (10).
//!
//! The crate is `no_std` (with `alloc` for point clouds) so that it provably does no OS I/O;
//! the default `std` feature only adds conveniences. The per-tick functions (FK, Jacobian,
//! CLIK step, force law) allocate nothing.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

extern crate alloc;

pub mod baxter;
pub mod clik;
pub mod dh;
mod error;
pub mod force;
pub mod frames;
pub mod ik;
#[cfg(feature = "std")]
pub mod ik_bench;
pub mod joint_map;
pub mod mapping;
mod math;
pub mod omni;
pub mod rng;
pub mod workspace;

pub use error::KinematicsError;
/// The linear-algebra crate every signature here uses, so callers need no version of their own.
pub use nalgebra;
