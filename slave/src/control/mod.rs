//! The pure control core (work in progress).
pub mod events;
pub mod safety;
