# The cameras-only main job on `place` (issue 29), the current recipe: cell_sim (front region 108x72 + wrist 64x48
# + joint history + hand + the tool pose from the follower's encoders) with the cameras recorded as JPEG; 250
# demos; the cpu preset's keypoint encoders; the hand's chunk values snapped to the button's levels at inference
# (a half-hearted "open" is a "stop", never a slow drift that drops the mug).
name: place_cameras_tool
spec: docs/results/cameras/cell_sim_jpeg_tool.yaml
demos: {episodes: 250}
training: {steps: 3000, batch_size: 256, set: {policy.inference.snap_levels: true}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
