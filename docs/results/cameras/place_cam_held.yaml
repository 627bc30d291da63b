# The cameras-only main job on `place` (issue 29), the current recipe: place_cam_6k.yaml's cell, demos and network
# (cell_sim with JPEG cameras: front region 108x72 + wrist 64x48 + joint history + hand + the tool pose from the
# follower's encoders; 250 demos; the cpu preset's keypoint encoders; 6000 x 256 samples) on
# the built-in cell_sim_jpeg_held, whose state reads the hand command as the last press held (a step 0 -> close ->
# open) instead of the applied pulse: on the pulse the open press was averaged away and the hand hovered, closed,
# over the coaster. Seed 0: 58/60 held-out scenes (the pulse: 47/60; docs/results.md, fifth camera session).
# Training alone on 2 cores ~45-55 minutes, so this job runs ~70 minutes end to end; place_cam_held_3k.yaml fits
# 45 minutes and places 15/30.
name: place_cameras_held
spec: cell_sim_jpeg_held
demos: {episodes: 250}
training: {steps: 6000, batch_size: 256, set: {policy.inference.snap_levels: true}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
