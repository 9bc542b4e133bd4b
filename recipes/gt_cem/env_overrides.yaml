# Per-env settings merged over config.yaml (the command line still wins).
# Planning depths from the comments of MBBL's pets_gt.sh.
HalfCheetah: {horizon: 100}
Walker2D: {horizon: 50}
Walker2D-ET: {horizon: 50}
Hopper: {horizon: 100}
Hopper-ET: {horizon: 100}
Swimmer: {horizon: 50}
Swimmer-v0: {horizon: 50}
Ant: {horizon: 30}
Ant-ET: {horizon: 30}
Reacher: {horizon: 30}
