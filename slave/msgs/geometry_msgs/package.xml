<?xml version="1.0"?>
<!-- Only what the slave's ROS 1 backend uses; the layout is a catkin package so that the
     code generator finds it. -->
<package format="2">
  <name>geometry_msgs</name>
  <version>0.0.0</version>
  <description>Geometry messages of ROS 1 the endpoint state is built from.</description>
  <maintainer email="teleop@example.invalid">teleop</maintainer>
  <license>MIT OR Apache-2.0</license>
  <buildtool_depend>catkin</buildtool_depend>
  <depend>std_msgs</depend>
</package>
