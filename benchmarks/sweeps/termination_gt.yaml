# The paper's early-termination tables for the ground-truth planners (its appendix: GT-RS and GT-CEM on
# Hopper, Walker2D and Ant, ET-unaware = scheme D, ET = C, "ET, tau=100" = E), cut down to fit a 2-core CPU:
# one seed, 500 env steps per run (the -ET episodes are short: several per run), GT-RS at the paper's
# 1000 candidates x 10 steps, GT-CEM at 100 candidates x 3 iterations and depth 30 (the paper: 500 x 5, depth
# 30-100). The planners do not learn, so the budget only sets how many episodes are averaged.
# Not all of it has run (benchmarks/results/termination_gt lacks GT-CEM Walker2D and Ant, and GT-RS Ant E);
# benchmarks/results/scheme_e_readings holds 1000-step runs of GT-CEM Walker2D (C, D, E readings) and GT-RS
# Ant (C, D: no episode terminated).
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/termination_gt.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/termination_gt.yaml
name: termination_gt
out: benchmarks/results
algos: [gt_rs, gt_cem]
envs: [Hopper, Walker2D, Ant]
schemes: [C, D, E]
seeds: 1
total_steps: 500
overrides:
  gt_rs: {frames_per_batch: 250}
  gt_cem: {population: 100, num_elites: 10, cem_iterations: 3, horizon: 30, frames_per_batch: 250}
jobs: 2
threads: 1
