# PPO (Schulman et al. 2017) on the MBBL suite, with MBBL's settings: 64x64 tanh Gaussian policy and value
# network, 2000 env steps per batch, GAE 0.95, clip 0.1, 10 epochs of minibatches of 64.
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

gamma: 0.99
gae_lambda: 0.95
clip_epsilon: 0.1
lr: 3.0e-4
epochs: 10
minibatch_size: 64
frames_per_batch: 2000      # a multiple of every horizon (50/100/200/1000)
entropy_coeff: 0.0
critic_coeff: 0.5
max_grad_norm: 0.5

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
