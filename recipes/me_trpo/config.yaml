# ME-TRPO (Kurutach et al. 2018) on the MBBL suite, with the settings of mbbl-metrpo's benchmark
# (configs/params_<env>_template.json, TRPO_ITERATION=20 from metrpo_gym_search_new.sh). Per-env
# differences are in env_overrides.yaml, which the command line beats.
#   python recipes/me_trpo/me_trpo.py env=Pendulum seed=0
# A cut-down CPU run (minutes, not hours):
#   python recipes/me_trpo/me_trpo.py env=Pendulum hidden_sizes=[200,200] imagined_steps=10000 total_steps=20000
env: Pendulum
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu

# real data: uniform random paths first, then on-policy paths of the stochastic policy after each policy phase
random_paths: 25
onpolicy_paths: 25
buffer_size: 300000          # the original kept 200k training + 100k validation transitions

# the ensemble: 5 deterministic members fitted on all real data (no bootstrap), whitened inputs and deltas
num_members: 5
hidden_sizes: [1000, 1000, 1000, 1000]
activation: relu
model_lr: 1.0e-3             # Adam, created afresh at every fit (the weights are kept)
model_batch_size: 1000
model_epochs: 200
eval_every: 5                # epochs between validations
patience: 20                 # epochs without a better validation loss before the fit stops
restore_best: false          # the original kept the last weights, not the best
holdout_ratio: 0.3333        # 2/3 train, 1/3 validation
max_holdout: 100000

# the policy: tanh Gaussian MLP, state-independent log-std, reset to init_log_std before each policy phase
policy_hidden_sizes: [64, 64]
policy_activation: tanh
init_log_std: 0.0
reset_log_std: true

# the policy phase: trpo_iterations TRPO steps, each on a fresh batch of imagined rollouts of the env's
# horizon from the true initial distribution, one random member per step for the whole batch
trpo_iterations: 20
imagined_horizon: null       # null: the env's horizon
imagined_steps: 50000        # at least this many imagined steps per TRPO step ...
parallel_rollouts: 100       # ... in rounds of min(this, imagined_steps / horizon) rollouts (60k for H=200)
member_mode: shared_per_step
observation_clip: 1.0e5
gamma: 0.99
gae_lambda: 0.95
max_kl: 0.01
damping: 0.1
cg_iters: 10
max_backtracks: 10
kl_tolerance: null           # rllab's line search checks no KL (a number: accept KL <= it x max_kl) ...
accept_ratio: 0.1            # ... and accepts a tenth of the predicted improvement
baseline_reg: 1.0e-5         # rllab's LinearFeatureBaseline
compile_imagination: false   # true: each imagined step runs as one torch.compile'd graph (an option; not the original's)

run_dir: runs/me_trpo/${env}/seed${seed}
logger: csv                  # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline          # offline | online
resume: false
checkpoint_every: 5000       # env steps
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
