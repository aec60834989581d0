# A command to one limb of the robot: one value per named joint, interpreted by `mode`.
# Published on /robot/limb/<side>/joint_command; the robot leaves the mode and holds its
# joints when no command arrives within the limb's joint_command_timeout.
int32 mode
float64[] command
string[] names

int32 POSITION_MODE=1
int32 VELOCITY_MODE=2
int32 TORQUE_MODE=3
int32 RAW_POSITION_MODE=4
