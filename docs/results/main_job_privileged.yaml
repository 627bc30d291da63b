# The privileged main job (the default until 2026-12-25): `place` on the simulator's true scene state
# (`cell_sim_privileged`: mug, coaster and peg poses, no camera), 100 demos, 3000 x 256, the one-step student and
# the NFE sweep. No real cell measures that state: it shows the learner on what the cameras have to recover.
# Measured: 86/90 over three training seeds at 10 NFE, the student 82/90 at 1 NFE (docs/results.md); ~15 minutes
# on two cores. `make demo ARGS="--config docs/results/main_job_privileged.yaml"`.
name: privileged
spec: cell_sim_privileged
demos: {episodes: 100}
training:
  steps: 3000
  batch_size: 256
  set: {policy.inference.snap_levels: false}
student: {rounds: 2, rollout_episodes: 20, steps: 300}
replay_episodes: 10
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
  - {method: temporal, nfe: 1, episodes: 30}
  # before the 2 and 4 NFE runs: the student's evaluation ends the job's longest chain
  - {method: temporal, nfe: 1, episodes: 30, student: true}
  - {method: temporal, nfe: 2, episodes: 10}
  - {method: temporal, nfe: 4, episodes: 10}
