# hang6k_s0.yaml with the relative privileged scene values (cell_sim_privileged_relative: the grasp point in the
# mug frame, the handle hole in the peg frame); its own demos (the bags record the spec's scene values), the
# same 150 demo seeds and 30 held-out scenes.
spec: cell_sim_privileged_relative
demos: {episodes: 150}
training:
  steps: 6000
  batch_size: 256
  seed: 0
  set: {data.history_noise.offset: 0, data.history_noise.jitter: 0, policy.inference.snap_levels: false}
student: null
replay_episodes: 0
runs:
  - {method: temporal, nfe: 10, episodes: 30, outcome_videos: true, contact_sheet: true}
  - {method: temporal, nfe: 1, episodes: 30}
