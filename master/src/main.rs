//! `teleop-master` command line.
fn main() {}
