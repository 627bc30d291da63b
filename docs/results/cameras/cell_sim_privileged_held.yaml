# Diagnostic (issue 29, seventh session): cell_sim_jpeg_held with the simulator's world-frame scene state in place of
# the cameras, to convert the cameras-only hang job's own bags: same demos, same recipe, only the observation differs.
# Converts any bag of the simulated cell (they record /sim/scene_state); a checkpoint of it runs only there.
#   python tools/convert_bags.py <hang job>/demos --spec docs/results/cameras/cell_sim_privileged_held.yaml --out d.hdf5
name: wam_mug_hang_sim_privileged_held
description: Simulated WAM cell, the cameras-only cell's layout observed through the true scene state instead of the cameras (diagnostic).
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
           coaster_x, coaster_y, peg_x, peg_y, peg_z, peg_dir_x, peg_dir_y]
  rate_hz: 50.0

cameras:
  - name: front
    topic: /cameras/front/image_raw/compressed
    transport: compressed
    fps: 30.0
    width: 320
    height: 240
    # The table (mug, coaster, tree, the hand above them) at 0.45 px per native px: the mug ~7 px wide, where the
    # whole frame at 96x96 made it 5 px and the old 48x48 encoder input 2-3 px.
    policy_roi: [80, 60, 240, 160]
    policy_width: 108
    policy_height: 72
    intrinsics: {fx: 280.0, fy: 280.0, cx: 160.0, cy: 120.0}
    max_staleness_s: 0.1
  - name: wrist
    topic: /cameras/wrist/image_raw/compressed
    transport: compressed
    fps: 30.0
    width: 320
    height: 240
    # The wrist view is near: the handle and the mug stay large at a fifth of the native size, aspect kept.
    policy_width: 64
    policy_height: 48
    intrinsics: {fx: 220.0, fy: 220.0, cx: 160.0, cy: 120.0}
    max_staleness_s: 0.1

# s_t = follower joint positions (7) + the held hand command velocities (2) = 9 values.
state:
  - {key: follower_joint_pos, source: follower, field: position}
  # the hand command held (the last press), a step where the applied one is a pulse (held_command)
  - {key: hand_command_held, source: hand_command_applied, field: held}

conditioning:
  low_dim:
    - {key: hand_joint_pos, source: hand, field: position}
    # the tool pose by forward kinematics of the follower's encoders (what the WAM knows; Robomimic's eef_pos)
    - {key: follower_tool_pose, source: follower_tool, field: position}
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
