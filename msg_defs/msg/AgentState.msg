# What one robot tells its neighbours about itself, once per control tick, on
# /coverage/agent_states. Neighbours use it to compute their own Voronoi cells (Assumption 2 of
# the paper) and, within the detection radius, the repulsive potential.

# header.stamp is the time of the pose below (the odometry stamp of the tick it describes,
# sim time). header.frame_id is the world frame the pose is expressed in, e.g. "world".
std_msgs/Header header

# Unique id of the robot (the index in /robot_<id>), and its name (its namespace, "robot_<id>").
uint32 robot_id
string name

# Control tick index this state describes (0 at the first odometry).
uint64 tick

# Planar pose of the robot's point C in the world frame.
float64 x       # [m]
float64 y       # [m]
float64 theta   # [rad] heading from the world X axis, in (-pi, pi]

# Body-frame velocities.
float64 v       # [m/s] forward speed
float64 w       # [rad/s] yaw rate, counter-clockwise positive

# Physical radius of the robot's disk [m] (r in the paper).
float64 radius

# True while this robot sees correctly signed states with its own id that it did not send (its
# key leaked, or a second process runs with its id): its team then treats the id as suspect and
# keeps every position claimed for it as an obstacle (docs/security.md).
bool impersonated

# Authentication (docs/security.md). sequence: this robot's message counter, strictly
# increasing over its life and across restarts (the microseconds of its wall clock since the
# Unix epoch, or one more than its previous message's). tag: the 16-byte BLAKE2b keyed with
# the team's key of the robot id, the sequence and every field above as little-endian CDR
# with zero padding (coverage_agents/messages/auth.py; bags of earlier versions carry tags of
# the fields packed, or the first 16 bytes of HMAC-SHA256, which the analysis still reads).
# Both zero when the sender does not sign.
uint64 sequence
uint8[16] tag
