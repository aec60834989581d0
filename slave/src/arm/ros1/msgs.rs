//! Rust types of the ROS 1 messages the backend exchanges with the robot, generated at build
//! time from the project's own `.msg` files in `slave/msgs/` (written from the public
//! definitions; a test pins every md5sum the robot checks).
//!
//! Each ROS package is a module: `baxter_core_msgs::JointCommand`, `sensor_msgs::JointState`,
//! `std_msgs::Float64`, … Each type implements `roslibrust::RosMessageType`, whose
//! `DESCRIPTION` carries the ROS type name, the md5sum and the full definition that go into
//! the TCPROS connection header.

#![allow(
    missing_docs,
    unreachable_pub,
    missing_debug_implementations,
    unused_imports
)]
#![allow(clippy::all, clippy::pedantic)]

include!(concat!(env!("OUT_DIR"), "/ros1_msgs.rs"));
