# Per-env settings merged over config.yaml (the command line still wins).
# init_state: the state MBBL's get_x0 gave init_lqr (its first 2 x action_dim coordinates, the guessed
# positions and velocities, are the ones the initial controller holds).
Pendulum: {init_state: [1.0, 0.0, 0.0]}                 # cos, sin, angular velocity
Acrobot: {init_state: [1.0, 0.0, 1.0, 0.0, 0.0, 0.0]}
CartPole: {init_state: [0.0, 0.0, 0.0, 0.0]}
MountainCar: {init_state: [-0.5, 0.0]}
InvertedPendulum: {init_state: [0.0, 0.0, 0.0, 0.0]}    # init_qpos, init_qvel
# cos(theta) x2, sin(theta) x2, target, joint velocities, fingertip at zero angles (target at the origin)
Reacher: {init_state: [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.21, 0.0, 0.01]}
