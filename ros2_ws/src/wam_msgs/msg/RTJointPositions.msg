# Streamed joint-position target for Barrett's ROS 2 WAM driver (topic /wam/RTJointPositionCMD).
# Only the fields the Temporal Policy bridge uses are defined here (see README.md of this package).

# stamp: when the target was computed; frame_id unused.
std_msgs/Header header

# Target joint positions, one per WAM joint in driver order (q1..q7) [rad].
float64[] joint_states

# Per-joint limit on how fast the driver moves its internal target toward joint_states [rad/s].
float64[] rate_limits
