name: mb_mf_small
algos:
- mb_mf
envs:
- Pendulum
- InvertedPendulum
- Acrobot
- CartPole
- MountainCar
- Reacher
seeds: 2
total_steps: 200000
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides:
  mb_mf:
    model_hidden_sizes:
    - 200
    - 200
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
recipes_dir: /work/sweep-run/recipes
dry_run: false
