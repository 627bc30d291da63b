# The cameras-only main job on `place` (issue 29): front (its table region, 108x72) + wrist (64x48) + joint
# history + hand, the cpu preset's keypoint encoders; demos recorded with the cameras as JPEG.
name: place_cameras
spec: docs/results/cameras/cell_sim_jpeg.yaml
demos: {episodes: 100}
training: {steps: 3000, batch_size: 256, set: {policy.inference.snap_levels: false}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
