# hang6k_near_s0.yaml with training seed 1 (same demos and dataset, cp -al from hang6k_near_s0)
spec: cell_sim_privileged_relative
demos: {episodes: 150, teleop: {hang_approach_offset_m: 0.04}}
training:
  steps: 6000
  batch_size: 256
  seed: 1
  set: {data.history_noise.offset: 0, data.history_noise.jitter: 0, policy.inference.snap_levels: false}
student: null
replay_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
  - {method: temporal, nfe: 1, episodes: 30}
