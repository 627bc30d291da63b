# The noise-scale ablation and data efficiency (issue 17, deliverable 3) on `place`, the rung where success is
# neither 0 nor 100 %, at the reduced study budget (ph demos only, one seed, half the main job's training
# steps, 10 episodes per point): about 20 minutes on this 2-core machine.
name: study_place_ablations
task: place
styles: [ph]
demos: 40
training:
  steps: 1500
  set: {ckpt_every: 500, keep_checkpoints: 1}
seeds: [0]
last_checkpoints: 1
episodes: 10
experiments: [noise, demos]
noise_scales: [0.0, 0.5, 1.0, 2.0]
demo_counts: [10, 20, 40]
ablation_episodes: 10
