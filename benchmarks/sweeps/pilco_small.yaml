# PILCO at the recipe's defaults (MBBL's settings) on the six small envs, 2 seeds (the paper: 4), cut to 1000 env
# steps: 5 episodes on the 200-step envs, 10 on InvertedPendulum, 20 on Reacher. Each episode is followed by a GP
# fit of up to 1000 L-BFGS iterations and a policy search of up to 50, 15-60 s on one core at these data sizes
# and growing with the data (the GP bound is O(N M^2)); the paper's 200k steps would be 1000-4000 of them.
# PILCO is data-efficient where it works: its Table 1 numbers are reached, or not, within a few episodes.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/pilco_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/pilco_small.yaml
name: pilco_small
out: benchmarks/results
algos: [pilco]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 1000
jobs: 1
threads: 1
