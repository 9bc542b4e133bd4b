name: horizon_small
algos:
- gt_cem
envs:
- Pendulum
seeds: 1
total_steps:
  gt_cem: 400
  gt_rs: 400
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid:
  horizon:
  - 5
  - 10
  - 20
  - 30
  population:
  - 50
  - 200
overrides:
  gt_cem:
    population: 100
    num_elites: 10
    cem_iterations: 3
    frames_per_batch: 200
  gt_rs:
    population: 500
    frames_per_batch: 200
out: benchmarks/results
launcher: local
jobs: 2
threads: 1
address: null
slurm: {}
retry_failed: true
logger: csv
wandb_project: torchrl_mbrl
wandb_mode: offline
window: 5000
recipes_dir: /work/main/recipes
dry_run: false
