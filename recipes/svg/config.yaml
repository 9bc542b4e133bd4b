# SVG(1) with experience replay (Heess et al. 2015, Algorithm 4) on the MBBL suite. Defaults: the paper's
# recommended values (its SVG table: policy lr 1e-4, a 25k buffer, KL penalty 0.001) and Heess et al.'s
# importance-weight clip of 5; what neither states (network sizes, the value and model learning rates, the
# update schedule) is this recipe's choice, listed in recipes/README.md's deviations table.
# Override on the command line: python recipes/svg/svg.py env=HalfCheetah seed=1 total_steps=200000
env: Pendulum
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu

# networks: a Gaussian policy a = mu(s) + sigma(s) eta (unsquashed, state-dependent std) and V(s), both 256x256
# ReLU; a one-member probabilistic model of s' (Gaussian, on whitened deltas)
hidden_sizes: [256, 256]
activation: relu
model_hidden_sizes: [200, 200]
model_activation: swish

# SVG(1)-ER
gamma: 0.99
lr: 1.0e-4                  # the policy's Adam (the paper's recommended SVG learning rate)
value_lr: 1.0e-3
model_lr: 1.0e-3
tau: 0.005                  # the value target network's soft update per step
max_importance_weight: 5.0  # w = min(pi / pi_b, 5)
kl_coeff: 0.001             # KL(pi_b || pi) penalty (the paper's recommended value)
batch_size: 256
buffer_size: 25000          # the paper's data buffer
warmup_steps: 1000          # env steps acting with the initial policy: updates start with the first batch that ends
                            # past them (with 1000-step batches, after step 2000, as the SAC/TD3 loop)
frames_per_batch: 1000      # env steps per collector batch; the updates of a batch follow it
utd_ratio: 1.0              # model, value and policy updates per env step (Heess et al.: one of each)

# evaluation: the deterministic policy (the mean action) every eval_every steps on an env of its own;
# the paper's metric is read from the training episodes (metric_stream: train), as for MBBL's own algorithms
eval_every: 0               # env steps (a multiple of frames_per_batch); 0: never
eval_steps: 1000
metric_stream: train        # train | eval

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/svg/${env}/seed${seed}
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
