# SVG(1)-ER at the recipe's defaults on the six small envs, 2 seeds (the paper: 4), cut to 20k env steps (a
# tenth of the paper's budget): at 256x256 networks one update costs about 17 ms on one core of the 2-core
# host (benchmarks/svg_update.py), so a 200k-step run is about an hour and the twelve would take six.
# The metric (the mean over the last 5000 steps) is therefore that of the 15k-20k window, not the paper's.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/svg_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/svg_small.yaml
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/svg_small.yaml total_steps=200000   # the paper's budget
name: svg_small
out: benchmarks/results
algos: [svg]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 20000
jobs: 1
threads: 1
