# A reduced study that fits about an hour on this 2-core machine (see docs/results.md for what it leaves out).
name: study_small
styles: [ph, mh]
demos: 40
training:
  steps: 1500
  set: {ckpt_every: 500, keep_checkpoints: 2, policy.method.eps: 0.1}
seeds: [0]
last_checkpoints: 2
episodes: 5
nfe_values: [1, 2, 4, 10, 100]
nfe_episodes: 6
noise_scales: [0.0, 0.5, 1.0]
demo_counts: [10, 20, 40]
eps_values: [0.1, 1.0]
heun_nfe: [2, 10]
ablation_episodes: 6
