# Per-env settings merged over config.yaml (the command line still wins).
# MBBL's ilqr.sh: max_timesteps and timesteps_per_batch (one episode) per env.
InvertedPendulum: {total_steps: 2000, frames_per_batch: 100, checkpoint_every: 100}
Reacher: {frames_per_batch: 50, checkpoint_every: 50}
