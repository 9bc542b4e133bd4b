# The paper's three studies in miniature, on the ground-truth planners (they need no training, so a
# 2-core CPU runs the lot in a few minutes): the noise study on Pendulum and CartPole, the
# planning-horizon x population grid on Pendulum, and the early-termination schemes A-E on Hopper.
# Each is its own sweep folder under benchmarks/results/; run them with
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/studies_small.yaml name=noise_small obs_noise=[0.1,0.01] action_noise=[0.1,0.03]
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/studies_small.yaml name=horizon_small envs=[Pendulum] algos=[gt_cem] seeds=1 grid.horizon=[5,10,20,30] grid.population=[50,200]
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/studies_small.yaml name=termination_small envs=[Hopper] seeds=1 schemes=[A,B,C,D,E] 'total_steps={gt_cem:1000,gt_rs:1000}'
# and tabulate each with  python -m torchrl_mbrl.bench report config=benchmarks/sweeps/studies_small.yaml name=<name>
out: benchmarks/results
algos: [gt_cem, gt_rs]
envs: [Pendulum, CartPole]
seeds: 2
total_steps: {gt_cem: 400, gt_rs: 400}
overrides:
  gt_cem: {population: 100, num_elites: 10, cem_iterations: 3, frames_per_batch: 200}
  gt_rs: {population: 500, frames_per_batch: 200}
jobs: 2
