# Per-env settings merged over each variant's config (the command line still wins), one section per variant.

rs: {}

pets_rs: {}

pets_cem:
  # PETS's horizon 100 for Walker2D and Hopper (the paper; POPLIN's configs use 30).
  Walker2D: {horizon: 100}
  Walker2D-ET: {horizon: 100}
  Hopper: {horizon: 100}
  Hopper-ET: {horizon: 100}
  # a dm_control task with a learned reward: PlaNet's action repeat and planning horizon for cartpole, one
  # episode (1000 control steps / 8) per batch
  dmc/cartpole-swingup: {action_repeat: 8, frames_per_batch: 125, horizon: 12, init_random_steps: 125}

gt_rs: {}

gt_cem:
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
