# GPS (MD-GPS) at the recipe's defaults (the original's settings) on the six small envs, the paper's 200k-step
# budget, 2 seeds (the paper: 4). About 8-10 minutes a run on one core.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/gps_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/gps_small.yaml
name: gps_small
out: benchmarks/results
algos: [gps]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 200000
jobs: 2
threads: 1
