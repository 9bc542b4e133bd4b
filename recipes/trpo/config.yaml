# TRPO (Schulman et al. 2015) on the MBBL suite, with MBBL's settings (its trpo_policy.py and mf_config.py):
# 64x64 tanh Gaussian policy and value network on whitened observations, 2000 env steps per batch, GAE 0.95,
# max KL 0.01, CG damping 0.1 with 10 iterations (torchrl_mbrl.objectives.TRPOLoss), 20 full-batch value steps.
# Override on the command line: python recipes/trpo/trpo.py env=CartPole seed=1 total_steps=200000
env: CartPole
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu

hidden_sizes: [64, 64]
activation: tanh
init_log_std: 0.0
observation_norm: true      # cumulative mean/std of every observation so far (variance floor 1e-2), set after each batch
clip_actions: false         # MBBL sent the raw Gaussian sample to the env (control cost on it); true: clip to [-1, 1] first

gamma: 0.99
gae_lambda: 0.95
bootstrap_truncated: false  # MBBL bootstrapped no episode end, time limits included
max_kl: 0.01
damping: 0.1
cg_iters: 10
max_backtracks: 10
entropy_coeff: 0.0
frames_per_batch: 2000      # a multiple of every horizon (50/100/200/1000)
value_lr: 3.0e-4            # value Adam, betas (0.5, 0.99), eps 1e-4
value_epochs: 20
value_minibatch_size: null  # null: full-batch steps (MBBL)

run_dir: runs/trpo/${env}/seed${seed}
logger: csv                 # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline         # offline | online
resume: false
checkpoint_every: 10000     # env steps
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
