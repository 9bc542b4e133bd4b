name: small_envs
algos:
- gt_cem
- gt_rs
- rs
- pets_cem
- pets_rs
- ppo
- trpo
- td3
- sac
envs:
- Pendulum
- InvertedPendulum
- Acrobot
- CartPole
- MountainCar
- Reacher
seeds: 2
total_steps:
  gt_cem: 400
  gt_rs: 400
  rs: 1000
  pets_cem: 400
  pets_rs: 400
  ppo: 20000
  trpo: 20000
  td3: 4000
  sac: 4000
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides:
  gt_cem:
    population: 100
    num_elites: 10
    cem_iterations: 3
    frames_per_batch: 200
  gt_rs:
    population: 500
    frames_per_batch: 200
  rs:
    init_random_steps: 500
    frames_per_batch: 500
    hidden_sizes:
    - 200
    - 200
    model_epochs: 20
  pets_cem:
    population: 100
    num_elites: 10
    cem_iterations: 3
    horizon: 15
    init_random_steps: 200
  pets_rs:
    population: 300
    horizon: 15
    init_random_steps: 200
  td3:
    init_random_steps: 1000
  sac:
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
recipes_dir: /work/main/recipes
dry_run: false
