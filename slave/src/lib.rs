//! The slave side of the teleoperation system.
#![warn(missing_docs)]
