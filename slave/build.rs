//! Generates the Rust types of the ROS 1 messages in `msgs/` (the project's own copies of the
//! public definitions) with roslibrust's code generator. Done here rather than with its
//! procedural macro so that the message files are found relative to this crate whatever the
//! compiler's working directory, and so that editing a `.msg` file regenerates the types.

use std::path::PathBuf;

fn main() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let msgs = manifest.join("msgs");
    println!("cargo:rerun-if-changed={}", msgs.display());
    let (source, dependencies) =
        roslibrust::codegen::find_and_generate_ros_messages_without_ros_package_path(vec![
            msgs.clone()
        ])
        .unwrap_or_else(|e| panic!("cannot generate the ROS message types from {msgs:?}: {e}"));
    for path in dependencies {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    let out =
        PathBuf::from(std::env::var_os("OUT_DIR").expect("set by cargo")).join("ros1_msgs.rs");
    std::fs::write(&out, source.to_string())
        .unwrap_or_else(|e| panic!("cannot write {}: {e}", out.display()));
}
