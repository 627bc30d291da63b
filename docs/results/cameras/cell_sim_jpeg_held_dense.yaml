# Diagnostic (issue 29, eighth session): cell_sim_jpeg_held with denser policy inputs: the front region at its native
# density (160 x 100 for the 160 x 100 px region, where the default makes it 108 x 72) and the wrist at 96 x 72 (64 x 48).
# Converts the cameras-only hang job's own bags (same JPEG topics):
#   python tools/convert_bags.py <hang job>/demos --spec docs/results/cameras/cell_sim_jpeg_held_dense.yaml --out d.hdf5
# Measured with the job's train_config (6000 x 128, seed 0): hung 1/30, grasped 6/30 (the default inputs: 0/30, 5/30);
# step latency median 16.7 ms, p95 38.6 ms beside a training (docs/results.md, eighth camera session).
# The simulated WAM cell (tp_wam_bridge.sim): same topics and layout as the real cell, so bags,
# datasets and checkpoints move between the two unchanged.
name: wam_mug_hang_sim_dense
description: Simulated Barrett WAM leader/follower cell with a BH8-262 hand, mug-hang scene, two synthetic cameras.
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
# Recorded in every simulated demo bag; this spec's policy does not read it (cell_sim_privileged does).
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
    # The table (mug, coaster, tree, the hand above them) at the native density: 1 px per native px.
    policy_roi: [80, 60, 240, 160]
    policy_width: 160
    policy_height: 100
    intrinsics: {fx: 280.0, fy: 280.0, cx: 160.0, cy: 120.0}
    max_staleness_s: 0.1
  - name: wrist
    topic: /cameras/wrist/image_raw/compressed
    transport: compressed
    fps: 30.0
    width: 320
    height: 240
    # The wrist view at 0.3 of the native size, aspect kept.
    policy_width: 96
    policy_height: 72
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
  cameras: [front, wrist]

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
