# Authentication tags of messages of a standard type, whose definition has no room for one
# (nav_msgs/Odometry, geometry_msgs/TwistStamped): published beside them, on
# /coverage/odometry_tags by the robots' driver (the simulator: one per tick, every robot's
# odometry of the tick) and on /<robot>/cmd_vel_tags by a velocity-commanded robot's agent.
# A receiver takes such a message only once a tag here verifies over it (docs/security.md).

# header.stamp is the header.stamp of the tagged messages (sim time); header.frame_id the
# frame of the tagged messages (the world frame for odometry, the robot's base frame for cmd_vel).
std_msgs/Header header

# The signer's sequence, as in coverage_msgs/AgentState: strictly increasing.
uint64 sequence

# The robots whose message each tag is for, and their tags, 16 bytes each in the order of
# robot_ids: the 16-byte BLAKE2b keyed with the team's key of the canonical bytes of that
# robot's message, its id and the sequence (coverage_agents/messages/auth.py).
uint32[] robot_ids
uint8[] tags
