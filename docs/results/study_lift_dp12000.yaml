# Table 1 on the `lift` rung with each method at its own budget (issue 17, "on lift every method >= 90 %"):
# TP and CFM at the main job's 3000 x 256, DP (DDPM) at 12000 x 256 (measured outside the study: 19/20 at 12000,
# 15/20 at 6000, 12/20 at 3000). 100 ph demos, one seed, one checkpoint, 20 episodes per evaluation.
name: study_lift_dp12000
task: lift
styles: [ph]
demos: 100
training:
  steps: 3000
  method_steps: {ddpm: 12000}
  batch_size: 256
  set: {ckpt_every: 1000, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 20
experiments: [table1]
