# Per-env settings of mbbl-metrpo's configs/params_<env>_template.json (the command line still wins).
# Envs not listed run the defaults of config.yaml: the classic envs' 25 random + 25 on-policy paths, 5 x 4x1000
# members, a 64x64 policy. Every template runs 20 TRPO iterations (the benchmark script's TRPO_ITERATION).
Reacher: {random_paths: 100, onpolicy_paths: 100, imagined_steps: 25000}
HalfCheetah: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32]}
# the swimmer templates imagine 200-step rollouts of the 1000-step env
Swimmer-v0: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], imagined_horizon: 200}
Swimmer: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], imagined_horizon: 200}
Hopper: {random_paths: 6, onpolicy_paths: 6}
Hopper-ET: {random_paths: 6, onpolicy_paths: 6}
# the walker templates fit one model, not an ensemble
Walker2D: {random_paths: 6, onpolicy_paths: 6, num_members: 1}
Walker2D-ET: {random_paths: 6, onpolicy_paths: 6, num_members: 1}
Ant: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], hidden_sizes: [1000, 1000], gae_lambda: 0.97}
Ant-ET: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], hidden_sizes: [1000, 1000], gae_lambda: 0.97}
SlimHumanoid: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], hidden_sizes: [1000, 1000], gae_lambda: 0.97}
SlimHumanoid-ET: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], hidden_sizes: [1000, 1000], gae_lambda: 0.97}
Humanoid-ET: {random_paths: 6, onpolicy_paths: 6, policy_hidden_sizes: [32, 32], hidden_sizes: [1000, 1000], gae_lambda: 0.97}
