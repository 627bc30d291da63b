# Table 1 on `lift` with twice the main job's training steps (100 ph demos, 6000 x 256, the cpu preset), one
# seed, one checkpoint, 20 episodes per evaluation: at 3000 steps TP 19/20, CFM 20/20 and DP (DDPM 100 steps)
# 12/20 (study_lift_mainjob.yaml); does DP reach the study's 90 % with more training? (issue 17)
name: study_lift_6000
task: lift
styles: [ph]
demos: 100
training:
  steps: 6000
  batch_size: 256
  set: {ckpt_every: 2000, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 20
experiments: [table1]
