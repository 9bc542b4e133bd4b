# PETS-CEM on Gymnasium's InvertedPendulum-v5 registered with its termination rule (benchmarks/registered_envs.py:
# |pole angle| > 0.2 ends an episode), which Gymnasium does not give a model: imagined rollouts are masked after a
# predicted fall (termination=mask); the reward is still learned. The same settings as gym_pets.yaml otherwise.
#   TORCHRL_MBRL_ENVS=registered_envs PYTHONPATH=benchmarks python -m torchrl_mbrl.bench run config=benchmarks/sweeps/gym_pets_termination.yaml
#   TORCHRL_MBRL_ENVS=registered_envs PYTHONPATH=benchmarks python benchmarks/random_baseline.py benchmarks/sweeps/gym_pets_termination.yaml --episodes 10
#   TORCHRL_MBRL_ENVS=registered_envs PYTHONPATH=benchmarks python -m torchrl_mbrl.bench report config=benchmarks/sweeps/gym_pets_termination.yaml baselines=benchmarks/results/gym_pets_termination/random.csv
name: gym_pets_termination
out: benchmarks/results
algos: [pets_cem]
envs: [InvertedPendulum-v5-with-termination]
seeds: 3
total_steps:
  pets_cem: 1500
overrides:
  pets_cem: {population: 250, num_elites: 25, cem_iterations: 4, horizon: 20, num_members: 5,
             hidden_sizes: [200, 200, 200],
             weight_decay: [2.5e-5, 5.0e-5, 7.5e-5, 1.0e-4], propagation: fixed_model, num_particles: 5,
             model_epochs: 50, termination: mask,
             # gym:InvertedPendulum-v5's per-env defaults (recipes/shooting/env_overrides.yaml), which a registered
             # name does not get: one random batch, a refit per 200 steps on all of them, CEM's variance for [-3, 3]
             frames_per_batch: 200, init_random_steps: 200, train_on: all, cem_init_variance: 2.25}
jobs: 2
threads: 1
