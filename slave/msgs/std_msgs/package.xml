<?xml version="1.0"?>
<!-- Only what the slave's ROS 1 backend uses; the layout is a catkin package so that the
     code generator finds it. -->
<package format="2">
  <name>std_msgs</name>
  <version>0.0.0</version>
  <description>Standard ROS 1 messages the slave uses (header, scalars).</description>
  <maintainer email="teleop@example.invalid">teleop</maintainer>
  <license>MIT OR Apache-2.0</license>
  <buildtool_depend>catkin</buildtool_depend>

</package>
