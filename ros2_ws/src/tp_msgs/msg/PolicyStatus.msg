# The policy node's state, published at every tick it runs (10 Hz): the bridge's liveness signal for the
# policy (POLICY holds when these stop coming: arbitration.policy_timeout_s, 0.4 s) and, for whoever watches,
# when the next chunk comes and why none comes.

# stamp: the node's clock at the tick [ROS time]; frame_id unused.
std_msgs/Header header

# Ticks since the node was activated.
uint64 tick

# True when this tick published an ActionChunk.
bool published

# Sequence number of the newest chunk published (-1: none yet).
int64 last_sequence

# The replanning schedule: "execute" (receding horizon: a new chunk when the K executed rows of the newest one
# are about to run out) or "tick" (a new chunk at every tick).
string replan

# Time from this tick until the last executed row of the newest chunk [s] (NaN: no chunk yet).
float64 time_left_s

# execute: the next inference starts at the first tick where time_left_s is below this [s].
float64 replan_lead_s

# Running estimate of the observation-to-publish delay of a chunk [s] (NaN: no chunk yet).
float64 expected_delay_s

# Why this tick gave no chunk although one was due ('' when there is none, or when none was due).
string problem
