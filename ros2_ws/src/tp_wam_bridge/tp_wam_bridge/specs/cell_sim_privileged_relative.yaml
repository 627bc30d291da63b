# PRIVILEGED observation of the simulated WAM cell, with RELATIVE scene values: cell_sim_privileged plus the
# scene seen from where it matters (tp_wam_bridge.sim.scene_state): the hand's grasp point in the mug's frame,
# the mug from the coaster (place) and the handle hole in the peg's frame (hang), as Robomimic's `object` keys
# carry the gripper-to-object position beside the object's pose. Like cell_sim_privileged, no real cell can
# give a policy these values: a checkpoint of this spec runs only on the simulated cell.
name: wam_mug_hang_sim_privileged_relative
description: Simulated Barrett WAM cell observed through the privileged true scene state with its relative values (no cameras).
policy_rate_hz: 10.0
control_rate_hz: 500.0

follower:
  topic: /follower/joint_states
  joints: [wam_j1, wam_j2, wam_j3, wam_j4, wam_j5, wam_j6, wam_j7]
  rate_hz: 500.0
leader:
  topic: /leader/joint_states
  joints: [wam_j1, wam_j2, wam_j3, wam_j4, wrist_j1, wrist_j2, wrist_j3]
  rate_hz: 500.0
hand:
  state:
    topic: /bhand/joint_states
    joints: [bhand_spread, bhand_f1, bhand_f2, bhand_f3]
    rate_hz: 50.0
  command_topic: /bhand/command
  applied_topic: /bhand/command_applied
  applied_rate_hz: 50.0
  max_velocity_rad_s: 2.0

# The simulator's true scene state (privileged: no real cell measures it; tp_wam_bridge.sim.scene_state).
# Recorded in every simulated demo bag; this spec's policy reads it (conditioning.low_dim scene_state).
# One list for every task: values a task does not have (coaster outside place, tree outside hang) are 0.
scene:
  topic: /sim/scene_state
  joints: [mug_x, mug_y, mug_z, mug_handle_x, mug_handle_y, mug_handle_z, mug_up_x, mug_up_y, mug_up_z,
           coaster_x, coaster_y, peg_x, peg_y, peg_z, peg_dir_x, peg_dir_y,
           grasp_in_mug_x, grasp_in_mug_y, grasp_in_mug_z, mug_from_coaster_x, mug_from_coaster_y,
           hole_along_peg, hole_across_peg, hole_above_peg]
  rate_hz: 50.0

cameras:
  - name: front
    topic: /cameras/front/image_raw
    transport: raw
    fps: 30.0
    width: 320
    height: 240
    policy_width: 96
    policy_height: 96
    intrinsics: {fx: 280.0, fy: 280.0, cx: 160.0, cy: 120.0}
    max_staleness_s: 0.1
  - name: wrist
    topic: /cameras/wrist/image_raw
    transport: raw
    fps: 30.0
    width: 320
    height: 240
    policy_width: 96
    policy_height: 96
    intrinsics: {fx: 220.0, fy: 220.0, cx: 160.0, cy: 120.0}
    max_staleness_s: 0.1

# s_t = follower joint positions (7) + applied hand command velocities (2) = 9 values.
state:
  - {key: follower_joint_pos, source: follower, field: position}
  - {key: hand_command_applied, source: hand_command_applied, field: velocity}

conditioning:
  low_dim:
    - {key: hand_joint_pos, source: hand, field: position}
    - {key: scene_state, source: scene, field: position}
  cameras: []

windows:
  horizon: 16
  overlap: 2
  execute: 8
  obs_window: 2
  max_pad_before: 15
  max_pad_after: 15

resample:
  joints: interpolate
  stamps: header
  max_joint_gap_s: 0.05
  max_hand_staleness_s: 0.25

topics:
  action_chunk: /tp/action_chunk
  arbitration: /tp/arbitration
  set_mode: /tp/set_mode
  policy_status: /tp/policy_status
  task_status: /sim/task_status
