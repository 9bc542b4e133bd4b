# SAC on a Gymnasium MuJoCo task through the harness: InvertedPendulum-v5, 5000 steps, 1 seed (rlkit's protocol:
# the metric is the deterministic evaluation episodes).
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/gym_sac.yaml
#   python benchmarks/random_baseline.py benchmarks/sweeps/gym_sac.yaml --episodes 10
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/gym_sac.yaml baselines=benchmarks/results/gym_sac/random.csv
name: gym_sac
out: benchmarks/results
algos: [sac]
envs: [gym:InvertedPendulum-v5]
seeds: 1
total_steps: 5000
jobs: 1
threads: 1
