# iLQG as model-predictive control (MBBL's singletask_ilqr_sampler.py with the settings of ilqr_config.py and the
# paper: 10 candidate trajectories, depth 20, 10 iterations per env step, at most 10 line-search backtracks).
# Override on the command line:
#   python recipes/ilqg/ilqg.py env=InvertedPendulum seed=1 total_steps=2000
#   python recipes/ilqg/ilqg.py env=Pendulum model=ensemble total_steps=10000     # plan through a learned ensemble
env: Pendulum
seed: 0
total_steps: 4000            # MBBL's ilqr.sh: 4000 steps (2000 for InvertedPendulum: env_overrides.yaml); nothing learns on the true model
obs_noise: 0.0
action_noise: 0.0
device: cpu

# dynamics: the true simulator (the paper's iLQG), or PETS's PE ensemble refit after every batch (model=ensemble;
# planned through its mean prediction, differentiated by autograd)
model: ground_truth          # ground_truth | ensemble
linearization: auto          # auto (autograd where the model is torch, else finite differences) | autograd | fd | mjd
fd_eps: 1.0e-6               # MBBL's forward-difference step

# the planner (ILQRPlanner)
horizon: 20
iterations: 10               # backward + forward passes per env step
num_trajectories: 10         # candidates, drawn U(-1, 1) at an episode start, shifted by one step between env steps
max_backtracks: 10           # ilqr.sh passes 10 (ilqr_config.py's default is 30)
backtrack_decay: 5.0         # alpha /= 5 per backtrack
accept_ratio: 0.01           # accept when the cost falls by more than 1 % of the predicted decrease
damping: 1.0e-1              # Levenberg-Marquardt damping on the value function, reset to at most this every env step
min_damping: 1.0e-3
max_damping: 1.0e10
damping_factor: 1.6
initial_multiplier: 0.1      # MBBL's episode reset puts its initial damping (0.1) into the multiplier
backward_budget: null        # Riccati ticks per backward pass; null: the whole horizon (9 is MBBL's loop as written: see recipes/README.md)
steps_per_pass: 10           # line-search step sizes tried per batched rollout (same result as one at a time, fewer calls)

frames_per_batch: 200        # env steps between log/checkpoint points (MBBL's timesteps_per_batch: one episode)

# the learned ensemble (model=ensemble): the PETS recipe's model and fitting
num_members: 5
hidden_sizes: [200, 200, 200, 200]
activation: swish
weight_decay: [2.5e-5, 5.0e-5, 7.5e-5, 7.5e-5, 1.0e-4]
whiten_targets: false
model_lr: 1.0e-3
model_batch_size: 32
model_epochs: 5
init_random_steps: 1000       # uniform random steps before the first fit; the true model (ground_truth) plans from step 0
buffer_size: 200000

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/ilqg/${env}/seed${seed}
logger: csv                 # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline         # offline | online
resume: false
checkpoint_every: 200       # env steps (at batch ends)
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
