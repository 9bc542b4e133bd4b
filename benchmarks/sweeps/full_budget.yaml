# The paper's protocol on the six small envs: the full 200k-step budget at the recipes' defaults (the original
# code's settings), 2 seeds (the paper: 4). PPO and TRPO fit a 2-core CPU in about an hour. SAC and TD3 do not:
# SAC Pendulum seed 0 took 1.55 hours on one core (36 env steps/s), so the 24 off-policy runs need about 37
# core-hours. Add them (algos=[ppo,trpo,sac,td3]) over several sessions, or on a larger machine or a cluster
# (launcher=ray / slurm): the harness skips what is finished and resumes what was interrupted.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/full_budget.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/full_budget.yaml
name: full_budget
out: benchmarks/results
algos: [ppo, trpo]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 200000
jobs: 2
threads: 1
