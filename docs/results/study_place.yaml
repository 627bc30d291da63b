# Table 1 on the `place` rung, reduced to fit about 20 minutes on this 2-core machine (one seed, one checkpoint,
# 10 episodes per evaluation, 40 demos per style, half the main job's training steps). The main job's report
# shows its table1.json as one of "the other rungs".
name: study_place
task: place
styles: [ph, mh]
demos: 40
training:
  steps: 1500
  set: {ckpt_every: 500, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 10
experiments: [table1, nfe]
# place is the middle rung: success vs NFE (the paper's Fig. 3 shape) on the ph trainings above.
nfe_values: [1, 2, 10]
nfe_episodes: 10
