# PILCO (Deisenroth and Rasmussen 2011) on the MBBL suite. Defaults: MBBL's PILCO (edlanglois/mbbl-pilco,
# scripts/mbbl-run.py and exp_script/run_experiments.sh): a sparse GP of the deltas (200 inducing inputs, one SE-ARD
# kernel, up to 1000 L-BFGS iterations per fit, the last 20000 transitions), a 50-centre RBF controller with sin
# squashing, the expected return over 100 steps (or the env's horizon) maximised by L-BFGS (at most 50 iterations)
# after every episode. Differences from the original are in recipes/README.md's deviations table.
# Override on the command line: python recipes/pilco/pilco.py env=CartPole seed=1 total_steps=10000
env: MountainCar
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu

# dynamics: SparseGPWorldModel on [o, a] -> o' - o, float64
num_inducing: 200
min_noise: 1.0e-8
jitter: 1.0e-6              # GPflow's default
model_iterations: 1000      # L-BFGS iterations per fit, warm-started from the last fit
max_transitions: 20000      # the newest transitions the GP is fitted on (run_experiments.sh)
model_variance: conditional # conditional (MBBL's moment map) | posterior (the sparse posterior's exact term)
model_curb: true            # PILCO's hyperparameter curb (lengthscales within 100x the inputs' std, SNR <= 500); MBBL: none,
                            # which on the deterministic simulators lets the fit reach SNRs of 1e6 and breaks the moments

# controller: TorchRL's RBFController, sin-squashed into [-1, 1]
num_basis: 50

# policy search: the expected return of N(x0, S0) over planning_horizon steps, L-BFGS on the controller
planning_horizon: 100       # capped at the env's horizon (MBBL ran 100)
policy_iterations: 50
initial_state_samples: 1000 # resets of the env that estimate x0 and S0

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/pilco/${env}/seed${seed}
logger: csv                 # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline         # offline | online
resume: false
checkpoint_every: 1000      # env steps (checkpoints are taken at iteration ends)
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
