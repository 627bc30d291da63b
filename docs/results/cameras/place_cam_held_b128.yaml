# The cameras-only main job on `place` (issue 29) within the 45-minute budget: place_cam_held.yaml's cell, demos,
# network and 6000 optimizer steps with the cosine schedule, at batch 128 instead of 256 (768k samples, the
# 3000 x 256 job's cost). The 3000 x 256 job (place_cam_held_3k.yaml) placed 15/30 where step 3000 of the
# 6000 x 256 run placed 28/30: this recipe keeps the steps and halves the samples.
name: place_cameras_held_b128
spec: cell_sim_jpeg_held
demos: {episodes: 250}
training: {steps: 6000, batch_size: 128, set: {policy.inference.snap_levels: true}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
