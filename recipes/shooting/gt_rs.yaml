# GT-RS: random shooting on the true dynamics
# Defaults: MBBL's rs_gt.sh. Per-env differences: env_overrides.yaml (gt_rs:). Override on the command line:
#   python recipes/shooting/shooting.py --config-name gt_rs env=HalfCheetah seed=1 total_steps=200000
algorithm: gt_rs
env: InvertedPendulum
seed: 0
total_steps: 20000
obs_noise: 0.0
action_noise: 0.0
device: cpu
action_repeat: 1            # dm_control tasks (env=dmc:<domain>-<task>) only

# model: the true simulator (GroundTruthDynamics), state rebuilt from each observation
model: ground_truth
num_particles: 1
reward: analytic            # the suite's reward functions (the true simulator has no reward head)
gt_protocol: per_transition  # MBBL's: each imagined transition from its observation | whole_sequence: the start state
                            # rebuilt once, each candidate simulated through in one call (warm start carried)

# planner: random shooting, U(-1, 1) candidate sequences
optimizer: random_shooting  # cem | random_shooting
population: 1000
horizon: 10
autocast: false             # true: bfloat16 model forward while planning (ImaginedEnv's autocast)

frames_per_batch: 1000      # env steps between log/checkpoint points (no learning)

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
checkpoint_every: 1000     # env steps (at batch ends)
progress: true

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
