# A chunk of future setpoints produced by the policy (Temporal Policy's x1, un-normalized).
#
# Row timing: row i is meant for time  header.stamp + (i - first_future_index + 1) * step_period_s.
# Rows before first_future_index re-predict states that were already observed (the overlap o);
# with H = 16 and o = 2, row 2 is the first step after the observation time.

# stamp: time of the OBSERVATION the chunk was computed from (not the publish time) [ROS time];
# frame_id: unused (joint space).
std_msgs/Header header

# Names of the dof columns, in column order, e.g. wam_j1..wam_j7, bhand_spread_vel, bhand_grasp_vel.
string[] joint_names

# H: number of rows (time steps) in the chunk [steps].
uint32 horizon

# D: number of columns per row; equals the length of joint_names.
uint32 dof

# Time between consecutive rows [s] (0.1 at the 10 Hz policy rate).
float64 step_period_s

# The H x D values, row-major: positions[i * dof + j] is row i, column j.
# Arm columns: joint positions [rad]. Hand columns: commanded hand velocities [rad/s] (see HandCommand).
float64[] positions

# Index of the first row that lies in the future of the observation (= the overlap o) [row index].
uint32 first_future_index

# K: how many rows, counted from first_future_index, the executor plays before it expects a new chunk [steps].
uint32 execute_steps

# Monotonic counter per policy process; lets receivers detect drops and reordering.
uint64 sequence

# Measured time from the observation stamp to publishing this chunk [s].
float64 inference_latency_s
