# Per-env settings merged over config.yaml (the command line still wins).
# MBBL's ilqr.sh: max_timesteps and timesteps_per_batch (one episode) per env.
InvertedPendulum: {total_steps: 2000, frames_per_batch: 100, checkpoint_every: 100}
# Reacher usually accepts the full step and every row costs physics: two step sizes per rollout
# (1.95 s per env step against 2.46 s with ten, measured on 2 cores)
Reacher: {frames_per_batch: 50, checkpoint_every: 50, steps_per_pass: 2}
