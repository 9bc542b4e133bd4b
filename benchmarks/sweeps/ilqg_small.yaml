# iLQG on the paper's six small envs, 2 seeds, on the true dynamics with MBBL's settings (10 candidates, depth
# 20, 10 iterations per env step, at most 10 backtracks). Nothing learns on the true model, so the budget only
# sets how many episodes are averaged: 200 steps per run (one episode of the 200-step envs, two of
# InvertedPendulum, four of Reacher).
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/ilqg_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/ilqg_small.yaml
name: ilqg_small
out: benchmarks/results
algos: [ilqg]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 200
overrides:
  ilqg: {frames_per_batch: 50, checkpoint_every: 50}
jobs: 2
threads: 1
