//! The fit of equation (5).
