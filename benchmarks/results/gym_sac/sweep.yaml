name: gym_sac
algos:
- sac
envs:
- gym:InvertedPendulum-v5
seeds: 1
total_steps: 5000
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides: {}
out: benchmarks/results
launcher: local
jobs: 1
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
