# Table 1 on the `lift` rung at the main job's budget (100 ph demos, 3000 x 256 steps, the cpu preset), one seed,
# one checkpoint, 20 episodes per evaluation: does every method reach 90 % on the easiest rung? (issue 17)
name: study_lift_mainjob
task: lift
styles: [ph]
demos: 100
training:
  steps: 3000
  batch_size: 256
  set: {ckpt_every: 1000, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 20
experiments: [table1]
