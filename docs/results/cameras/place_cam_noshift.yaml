# place_cam.yaml without the random shift (policy.encoder.shift_px 0): the same demos and dataset (cp -al)
name: place_cameras_noshift
spec: docs/results/cameras/cell_sim_jpeg.yaml
demos: {episodes: 100}
training: {steps: 3000, batch_size: 256, set: {policy.inference.snap_levels: false, policy.encoder.shift_px: 0}}
cores: 2
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
