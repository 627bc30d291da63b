# The cameras-only main job on `place` (issue 29), the current recipe: place_cam_tool.yaml's cell, demos and
# network (cell_sim with JPEG cameras: front region 108x72 + wrist 64x48 + joint history + hand + the tool pose
# from the follower's encoders; 250 demos; the cpu preset's keypoint encoders; the hand snapped to the button's
# levels at inference) trained twice as long: 6000 x 256 (1.5M samples). At 3000 steps the set-downs were 3-6 cm
# off in a fifth of the scenes; at 6000 they land (docs/results.md, fourth camera session). Training alone on 2
# cores: ~60 minutes, so this job runs ~75 minutes end to end.
name: place_cameras_6k
spec: docs/results/cameras/cell_sim_jpeg_tool.yaml
demos: {episodes: 250}
training: {steps: 6000, batch_size: 256, set: {policy.inference.snap_levels: true}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
