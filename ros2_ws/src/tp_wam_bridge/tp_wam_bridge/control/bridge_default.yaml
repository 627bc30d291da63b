# Bridge defaults (tp_wam_bridge.control.config.BridgeConfig): wam_facts.md figures where it has them.
# Copy, edit and load with load_bridge_config(path); unknown keys and wrong types are errors.
# Vectors: follower = 7 joints (wam_j1..wam_j7); leader_* = J1-J4; wrist_* = the 3 exoskeleton joints.
teleop:
  follower_kp: [750.0, 1000.0, 400.0, 200.0, 10.0, 10.0, 2.5]
  follower_kd: [8.3, 8.0, 3.3, 0.8, 0.5, 0.5, 0.05]
  follower_torque_cap_nm: [25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0]
  leader_kp: [900.0, 1000.0, 400.0, 200.0]
  leader_kd: [10.0, 6.0, 3.3, 0.8]
  leader_torque_cap_nm: [25.0, 20.0, 15.0, 15.0]
  wrist_feedback_stiffness_nm_rad: 3.0
  wrist_feedback_damping_nms_rad: 0.05
  wrist_feedback_cap_nm: [2.0, 2.0, 2.0]
  wrist_ik_iterations: 3
  wrist_ik_max_damping: 0.08
  wrist_ik_singular_value: 0.15
  wrist_ik_max_step_rad: 0.3
  wrist_max_velocity_rad_s: 3.0
  link_timeout_s: 0.02
  relink_after_s: 0.01
  sync_velocity_rad_s: [0.5, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0]
  sync_min_s: 0.2
  sync_max_acceleration_rad_s2: [8.0, 8.0, 8.0, 8.0, 15.0, 15.0, 15.0]
  sync_max_jerk_rad_s3: [100.0, 100.0, 100.0, 100.0, 200.0, 200.0, 200.0]
  leader_engage_tolerance_rad: 0.1
  leader_engage_ramp_s: 0.25
executor:
  kp: [140.0, 140.0, 120.0, 120.0, 5.0, 5.0, 5.0]
  kd: [3.0, 3.0, 1.5, 0.8, 0.05, 0.05, 0.05]
  torque_cap_nm: [8.0, 8.0, 5.0, 5.0, 0.9, 0.9, 0.5]
  max_deviation_rad: 0.05
  max_velocity_rad_s: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  max_acceleration_rad_s2: [10.0, 10.0, 10.0, 10.0, 20.0, 20.0, 20.0]
  max_jerk_rad_s3: [200.0, 200.0, 200.0, 200.0, 400.0, 400.0, 400.0]
  chunk_timeout_s: 1.5  # receding horizon: a chunk is in use for its 8 executed rows (0.8 s)
  used_up_grace_s: 0.2  # HOLD this long after the last executed row without a successor
  future_tolerance_s: 0.05
  limit_tolerance_rad: 0.05
  limit_margin_rad: 0.01
  min_future_rows: 1
  # The tracking law (executor.py): integral with anti-windup, friction and inertia feed-forward (issue 14).
  ki: [140.0, 140.0, 120.0, 120.0, 10.0, 10.0, 10.0]
  integral_limit_nm: [2.0, 3.0, 1.5, 2.0, 0.3, 0.3, 0.15]
  integral_band_rad: [0.03, 0.03, 0.03, 0.03, 0.08, 0.08, 0.08]
  integral_min_authority: 0.9
  friction_coulomb_nm: [1.0, 1.0, 0.5, 0.5, 0.1, 0.1, 0.05]  # the simulated cell's; on the cell: identified values
  friction_viscous_nm_s: [1.5, 1.5, 0.8, 0.8, 0.15, 0.15, 0.05]
  friction_velocity_band_rad_s: 0.02
  inertia_feedforward: true
  feedforward_cap_fraction: 0.5
hold:
  kp: [750.0, 1000.0, 400.0, 200.0, 10.0, 10.0, 2.5]
  kd: [8.3, 8.0, 3.3, 0.8, 0.5, 0.5, 0.05]
  torque_cap_nm: [25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0]
  max_acceleration_rad_s2: [8.0, 8.0, 8.0, 8.0, 15.0, 15.0, 15.0]
  max_jerk_rad_s3: [100.0, 100.0, 100.0, 100.0, 200.0, 200.0, 200.0]
arbitration:
  rate_hz: 10.0
  initial_mode: TELEOP
  takeover_tau_max_nm: [7.0, 5.0, 3.0, 2.0]
  authority_normalized: true
  takeover_authority: 0.25
  push_filter_s: 0.02
  push_model_compensation: true
  push_accel_filter_s: 0.01
  push_deadband_nm: [1.0, 1.0, 0.5, 0.5]
  gain_ramp_s: 0.2
  auto_resume_teleop: true
  follower_timeout_s: 0.05
  policy_timeout_s: 0.4  # HOLD when the policy node's status stops (killed or hung); 0: no check
hand: {max_velocity_rad_s: null, command_timeout_s: 0.0}
loop: {rate_hz: null, spin_s: 0.0004, record_cycles: 60000, late_threshold_s: 0.002, cpu: null, realtime_priority: null,
       gc_control: true}
