name: dyna_small
algos:
- me_trpo
- slbo
envs:
- Pendulum
- InvertedPendulum
- Acrobot
- CartPole
- MountainCar
- Reacher
seeds: 2
total_steps: 30000
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides:
  me_trpo:
    hidden_sizes:
    - 200
    - 200
    imagined_steps: 10000
  slbo:
    stage_steps: 5000
    inner_rounds: 5
    trpo_updates: 10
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
