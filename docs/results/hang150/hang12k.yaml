# hang, the paper's real experiment: 150 ph demos, 12000 x 256 (4x the main job), no history augmentation
spec: cell_sim_privileged
demos: {episodes: 150}
training:
  steps: 12000
  batch_size: 256
  set: {data.history_noise.offset: 0, data.history_noise.jitter: 0, policy.inference.snap_levels: false}
student: null
replay_episodes: 10
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
  - {method: temporal, nfe: 1, episodes: 30}
  - {method: temporal, nfe: 2, episodes: 10}
  - {method: temporal, nfe: 4, episodes: 10}
