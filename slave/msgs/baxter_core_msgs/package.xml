<?xml version="1.0"?>
<!-- Only what the slave's ROS 1 backend uses; the layout is a catkin package so that the
     code generator finds it. -->
<package format="2">
  <name>baxter_core_msgs</name>
  <version>0.0.0</version>
  <description>The Baxter SDK messages the slave exchanges with the robot.</description>
  <maintainer email="teleop@example.invalid">teleop</maintainer>
  <license>MIT OR Apache-2.0</license>
  <buildtool_depend>catkin</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
</package>
