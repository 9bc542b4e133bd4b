# The shooting and model-free recipes on the paper's six small envs, 2 seeds, at budgets a 2-core CPU
# finishes in about an hour (the paper: 200k steps, 4 seeds). Planners are cut down (population, CEM
# iterations, horizon) for the same reason. Run, then tabulate:
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/small_envs.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/small_envs.yaml
name: small_envs
out: benchmarks/results
algos: [gt_cem, gt_rs, rs, pets_cem, pets_rs, ppo, trpo, td3, sac]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: {gt_cem: 400, gt_rs: 400, rs: 1000, pets_cem: 400, pets_rs: 400, ppo: 20000, trpo: 20000, td3: 4000, sac: 4000}
overrides:
  gt_cem: {population: 100, num_elites: 10, cem_iterations: 3, frames_per_batch: 200}
  gt_rs: {population: 500, frames_per_batch: 200}
  rs: {init_random_steps: 500, frames_per_batch: 500, hidden_sizes: [200, 200], model_epochs: 20}
  pets_cem: {population: 100, num_elites: 10, cem_iterations: 3, horizon: 15, init_random_steps: 200}
  pets_rs: {population: 300, horizon: 15, init_random_steps: 200}
  td3: {init_random_steps: 1000}
  sac: {init_random_steps: 1000}
jobs: 2
threads: 1
