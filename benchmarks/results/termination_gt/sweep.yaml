name: termination_gt
algos:
- gt_rs
- gt_cem
envs:
- Hopper
- Walker2D
- Ant
seeds: 1
total_steps: 500
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes:
- C
- D
- E
grid: {}
overrides:
  gt_rs:
    frames_per_batch: 250
  gt_cem:
    population: 100
    num_elites: 10
    cem_iterations: 3
    horizon: 30
    frames_per_batch: 250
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
