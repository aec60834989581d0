//! The teleoperation protocol: what master and slave say to each other and how it travels.
#![warn(missing_docs)]
