# Per-env settings merged over config.yaml (the command line still wins).
# One episode per batch (PETS: one rollout per iteration); PETS's horizon 100 for Walker2D and Hopper.
Pendulum: {frames_per_batch: 200}
InvertedPendulum: {frames_per_batch: 100}
Acrobot: {frames_per_batch: 200}
CartPole: {frames_per_batch: 200}
MountainCar: {frames_per_batch: 200}
Reacher: {frames_per_batch: 50}
Walker2D: {horizon: 100}
Walker2D-ET: {horizon: 100}
Hopper: {horizon: 100}
Hopper-ET: {horizon: 100}
