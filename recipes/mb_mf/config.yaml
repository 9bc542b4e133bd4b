# MB-MF (Nagabandi et al. 2018) on the MBBL suite, with the settings of MBBL's exp_1 mbmf.sh (the same for every
# env) and the defaults of its mbmf_config.py. Override on the command line:
#   python recipes/mb_mf/mb_mf.py env=InvertedPendulum seed=1 total_steps=200000
# A cut-down CPU run (minutes, not hours):
#   python recipes/mb_mf/mb_mf.py env=InvertedPendulum model_hidden_sizes=[200,200] bc_epochs=100 total_steps=30000
env: InvertedPendulum
seed: 0
total_steps: 200000          # every real step counts; the original's PPO ran 200k of its own after pretraining (213400 on the 200-step envs)
obs_noise: 0.0
action_noise: 0.0
device: cpu

# phase 1-2: uniform random steps, then random-shooting MPC on MBBL's RS model, refit after every batch
init_random_steps: 1000
model_based_steps: 8000      # random steps included; MBBL ran until its buffer held more than mb_timesteps=7000
model_batch_steps: 1000
model_hidden_sizes: [1000, 1000]
model_activation: relu
model_lr: 3.0e-4             # Adam, kept from one refit to the next (so are the weights)
model_batch_size: 500
model_epochs: 30
holdout_ratio: 0.33          # of the newest batch, logged only (no early stopping)
max_holdout: 5000
buffer_size: 100000
population: 250              # what ran: 20 workers of 250 candidates, the last worker's best kept (mbmf.sh asks 5000)
horizon: 20
demo_action_noise: 0.005     # added to every stored demonstration after each model-based batch (they accumulate)

# phase 3-4: behaviour cloning of the policy's mean, then DAgger relabelled by the MPC on the last model
bc_lr: 1.0e-4
bc_batch_size: 500
bc_epochs: 300               # per distillation: after the model-based phase and after each DAgger batch
bc_validation_ratio: 0.1     # held out and logged, not used to stop
dagger_iterations: 3
dagger_steps: 1750           # per iteration, rounded up to whole episodes (2000 steps at horizon 1000)
dagger_actor: initial        # initial: the untrained policy plays DAgger's episodes (what ran) | distilled: the clone
relabel_chunk: 8             # states per batched MPC call while relabelling (best at the test's sizes on the CPU: benchmarks/dagger_relabel.py)
pretrain_whitening: false    # false: the clone sees raw observations, PPO's whitener starts afresh (what ran) | true: whitened from the start
handover_log_std: null       # null: the log-std stays at init_log_std (what ran); a number: set when the clone first acts (DAgger if distilled, else PPO)
eval_episodes: 1             # after each distillation, eval_episodes x horizon steps of the clone's deterministic episodes (a separate env; 0: none)

# phase 5: PPO from the cloned policy, MBBL's settings for MB-MF (ppo_policy.py, mbmf_config.py)
hidden_sizes: [64, 64]
activation: tanh
init_log_std: 0.0
observation_norm: true       # cumulative mean/std of PPO's observations, set after each batch
clip_actions: false
gamma: 0.99
gae_lambda: 0.95
bootstrap_truncated: false
clip_epsilon: 0.1
lr: 3.0e-4
lr_decay_steps: 200000       # policy lr 3e-4 * (1 - PPO steps / lr_decay_steps): mbmf.sh's max_timesteps
epochs: 10
value_epochs: 20
num_minibatches: 10
value_lr: 3.0e-4
frames_per_batch: 1000       # PPO steps per batch (timesteps_per_batch)
entropy_coeff: 0.0
max_grad_norm: null

run_dir: runs/mb_mf/${env}/seed${seed}
logger: csv                  # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline          # offline | online
resume: false
checkpoint_every: 1000       # env steps
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
