# RS (Nagabandi et al. 2017, MBBL's random shooting on a learned deterministic net)
# Defaults: MBBL's rs scripts. Per-env differences: env_overrides.yaml (rs:). Override on the command line:
#   python recipes/shooting/shooting.py --config-name rs env=HalfCheetah seed=1 total_steps=200000
algorithm: rs
env: InvertedPendulum
seed: 0
total_steps: 200000
obs_noise: 0.0
action_noise: 0.0
device: cpu
action_repeat: 1            # dm_control tasks (env=dmc:<domain>-<task>) only

# model: MBBL's single deterministic net, 1000x1000 ReLU, MSE on normalised deltas
model: deterministic        # probabilistic | deterministic | ground_truth
num_members: 1
hidden_sizes: [1000, 1000]
activation: relu
weight_decay: 0.0
propagation: expectation
sample_aleatoric: false
whiten_targets: true        # MBBL's RS: whitened deltas
reward: auto                # auto (analytic where the env has one, else learned) | analytic | learned (a reward head)
num_particles: 1
model_lr: 3.0e-4
model_batch_size: 1000
model_epochs: 50            # per refit, every one (MBBL's RS: no early stopping)
holdout_ratio: 0.33
max_holdout: 5000
holdout_from: newest        # MBBL's RS: 33% of the newest batch held out (the rest trains with the buffer) | all
early_stopping: false       # true: stop on the hold-out (patience 5) and keep the best weights
train_on: all               # every transition of a batch is stored | first_episode (PETS)
buffer_size: 100000         # MBBL's replay buffer (it evicts the oldest; MBBL stored float16, we store float32)

# planner: random shooting, U(-1, 1) candidate sequences
optimizer: random_shooting  # cem | random_shooting
population: 1000
horizon: 10
autocast: false             # true: bfloat16 model forward while planning (ImaginedEnv's autocast)

# data: MBBL's RS. Its script asked for 10k random steps, but its sampler stopped the random phase at one batch
# (3000 steps, whole episodes; singletask_sampler.py), so 3000 is what ran. Then a refit every 3000 steps.
init_random_steps: 3000
frames_per_batch: 3000

# termination handling in imagination: ignore | mask | penalty (the paper's appendix schemes)
termination: ignore
termination_penalty: 1.0
reward_observation: current    # current: r(o_t, a_t) | next: r(o_t+1, a_t); MBBL's planners score r(o_t, a_t)
termination_grace: 0        # env steps an -ET episode goes on past its termination (the paper's scheme E)
grace_rule: first           # first: ends termination_grace steps after the first terminal step (MBBL's delayed_walker) | consecutive: after termination_grace + 1 terminal steps in a row

# run bookkeeping (torchrl_mbrl.record.Run)
run_dir: runs/${algorithm}/${env}/seed${seed}
logger: csv                 # csv | wandb | none
wandb_project: torchrl_mbrl
wandb_group: null
wandb_mode: offline         # offline | online
resume: false
checkpoint_every: 3000     # env steps (at batch ends)
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
