name: gym_pets_termination
algos:
- pets_cem
envs:
- InvertedPendulum-v5-with-termination
seeds: 3
total_steps:
  pets_cem: 1500
obs_noise: []
action_noise: []
noise_mode: one_at_a_time
schemes: []
grid: {}
overrides:
  pets_cem:
    population: 250
    num_elites: 25
    cem_iterations: 4
    horizon: 20
    num_members: 5
    hidden_sizes:
    - 200
    - 200
    - 200
    weight_decay:
    - 2.5e-05
    - 5.0e-05
    - 7.5e-05
    - 0.0001
    propagation: fixed_model
    num_particles: 5
    model_epochs: 50
    termination: mask
    frames_per_batch: 200
    init_random_steps: 200
    train_on: all
    cem_init_variance: 2.25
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
