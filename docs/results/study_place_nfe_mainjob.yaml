# Success vs NFE (the paper's Fig. 3 shape) on the middle rung, `place`, at the main job's budget (100 ph demos,
# 3000 x 256 steps, the cpu preset): TP and CFM with the ODE, DP with DDIM below 100 steps and DDPM at 100. One
# seed, one checkpoint, 20 held-out episodes per point (issue 17: TP at 1-2 NFE within 5 points of its 10 NFE
# while DDIM at 2 NFE is far below).
name: study_place_nfe_mainjob
task: place
styles: [ph]
demos: 100
training:
  steps: 3000
  batch_size: 256
  set: {ckpt_every: 1000, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 20
experiments: [nfe]
nfe_values: [1, 2, 4, 10, 100]
nfe_episodes: 20
