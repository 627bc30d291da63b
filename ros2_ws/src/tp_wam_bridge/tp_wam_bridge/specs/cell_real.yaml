# The lab's Barrett WAM cell: 4-DoF WAM + 3-DoF wrist exoskeleton leader, 7-DoF WAM follower with a
# BarrettHand BH8-262, two FLIR Blackfly S USB3 cameras at 30 FPS (fixed third-person + wrist).
# Camera intrinsics are nominal: replace them with your calibration (they only matter for the simulator
# and for tools that project into the image; the policy does not use them).
name: wam_mug_hang_real
description: Barrett WAM bilateral teleoperation cell (UAlberta layout), BH8-262 hand, two Blackfly S cameras.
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
    rate_hz: 25.0
  command_topic: /bhand/command
  applied_topic: /bhand/command_applied
  applied_rate_hz: 10.0
  max_velocity_rad_s: 2.0

cameras:
  - name: front
    topic: /cameras/front/image_raw
    transport: raw
    fps: 30.0
    width: 720
    height: 540
    # The part of the front view the policy sees (x, y, width, height in native pixels), resized to the policy
    # size: set it to where the lab's table is. This one is the simulated cell's, the same fraction of the frame.
    policy_roi: [180, 135, 540, 360]
    policy_width: 108
    policy_height: 72
    intrinsics: {fx: 700.0, fy: 700.0, cx: 360.0, cy: 270.0}
    max_staleness_s: 0.1
    max_frozen_s: 1.0  # a sensor's noise changes every real frame: 1 s of identical frames is a hung driver
  - name: wrist
    topic: /cameras/wrist/image_raw
    transport: raw
    fps: 30.0
    width: 720
    height: 540
    policy_width: 64
    policy_height: 48
    intrinsics: {fx: 500.0, fy: 500.0, cx: 360.0, cy: 270.0}
    max_staleness_s: 0.1
    max_frozen_s: 1.0

state:
  - {key: follower_joint_pos, source: follower, field: position}
  - {key: hand_command_applied, source: hand_command_applied, field: velocity}

conditioning:
  low_dim:
    - {key: hand_joint_pos, source: hand, field: position}
    # The tool pose by forward kinematics of the follower's encoders (what the WAM knows; Robomimic's eef_pos):
    # without it a cameras-only policy cannot tell when the mug is down and lets go too slowly (docs/results.md).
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
  max_hand_staleness_s: 0.5

topics:
  action_chunk: /tp/action_chunk
  arbitration: /tp/arbitration
  set_mode: /tp/set_mode
  policy_status: /tp/policy_status
