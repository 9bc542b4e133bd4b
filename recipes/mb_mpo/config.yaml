# MB-MPO (Clavera et al. 2018) on the MBBL suite. MBBL's own MB-MPO code is not public; the paper's appendix
# gives the settings it tuned (inner lr 5e-4, 20 imagined rollouts per task, 50 MAML steps per iteration) and
# says the rest are the original paper's: those come from the original code (jonasrothfuss/
# model_ensemble_meta_learning, experiments/run_scripts/mb_comparison/mb_mpo_train.py).
#   python recipes/mb_mpo/mb_mpo.py env=Pendulum seed=0
# A cut-down CPU run (minutes):
#   python recipes/mb_mpo/mb_mpo.py env=Pendulum tasks=5 rollouts_per_task=10 maml_steps=10 hidden_sizes=[200,200] total_steps=6000 init_random_steps=1000
env: Pendulum
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu

# real data: uniform random steps first, then one path per task, each with that task's adapted policy
init_random_steps: 5000
tasks: 20                    # meta_batch_size; each task is one ensemble member (tasks // members per member)
buffer_size: 100000          # the newest 100k transitions

# the ensemble: 5 deterministic 512x512 ReLU members fitted on all real data (each on every row)
num_members: 5
hidden_sizes: [512, 512]
activation: relu
model_lr: 1.0e-3             # Adam, one optimiser for the whole run
model_batch_size: 500
model_epochs: 500
holdout_ratio: 0.2
patience: 20                 # epochs without a better validation loss before the fit stops
restore_best: false

# the policy: 32x32 tanh Gaussian, every parameter (the log-std too) adapted per task
policy_hidden_sizes: [32, 32]
policy_activation: tanh
init_log_std: 0.0

# meta-learning: maml_steps x (imagined rollouts per task with the meta-policy, one inner policy-gradient
# step per task, rollouts with each adapted policy, one outer TRPO step through the inner step)
maml_steps: 50
rollouts_per_task: 20
imagined_horizon: null       # null: the env's horizon (the original imagined as long as its real paths: 200)
observation_clip: 1000.0
inner_lr: 5.0e-4
first_order: false
gamma: 0.99
gae_lambda: 1.0              # rllab's GAE at lambda 1 on a linear baseline refit on the same paths
baseline_reg: 1.0e-5
max_kl: 0.01
damping: 1.0e-5
cg_iters: 10
max_backtracks: 15
backtrack_ratio: 0.8
kl_tolerance: 1.0
compile_imagination: false   # true: each imagined step runs as one torch.compile'd graph (an option; not the original's)

run_dir: runs/mb_mpo/${env}/seed${seed}
logger: csv                  # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline          # offline | online
resume: false
checkpoint_every: 4000       # env steps
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
