# PPO (Schulman et al. 2017) on the MBBL suite, with MBBL's settings (its ppo_policy.py and mf_config.py):
# 64x64 tanh Gaussian policy and value network on whitened observations, 2000 env steps per batch, GAE 0.95,
# clip 0.1, 20 epochs of 10 minibatches (policy in the first 10), separate value Adam, linear lr decay.
# Override on the command line: python recipes/ppo/ppo.py env=CartPole seed=1 total_steps=200000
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
clip_epsilon: 0.1
lr: 3.0e-4
lr_decay_steps: 1000000     # policy lr 3e-4 * (1 - steps / lr_decay_steps): MBBL's ppo.sh ran max_timesteps 1e6; null: constant
epochs: 10                  # policy epochs
value_epochs: 20
num_minibatches: 10         # per epoch (200 rows of a 2000-step batch)
value_lr: 3.0e-4            # value Adam, betas (0.5, 0.99), eps 1e-4
frames_per_batch: 2000      # a multiple of every horizon (50/100/200/1000)
entropy_coeff: 0.0
max_grad_norm: null         # MBBL clipped no gradients

run_dir: runs/ppo/${env}/seed${seed}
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
