name: mb_mpo_small
algos:
- mb_mpo
envs:
- Pendulum
- InvertedPendulum
- Acrobot
- CartPole
- MountainCar
- Reacher
seeds: 2
total_steps: 10000
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides:
  mb_mpo:
    tasks: 5
    rollouts_per_task: 10
    maml_steps: 10
    hidden_sizes:
    - 200
    - 200
    init_random_steps: 1000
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
