# The simulated cell's task, judged by the scene's own test (the closed-loop evaluation's), published at 10 Hz and
# on every change: what a user watching `ros2 topic echo /sim/task_status` or a bag sees of an episode.

# stamp: simulated time [ROS time]; frame_id unused.
std_msgs/Header header

# Task of the ladder: lift, place or hang.
string task

# Scene seed of this episode.
uint32 seed

# Furthest phase reached (hang: none, grasped, carried, aligned, hung; place: none, grasped, carried,
# over_coaster, placed; lift: none, grasped, lifted, held) and its index in that list.
string phase
uint32 phase_index

# The mug: on_table, grasped, hung, fallen, off_table.
string mug_state

# The task's success test holds now.
bool success_now

# The episode has ended (success held for success_hold_s, or the mug fell off the table); never set again false.
bool done

# Whether it ended in success.
bool success

# Why it ended ('' while it runs), e.g. "mug placed on the coaster", "mug fell off the table".
string end_reason

# Simulated time since the scene started [s].
float64 elapsed_s
