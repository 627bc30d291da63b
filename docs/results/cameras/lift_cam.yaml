# The cameras-only main job on `lift` (issue 29): place_cam.yaml's cell (cell_sim, both cameras JPEG), encoders and
# training on the easiest rung: grasp the mug around its body and hold it up.
name: lift_cameras
spec: docs/results/cameras/cell_sim_jpeg.yaml
sim: {task: lift}
demos: {episodes: 100}
training: {steps: 3000}
student: null
replay_episodes: 0
ros_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
