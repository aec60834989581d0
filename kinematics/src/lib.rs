//! Kinematics of the teleoperation system: pure math, no I/O.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]
