# MB-MF on the paper's six small envs, 2 seeds, at the full 200k-step budget (pretraining counted in it) with
# the original's settings except the model-based phase's net: 2x200 instead of 1000x1000 (RS planning and
# DAgger's relabelling on the CPU). The rest is MBBL's exp_1 mbmf.sh as it ran: 1000 random steps, MPC to
# 8000 steps (250 candidates x depth 20), cloning (300 epochs), 3 DAgger batches played by the untrained policy,
# PPO from the clone at log-std 0 with a fresh whitener.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/mb_mf_small.yaml
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/mb_mf_small.yaml
name: mb_mf_small
out: benchmarks/results
algos: [mb_mf]
envs: [Pendulum, InvertedPendulum, Acrobot, CartPole, MountainCar, Reacher]
seeds: 2
total_steps: 200000
overrides:
  mb_mf: {model_hidden_sizes: [200, 200]}
jobs: 2
threads: 1
