//! `teleop-slave` command line.
fn main() {}
