# `hang` with cameras only (issue 29): the paper's real experiment (150 ph demos), on the main job's camera cell
# (cell_sim_jpeg_held) and recipe (6000 x 128, the hand snapped to the button's levels), with what helped the
# privileged `hang` rows (docs/results.md "`hang`: relative scene values and an operator who corrects"): the
# operator arriving up to 4 cm off the peg's axis and correcting, history augmentation off. One training seed at
# a time on one core (threads 1, one demo worker), a second job beside it.
# Measured 2026-12-25 (seed 0, 4005 s beside another training): hung 0/30, grasped 5/30; the same bags converted
# with the scene state in place of the cameras (cell_sim_privileged_held.yaml) and trained alike: hung 20/30,
# grasped 26/30 (docs/results.md, seventh camera session).
name: hang_cameras
spec: cell_sim_jpeg_held
sim: {task: hang}
demos: {episodes: 150, workers: 1, teleop: {hang_approach_offset_m: 0.04}}
training:
  steps: 6000
  batch_size: 128
  seed: 0
  threads: 1
  set: {data.history_noise.offset: 0, data.history_noise.jitter: 0, policy.inference.snap_levels: true}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
