# TD3 (Fujimoto et al. 2018) on the MBBL suite. Defaults: the TD3 paper's, with MBBL's 200k-step budget.
# Override on the command line: python recipes/td3/td3.py env=HalfCheetah seed=1 total_steps=200000
env: Pendulum
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu

# networks: 256x256 ReLU deterministic tanh actor and twin Q
hidden_sizes: [256, 256]
activation: relu

# TD3
gamma: 0.99
tau: 0.005
lr: 3.0e-4
exploration_noise: 0.1     # std of the Gaussian added to the actor's action when collecting
policy_noise: 0.2          # target policy smoothing
noise_clip: 0.5
policy_delay: 2            # critic updates per actor / target update
batch_size: 256
buffer_size: 200000        # the whole 200k-step budget: nothing is ever evicted
init_random_steps: 5000     # uniform random actions before learning starts
frames_per_batch: 1000      # env steps per collector batch (a multiple of every horizon: 50/100/200/1000)
utd_ratio: 1.0              # gradient updates per env step

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/td3/${env}/seed${seed}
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
