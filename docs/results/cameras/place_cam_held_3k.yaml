# The cameras-only main job on `place` (issue 29) with the hand command held: place_cam_tool.yaml's cell, demos,
# network and 3000 x 256 samples, on the built-in cell_sim_jpeg_held, whose state reads the hand command as the
# last press held (a step 0 -> close -> open) instead of the applied pulse. On the pulse, chunks blurred the open
# press to -0.3..-0.7 rad/s where the press is -1.5 and the hand hovered, closed, over the coaster
# (docs/results.md, fifth camera session). The bags are the same: only the conversion reads them differently.
# Measured: 42 minutes end to end alone on 2 cores (the 45-minute budget), and 15/30: no hover, but set-downs 3-5 cm
# off; place_cam_held.yaml (6000 steps, ~70 minutes) placed 58/60 for the same seed.
name: place_cameras_held_3k
spec: cell_sim_jpeg_held
demos: {episodes: 250}
training: {steps: 3000, batch_size: 256, set: {policy.inference.snap_levels: true}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
