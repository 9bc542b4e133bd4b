# PETS-CEM on two Gymnasium envs as Gymnasium gives them (no analytic reward, no termination function: the reward
# is learned, imagination never ends an episode), 3 seeds, 2000 and 1000 steps, at planner and model sizes for one
# thread: CEM of 250 candidates, 25 elites, 4 iterations, horizon 20, on an ensemble of 5 members of 3 x 200 units
# with 5 particles (TS-inf), refitted after every batch for 50 epochs (env_overrides.yaml: one 200-step batch, of
# one Pendulum episode or every InvertedPendulum step). InvertedPendulum with its termination rule registered:
# gym_pets_termination.yaml.
#   python -m torchrl_mbrl.bench run config=benchmarks/sweeps/gym_pets.yaml
#   python benchmarks/random_baseline.py benchmarks/sweeps/gym_pets.yaml --episodes 10
#   python -m torchrl_mbrl.bench report config=benchmarks/sweeps/gym_pets.yaml baselines=benchmarks/results/gym_pets/random.csv
name: gym_pets
out: benchmarks/results
algos: [pets_cem]
envs: [gym:Pendulum-v1, gym:InvertedPendulum-v5]
seeds: 3
total_steps:
  pets_cem: {gym:Pendulum-v1: 2000, gym:InvertedPendulum-v5: 1000}
overrides:
  pets_cem: {population: 250, num_elites: 25, cem_iterations: 4, horizon: 20, num_members: 5,
             hidden_sizes: [200, 200, 200],
             weight_decay: [2.5e-5, 5.0e-5, 7.5e-5, 1.0e-4], propagation: fixed_model, num_particles: 5,
             model_epochs: 50}
jobs: 2
threads: 1
