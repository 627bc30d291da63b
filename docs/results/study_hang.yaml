# Table 1 on the `hang` rung, reduced to fit about 20 minutes on this 2-core machine (one seed, one checkpoint,
# 10 episodes per evaluation, 40 demos per style, half the main job's training steps). The main job's report
# shows its table1.json as one of "the other rungs".
name: study_hang
task: hang
styles: [ph, mh]
demos: 40
training:
  steps: 1500
  set: {ckpt_every: 500, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 10
experiments: [table1]
