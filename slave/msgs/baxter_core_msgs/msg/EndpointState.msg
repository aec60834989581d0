# The state of a limb's end point (the hand), in the robot's base frame, published on
# /robot/limb/<side>/endpoint_state.
std_msgs/Header header
geometry_msgs/Pose pose
geometry_msgs/Twist twist
geometry_msgs/Wrench wrench
