# place_cam.yaml with 250 demos (250 coaster positions where 100 gave 90 to learn from); the same training
name: place_cameras_250
spec: docs/results/cameras/cell_sim_jpeg.yaml
demos: {episodes: 250}
training: {steps: 3000, batch_size: 256, set: {policy.inference.snap_levels: false}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
