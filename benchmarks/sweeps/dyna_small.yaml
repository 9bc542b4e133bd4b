# The Dyna recipes (ME-TRPO, SLBO) on the paper's six small envs, 2 seeds, at a 30k-step budget and cut-down
# CPU settings a 2-core host finishes in under an hour (the paper: 200k steps, 4 seeds, the original settings).
# ME-TRPO keeps the original's paths per batch, 20 TRPO iterations and its model fit, with 5 x 200x200 members
# and 10k imagined steps per TRPO step (the original: 5 x 4x1000, 50k). SLBO keeps its model, policy and
# TRPO settings, with 5k-step stages and 5 x (100 model steps + 10 TRPO updates) per stage (the original:
# 10k-step stages, 20 x (100 + 40)).
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/dyna_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/dyna_small.yaml
name: dyna_small
out: benchmarks/results
algos: [me_trpo, slbo]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 30000
overrides:
  me_trpo: {hidden_sizes: [200, 200], imagined_steps: 10000}
  slbo: {stage_steps: 5000, inner_rounds: 5, trpo_updates: 10}
jobs: 2
threads: 1
