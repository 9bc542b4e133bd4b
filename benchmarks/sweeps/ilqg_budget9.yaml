# MBBL's backward loop as written: it stops after 9 ticks (backward_budget=9), so only the last 9 of the 20
# steps get a controller and each episode's first 11 actions stay the uniform random initialisation. Run
# beside ilqg_small on the two envs where the paper's number tells the readings apart.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/ilqg_budget9.yaml
name: ilqg_budget9
out: benchmarks/results
algos: [ilqg]
envs: [Pendulum, InvertedPendulum]
seeds: 2
total_steps: 200
overrides:
  ilqg: {backward_budget: 9, frames_per_batch: 50, checkpoint_every: 50}
jobs: 2
threads: 1
