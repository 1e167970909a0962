# Per-agent coverage diagnostics on /coverage/status: one message per control tick, or in real
# time with the agent parameter status_period one per that much sim time and at once when
# what it counts or says beyond the step changes (docs/architecture.md). Meant for recording,
# analysis and visualization; no controller subscribes to it.

# header.stamp is the control tick the diagnostics describe (sim time). header.frame_id is
# the world frame the cell and the centroid are expressed in.
std_msgs/Header header

uint32 robot_id
uint64 tick

# The robot's Voronoi cell V_i as computed by the robot itself from the neighbour states it
# had, in the world frame [m], counter-clockwise, not closed (last vertex != first). Empty
# if the agent had no valid pose yet. (geometry_msgs/Point32 stores float32.)
geometry_msgs/Polygon cell

# Mass M_Vi of the cell under the density phi [density units * m^2] (11).
float64 cell_mass

# Centroid C_Vi of the cell, world frame [m]; z is 0.
geometry_msgs/Point centroid

# |p_i - C_Vi| [m], the distance from the robot to its centroid.
float64 position_error

# The robot's term of the coverage functional H (10) [density units * m^4].
float64 cell_cost

# Number of neighbour states used for the cell (after staleness and range filtering).
uint32 neighbour_count

# True when the cell is certified exact (Cortes et al. 2004): every neighbour within twice the
# cell's radius about p_i was known, so the cell equals the one computed from all robots.
bool cell_exact

# Desired velocities from the kinematic law [m/s], [rad/s].
float64 v_desired
float64 w_desired

# Number of repulsing neighbours (within R_r) this tick; 0 when avoidance is off.
uint32 repulsing_neighbours

# Wall-clock time spent computing this step (cell + centroid + control law) [s].
float64 compute_time

# Input messages rejected so far by this agent (NaN, stale, malformed, wrong frame, ...).
uint64 rejected_messages

# Why this step braked instead of covering (e.g. the own odometry states no robot can have);
# empty when the step covered. A braking step commands v = w = 0.
string braking

# Measured interval since the previous odometry of this robot [s, sim time]; 0 for the
# first. The finite differences of the step use it (not the nominal period).
float64 step_interval

# Age of the oldest neighbour state known at this step [s, sim time]: how stale the
# information behind the cell is (0 in lockstep).
float64 max_neighbour_age

# The density this step integrated: the stamp of the /coverage/density message in force
# [s, the clock of header.stamp] (0 for the density of the agent's parameters) and how many
# densities the agent has adopted since it started (0: its parameters' one).
float64 density_stamp
uint32 density_changes

# Correctly signed states with this robot's id that it did not send, so far (its key leaked,
# or a second process runs with its id; docs/security.md). Non-zero: impersonated.
uint64 impersonations

# Robots this agent treats as suspect at this step: correctly signed states of theirs came
# from two places at once (a motion faster than the robot can move), or they report being
# impersonated. Every position claimed for them is kept as an obstacle.
uint32[] suspect_robots

# Of rejected_messages: states whose authentication failed (unsigned, a wrong tag, replayed,
# a robot outside the key's team) and signed states that would have the robot move faster
# than its speed limit since its last accepted one.
uint64 rejected_unauthenticated
uint64 rejected_implausible

# Writers matched to this robot's odometry reader (1: its driver only; more are reported, and
# with authentication only the odometry its driver signed is used).
uint32 odometry_writers

# Authentication, as in AgentState.
uint64 sequence
uint8[16] tag
