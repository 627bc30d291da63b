# Which source commands the follower arm, and why. Published by the bridge on change and at 10 Hz
# (transient-local durability, so late joiners get the current mode).

# Modes.
uint8 TELEOP=0   # the leader arm drives the follower (bilateral coupling)
uint8 POLICY=1   # the chunk executor drives the follower; the leader follows the follower
uint8 HOLD=2     # the follower holds its last commanded position (stale/invalid chunk, link loss, on request)
uint8 ESTOP=3    # latched emergency stop; only an explicit reset (SetMode.reset_estop) leaves it

# stamp: time of this arbitration step [ROS time]; frame_id unused.
std_msgs/Header header

# Current mode (one of the constants above).
uint8 mode

# Mode most recently requested through SetMode (one of the constants above).
uint8 requested_mode

# Human-readable reason for the last mode change, e.g. "chunk stale: age 0.62 s > 0.50 s".
string reason

# Monotonic time of the last mode change, as a ROS stamp [ROS time].
builtin_interfaces/Time last_change

# Number of mode changes since the bridge started.
uint32 transitions

# True while fresh leader state arrives (no gap longer than the link timeout, 20 ms by default).
bool leader_linked

# Age of the newest valid action chunk: now minus its observation stamp [s]; negative when none was received.
float64 chunk_age_s

# Operator takeover measure in [0, 1]: 0 = no push on the leader, 1 = at the takeover threshold.
float64 takeover

# Policy authority in [0, 1] applied to the policy's command (1 = full authority).
float64 policy_authority

# Chunks rejected since start (stale, malformed, out of limits); the reason of the last one is logged.
uint32 rejected_chunks
