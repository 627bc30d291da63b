# The project's current results, one row each; README's status table and docs/results.md's current table are
# rendered from this file (python tools/status_table.py --write) and tests/pipeline/test_status.py checks them.
# Edit a row when a newer measurement replaces it; what it replaced stays in docs/results.md's history.
rows:
  - {task: place, spec: cell_sim_privileged, method: TP, nfe: 10, path: lockstep, successes: 86, episodes: 90,
     note: "3 training seeds x 30 held-out scenes", date: "2026-12-23", machine: 2-vCPU AMD EPYC,
     budget: "100 demos, 3000 x 256", reproduce: "`tools/demo.py --config docs/results/main_job_privileged.yaml` (seeds 1, 2: `training: {seed: N}`)"}
  - {task: place, spec: cell_sim_privileged, method: TP one-step student, nfe: 1, path: lockstep, successes: 82,
     episodes: 90, note: "3 seeds x 30; on-policy distillation, 2 rounds", date: "2026-12-23",
     machine: 2-vCPU AMD EPYC, budget: "+ 2 x 300 steps", reproduce: "`tools/demo.py --config docs/results/main_job_privileged.yaml`"}
  - {task: place, spec: cell_sim_privileged, method: TP, nfe: 1, path: lockstep, successes: 45, episodes: 90,
     note: "3 seeds x 30", date: "2026-12-23", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/demo.py --config docs/results/main_job_privileged.yaml`"}
  - {task: place, spec: cell_sim_privileged, method: TP, nfe: 10, path: lockstep, successes: 19, episodes: 20,
     note: "the main job's checkpoint of 2026-12-24 on its 20 ROS scenes (28/30 on its 30); receding horizon, backend auto",
     date: "2026-12-24", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/demo.py --config docs/results/main_job_privileged.yaml` (report: eval/temporal_nfe10)"}
  - {task: place, spec: cell_sim_privileged, method: TP, nfe: 10, path: over ROS, successes: 19, episodes: 20,
     note: "the same checkpoint and scenes: sim_cell + bridge + policy node, sim time, delay median 14 ms",
     date: "2026-12-24", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/demo.py --config docs/results/main_job_privileged.yaml` with ROS sourced (eval/over_ros), or `tools/ros_evaluate.py --ckpt runs/demo/train/temporal --episodes 20`"}
  - {task: place, spec: cell_sim_privileged, method: demos replayed, nfe: null, path: over ROS, successes: 20,
     episodes: 20, note: "through the policy node (`replay_demo:=`), their own scenes", date: "2026-12-24",
     machine: 2-vCPU AMD EPYC, budget: "-", reproduce: "`tools/ros_evaluate.py --replay-demos runs/demo/data/demos.hdf5`"}
  - {task: lift, spec: cell_sim_privileged, method: TP, nfe: 10, path: lockstep, successes: 20, episodes: 20,
     note: "Table 1, one seed", date: "2026-12-23", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/study.py --config docs/results/study_lift_dp12000.yaml`"}
  - {task: lift, spec: cell_sim_privileged, method: CFM, nfe: 10, path: lockstep, successes: 20, episodes: 20,
     note: "Table 1, one seed", date: "2026-12-23", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/study.py --config docs/results/study_lift_dp12000.yaml`"}
  - {task: lift, spec: cell_sim_privileged, method: DP (DDPM), nfe: 100, path: lockstep, successes: 19, episodes: 20,
     note: "Table 1, one seed", date: "2026-12-23", machine: 2-vCPU AMD EPYC, budget: "100 demos, 12000 x 256",
     reproduce: "`tools/study.py --config docs/results/study_lift_dp12000.yaml`"}
  - {task: hang, spec: cell_sim_privileged_relative, method: TP, nfe: 10, path: lockstep, successes: 67, episodes: 90,
     note: "hung; grasped 79/90; 3 seeds x 30; demos with an operator up to 4 cm off the peg's axis",
     date: "2026-12-23", machine: 2-vCPU AMD EPYC, budget: "150 demos, 6000 x 256",
     reproduce: "`tools/demo.py --task hang --config docs/results/hang150/hang6k_near_s0.yaml` (s1, s2)"}
  - {task: hang, spec: cell_sim_privileged, method: TP, nfe: 10, path: lockstep, successes: 24, episodes: 60,
     note: "hung; grasped 41/60; 2 seeds x 30; world-frame scene state, plain demos (the same at 12000 steps)",
     date: "2026-12-23", machine: 2-vCPU AMD EPYC, budget: "150 demos, 6000 x 256",
     reproduce: "`tools/demo.py --task hang --config docs/results/hang150/hang6k_s0.yaml` (s1)"}
  - {task: place, spec: cell_sim_jpeg_held, method: TP, nfe: 10, path: lockstep, successes: 116, episodes: 120,
     note: "cameras-only (what the real cell has), the hand command held (the last press, a step): 2 training seeds x 60 held-out scenes (100000-100059: 29 + 29, 29 + 29); no hover; the applied pulse placed 47/60 for this seed (43/60 over 2 seeds on 100000-100029); at 3000 steps the 42-minute main job placed 15/30",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 256",
     reproduce: "`tools/demo.py --config docs/results/cameras/place_cam_held.yaml`"}
  - {task: place, spec: cell_sim_jpeg_held, method: TP, nfe: 10, path: lockstep, successes: 55, episodes: 60,
     note: "the default main job (`make demo`) end to end, cameras-only, 2 training seeds x 30 (29, 26): seed 1 in 34.7 min alone (peak RSS 2.7 GB, 4.2 GB of bags), seed 0 45.6 min beside a test run; 6000 steps of 128",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 128",
     reproduce: "`make demo` (seed 1: `training: {seed: 1}`)"}
  - {task: place, spec: cell_sim_jpeg_held, method: TP, nfe: 1, path: lockstep, successes: 10, episodes: 30,
     note: "the default main job's seed-0 checkpoint, one seed; 2 NFE 14/30, 4 NFE 26/30, 10 NFE 29/30 on the same scenes (success vs NFE: docs/results.md, sixth camera session)",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 128",
     reproduce: "`tools/evaluate.py --ckpt runs/demo/train/temporal --task place --episodes 30 --nfe 1`"}
  - {task: place, spec: cell_sim_jpeg_held, method: CFM, nfe: 10, path: lockstep, successes: 20, episodes: 30,
     note: "Table 1 with cameras, one seed: the default main job's data, network, 6000 x 128 and seed 0, where TP placed 29/30 on these scenes; 7 set-downs 3.1-5.2 cm off",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 128",
     reproduce: "`tools/train.py --config <the default job>/train/temporal/train_config.yaml --method cfm` (docs/results.md, seventh camera session)"}
  - {task: place, spec: cell_sim_jpeg_held, method: DP (DDPM), nfe: 100, path: lockstep, successes: 2, episodes: 30,
     note: "Table 1 with cameras, one seed, at TP's budget (DP needs ~4x the steps on the privileged lift): 14 never grasped, 11 set-downs 4.6-14.6 cm off",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 128",
     reproduce: "`tools/train.py --config <the default job>/train/temporal/train_config.yaml --method ddpm` (docs/results.md, seventh camera session)"}
  - {task: place, spec: cell_sim_jpeg_held, method: TP one-step student, nfe: 1, path: lockstep, successes: 49, episodes: 60,
     note: "cameras-only, 2 seeds x 30 (26, 23): the students of the held 6000 x 256 teachers (29/30 each at 10 NFE), on-policy distillation, 2 rounds; failures: 4 set-downs 3.0-3.3 cm off (seed 0), 7 over the coaster without a set-down (seed 1); the pulse teacher's student 22/30",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 256 + 2 x 300 steps",
     reproduce: "`tools/distill_on_policy.py --config <StudentConfig with teacher: the camera run> --spec cell_sim_jpeg_held ...` (docs/results.md, sixth camera session)"}
  - {task: place, spec: cell_sim_jpeg_held, method: TP, nfe: 10, path: over ROS, successes: 9, episodes: 10,
     note: "the default main job's seed-0 checkpoint (10/10 lockstep on the same scenes 100000-100009): sim_cell renders the JPEG topics, the policy node decodes them, backend auto; delivery delay median 34 ms, p95 50 ms; the failure over the coaster at the limit",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "250 demos, 6000 x 128",
     reproduce: "`tools/ros_evaluate.py --ckpt runs/demo/train/temporal --episodes 10` (or `make demo` with ROS sourced: 20 scenes)"}
  - {task: lift, spec: cell_sim, method: TP, nfe: 10, path: lockstep, successes: 58, episodes: 60,
     note: "cameras-only, 2 training seeds x 30 (30, 28); the main job end to end for seed 0 (42 min beside other work, 1.3 GB of bags); over ROS 9/10 (seed 0)",
     date: "2026-12-24", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/demo.py --config docs/results/cameras/lift_cam.yaml` (seed 1: `training: {seed: 1}`)"}
  - {task: lift, spec: cell_sim, method: CFM, nfe: 10, path: lockstep, successes: 17, episodes: 30,
     note: "Table 1 with cameras, one seed: lift_cam.yaml's data, network, 3000 x 256 and seed 0, where TP held 30/30; 9 closed beside the mug's body, 4 no grasp event",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/train.py --config <the lift job>/train/temporal/train_config.yaml --method cfm` (docs/results.md, seventh camera session)"}
  - {task: lift, spec: cell_sim, method: DP (DDPM), nfe: 100, path: lockstep, successes: 4, episodes: 30,
     note: "Table 1 with cameras, one seed, at TP's budget (the privileged DP: 12/20 at 3000 steps, 19/20 at 12000): 20 closed beside the mug's body, 6 no grasp event",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "100 demos, 3000 x 256",
     reproduce: "`tools/train.py --config <the lift job>/train/temporal/train_config.yaml --method ddpm` (docs/results.md, seventh camera session)"}
  - {task: hang, spec: cell_sim_jpeg_held, method: TP, nfe: 10, path: lockstep, successes: 0, episodes: 30,
     note: "hung, cameras-only, one seed; grasped 5/30: the hand closes 2.2-8.9 cm from the handle's bar (tolerance 2 cm); the same bags with the scene state for the cameras hang 20/30 (next row): the observation limits it; the policy does not read its front camera (offline_eval --swap: error unchanged) and history noise or denser inputs (160 x 100 + 96 x 72) leave it at 0-1/30 (eighth camera session)",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "150 demos, 6000 x 128",
     reproduce: "`tools/demo.py --config docs/results/cameras/hang_cam.yaml`"}
  - {task: hang, spec: cell_sim_privileged_held, method: TP, nfe: 10, path: lockstep, successes: 20, episodes: 30,
     note: "hung; grasped 26/30; one seed; the cameras-only hang job's own bags and recipe with the world-frame scene state in place of the cameras (diagnostic)",
     date: "2026-12-25", machine: 2-vCPU AMD EPYC, budget: "150 demos, 6000 x 128",
     reproduce: "`tools/convert_bags.py <hang job>/demos --spec docs/results/cameras/cell_sim_privileged_held.yaml`, then train.py with the job's train_config (docs/results.md, seventh camera session)"}
