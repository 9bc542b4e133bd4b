# RS (Nagabandi et al. 2017, MBBL's random shooting on a learned deterministic net)
# Defaults: MBBL's rs scripts. Per-env differences: env_overrides.yaml (rs:). Override on the command line:
#   python recipes/shooting/shooting.py --config-name rs env=HalfCheetah seed=1 total_steps=200000
algorithm: rs
env: InvertedPendulum
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu
action_repeat: 1            # dm_control tasks (env=dmc/<domain>-<task>) only

# model: MBBL's single deterministic net, 1000x1000 ReLU, MSE on normalised deltas
model: deterministic        # probabilistic | deterministic | ground_truth
num_members: 1
hidden_sizes: [1000, 1000]
activation: relu
weight_decay: 0.0
propagation: expectation
sample_aleatoric: false
reward: auto                # auto (analytic where the env has one, else learned) | analytic | learned (a reward head)
num_particles: 1
model_lr: 3.0e-4
model_batch_size: 1000
model_epochs: 50            # at most, per refit, with early stopping on the hold-out
holdout_ratio: 0.33
max_holdout: 5000
buffer_size: 200000

# planner: random shooting, U(-1, 1) candidate sequences
optimizer: random_shooting  # cem | random_shooting
population: 1000
num_elites: 1               # (CEM only)
cem_iterations: 1
cem_alpha: 0.1
cem_init_variance: 0.25
cem_min_variance: 1.0e-3
horizon: 10
autocast: false             # true: bfloat16 model forward while planning (ImaginedEnv's autocast)

# data: MBBL's RS: 10k random steps, then the model is refit every 3000 steps
init_random_steps: 10000
frames_per_batch: 3000

# termination handling in imagination: ignore | mask | penalty (the paper's appendix schemes)
termination: ignore
termination_penalty: 1.0
termination_grace: 0        # env steps an -ET episode goes on past its termination (the paper's scheme E)

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/${algorithm}/${env}/seed${seed}
logger: csv                 # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline         # offline | online
resume: false
checkpoint_every: 3000     # env steps (at batch ends)
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
