# The harness on each env form: a suite env, a Gymnasium id and a dm_control task, with PPO and SAC at budgets
# that finish in a few minutes on 2 cores (a smoke run: nothing learns much at this size). Run, then tabulate:
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/any_env.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/any_env.yaml
# (writes runs/bench/any_env/<algo>/{Pendulum,gym-Pendulum-v1,dmc-cartpole-swingup}/base/seed0/ and report/)
name: any_env
algos: [ppo, sac]
envs: [Pendulum, gym:Pendulum-v1, dmc:cartpole-swingup]
seeds: 1
# two of Pendulum's 200-step episodes per PPO batch, one 1000-step dm_control episode per run at least
total_steps: {ppo: 2000, sac: 2000}
overrides:
  ppo: {frames_per_batch: 1000, epochs: 2, value_epochs: 2, num_minibatches: 4}
  # updates from step 500; one 1000-step evaluation (the metric's episodes) after each 1000-step batch
  sac: {warmup_steps: 500, batch_size: 64, hidden_sizes: [64, 64], eval_steps: 1000}
jobs: 2
threads: 1
