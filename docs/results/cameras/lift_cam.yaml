# The cameras-only main job on `lift` (issue 29), place_cam_tool.yaml's cell and recipe (cell_sim with the tool
# pose, both cameras JPEG; the hand snapped to the button's levels) on the easiest rung: grasp the mug around its
# body and hold it up. Measured 2026-12-24: 30/30 held out (seed 0, this job end to end, 42 min beside other work)
# and 28/30 (training seed 1): docs/results.md "Cameras-only `lift` 30/30".
name: lift_cameras
spec: docs/results/cameras/cell_sim_jpeg_tool.yaml
sim: {task: lift}
demos: {episodes: 100}
training: {steps: 3000, batch_size: 256, set: {policy.inference.snap_levels: true}}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
