# Velocity command for a BarrettHand BH8-262 (the hand's real-time velocity mode).

# stamp: time the command was issued (teleop device) or applied (bridge) [ROS time]; frame_id unused.
std_msgs/Header header

# Spread joint velocity [rad/s]; positive opens the spread angle (fingers 1 and 2 rotate apart).
float64 spread_velocity_rad_s

# Grasp velocity of all three fingers' proximal joints [rad/s]; positive closes, negative opens.
float64 grasp_velocity_rad_s
