//! The master side of the teleoperation system: the operator's haptic device, the pure
//! controller that turns stylus motion into commands and slave state into force, the 1 kHz
//! haptic loop around it, and the network side.
#![warn(missing_docs)]

pub mod alignment;
pub mod auth;
pub mod bench;
pub mod command_step;
pub mod config;
pub mod control;
pub mod device;
pub mod diagnosis;
pub mod events;
pub mod haptic_loop;
pub mod net;
pub mod pairing;
pub mod recording;
pub mod servo;
pub mod shared;
pub mod status;
pub mod tick;
