# Torque command for the two driven wheels of one differential-drive robot.
#
# Published by that robot's agent on /<robot>/wheel_torques once per control tick and held
# (zero-order hold) by the simulator, or a motor driver, until the next one arrives.

# header.stamp is the control tick this command answers: the stamp of the odometry it was
# computed from (sim time). header.frame_id is the robot's body frame, e.g. robot_0/base_link.
std_msgs/Header header

# Torque on the right wheel [N*m]; positive drives the robot forward.
float64 right

# Torque on the left wheel [N*m]; positive drives the robot forward.
float64 left

# Authentication, as in coverage_msgs/AgentState (docs/security.md): the robot's agent signs
# its command (sequence strictly increasing; tag over the robot id, the sequence and the
# header, right and left as little-endian CDR);
# the driver takes only the commands signed with the team's key. Zero when not signed.
uint64 sequence
uint8[16] tag
