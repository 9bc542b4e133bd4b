# SLBO (Luo et al. 2019) on the MBBL suite, with the settings of mbbl-slbo's benchmark (configs/slbo_bm_200k.yml,
# slbo/utils/flags.py, env_tingwu/<env>.yml).
#   python recipes/slbo/slbo.py env=Pendulum seed=0
# A cut-down CPU run (minutes, not hours):
#   python recipes/slbo/slbo.py env=Pendulum stage_steps=2000 total_steps=6000 inner_rounds=5 trpo_updates=10
env: Pendulum
seed: 0
total_steps: 200000          # 20 stages of 10k real steps
obs_noise: 0.0
action_noise: 0.0
device: cpu

# real data: each stage collects stage_steps with the policy plus Ornstein-Uhlenbeck noise (one process for
# the whole run, never reset, as the original's)
stage_steps: 10000
ou_theta: 0.15
ou_sigma: 0.3
buffer_size: 200000

# the model: one 500x500 ReLU MLP on whitened inputs and deltas, SLBO's multi-step loss over 2 steps
hidden_sizes: [500, 500]
activation: relu
multi_step: 2
model_loss_error: delta      # each step's predicted change against the true one, from the unrolled state
model_loss_norm: rms         # the L2 norm over sqrt(obs_dim)
model_lr: 1.0e-3             # Adam, one optimiser for the whole run
model_weight_decay: 1.0e-5
model_grad_clip: 2.0
model_batch_size: 128

# the policy phase of a stage: inner_rounds x (model_steps model steps, then trpo_updates TRPO updates on
# imagined_steps imagined steps each: imagined_steps / horizon rollouts of the env's horizon from the true
# initial distribution)
inner_rounds: 20
model_steps: 100
trpo_updates: 40
imagined_steps: 4000

policy_hidden_sizes: [32, 32]
policy_activation: tanh
init_log_std: 0.0
value_hidden_sizes: [64, 64]
value_lr: 1.0e-3
value_epochs: 5
value_batch_size: 64
gamma: 0.99
gae_lambda: 0.95
max_kl: 0.01
damping: 0.1
cg_iters: 10
max_backtracks: 10
kl_tolerance: 1.5            # SLBO's line search rejects a step whose KL exceeds 1.5 x max_kl (null: no KL check)
compile_imagination: false   # true: each imagined step runs as one torch.compile'd graph (an option; not the original's)
entropy_coeff: 0.005

# the metric: the stochastic policy (no OU noise) on the real env after each stage, eval_steps steps
eval_steps: 10000
metric_stream: eval

run_dir: runs/slbo/${env}/seed${seed}
logger: csv                  # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline          # offline | online
resume: false
checkpoint_every: 10000      # env steps
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
