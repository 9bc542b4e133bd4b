# Guided policy search, MD-GPS (mbbl-GPS: experiments/gym_mdgps_example/hyperparams.py with the gps library's
# defaults). Per iteration: sample trajectories with the linear-Gaussian controller, fit time-varying
# linear-Gaussian dynamics under a mixture prior, linearise the neural policy under its own mixture prior, take a
# KL-bounded LQR step from that linearisation (C-step), regress the policy onto the new controller (S-step).
#   python recipes/gps/gps.py env=Pendulum
#   python recipes/gps/gps.py env=Reacher seed=1 total_steps=50000
env: Pendulum
seed: 0
total_steps: 200000          # the paper's budget (the MBBL script ran 1M)
obs_noise: 0.0
action_noise: 0.0
device: cpu

steps_per_iteration: 5000    # MBBL's timesteps_per_batch: 5000 / horizon trajectories per iteration
sample_on_policy: false      # the original samples the controller (the gps default); true: the neural policy after iteration 0
metric_stream: train         # the controller's samples, whose cost the original logged; eval: the noiseless policy episode

# the initial controller (init_lqr: hold the initial state under a guessed double integrator)
init_var: 1.0
init_stiffness: 1.0
init_stiffness_vel: 0.5
init_final_weight: 50.0
init_dt: 0.05                # the example's agent dt, for every env
init_state: null             # the state it holds (null: zeros); per env in env_overrides.yaml, from MBBL's get_x0

# exploration noise: standard normal per step, Gaussian-smoothed along time, renormalised (the gps agent's default)
noise_smoothing: 2.0         # the filter's standard deviation in steps (0: white)
noise_renormalize: true

# dynamics: linear-Gaussian per step, NIW prior from a mixture over (x, u, x')
dynamics_max_clusters: 20
dynamics_min_samples_per_cluster: 40
dynamics_max_samples: 20     # trajectories in the prior's window (the original keeps one fewer)
dynamics_prior_strength: 1.0
dynamics_regularization: 1.0e-6
initial_state_variance: 1.0e-6

# policy linearisation: NIW prior from a mixture over (x, pi(x)) of the current samples ('replace')
policy_max_clusters: 20
policy_min_samples_per_cluster: 40
policy_prior_strength: 1.0

# C-step: min E[cost] s.t. KL(p || policy linearisation) <= kl_step * step multiplier per step
kl_step: 1.0
min_step_mult: 0.5
max_step_mult: 3.0
step_rule: laplace           # laplace | mc: the previous cost the step adjustment compares with
init_eta: 1.0
min_eta: 1.0e-8
max_eta: 1.0e16
eta_iterations: 50
kl_tolerance: 0.1            # |KL - bound| < 0.1 bound ends the dual search

# S-step: the neural policy (one hidden layer of 40 ReLU) regressed onto the controller's means
hidden_sizes: [40]
policy_lr: 1.0e-3
policy_batch_size: 25
policy_iterations: 3000
policy_weight_decay: 0.005
init_policy_var: 0.1

eval_episodes: 1             # noiseless policy episodes per iteration (the original's policy sample)

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/gps/${env}/seed${seed}
logger: csv                 # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline         # offline | online
resume: false
checkpoint_every: 5000      # env steps (at iteration ends)
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
