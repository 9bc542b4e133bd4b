name: ilqg_small
algos:
- ilqg
envs:
- Pendulum
- InvertedPendulum
- Acrobot
- CartPole
- MountainCar
- Reacher
seeds: 2
total_steps: 200
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides:
  ilqg:
    frames_per_batch: 50
    checkpoint_every: 50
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
