# MB-MPO on the paper's six small envs, 2 seeds, at a 10k-step budget and cut-down CPU settings (the paper:
# 200k steps, 4 seeds; 20 tasks on 5 x 512x512 members, 20 rollouts per task, 50 MAML steps per iteration).
# Here: 5 tasks on 5 x 200x200 members, 10 rollouts per task, 10 MAML steps, 1000 random steps.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/mb_mpo_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/mb_mpo_small.yaml
name: mb_mpo_small
out: benchmarks/results
algos: [mb_mpo]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 10000
overrides:
  mb_mpo: {tasks: 5, rollouts_per_task: 10, maml_steps: 10, hidden_sizes: [200, 200], init_random_steps: 1000}
jobs: 2
threads: 1
