# The state of a set of named joints. The arrays are parallel to `name`; any of position,
# velocity and effort may be empty when the publisher does not know it.
std_msgs/Header header

string[] name
float64[] position   # rad (revolute) or m (prismatic)
float64[] velocity   # rad/s or m/s
float64[] effort     # N m or N
