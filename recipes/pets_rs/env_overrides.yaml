# Per-env settings merged over config.yaml (the command line still wins).
# One episode per batch (PETS: one rollout per iteration).
Pendulum: {frames_per_batch: 200}
InvertedPendulum: {frames_per_batch: 100}
Acrobot: {frames_per_batch: 200}
CartPole: {frames_per_batch: 200}
MountainCar: {frames_per_batch: 200}
Reacher: {frames_per_batch: 50}
