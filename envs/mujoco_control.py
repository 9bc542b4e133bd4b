"""InvertedPendulum and Reacher on Gymnasium's MuJoCo models."""
from __future__ import annotations

from torchrl_mbrl.envs.definition import EnvDefinition
from torchrl_mbrl.envs.mujoco_sim import (
    MujocoSimulator,
    MujocoTask,
    QposQvelObservation,
    ReacherObservation,
    gymnasium_asset,
    uniform_reset,
)

INVERTED_PENDULUM_TASK = MujocoTask(
    model_path=gymnasium_asset("inverted_pendulum.xml"),
    frame_skip=2,
    observation=lambda: QposQvelObservation(skip=0),
    reset=uniform_reset(0.01, 0.01),
)


def inverted_pendulum_reward(obs, action, xp):
    return -(obs[..., 1] ** 2)


INVERTED_PENDULUM = EnvDefinition(
    name="InvertedPendulum",
    observation_dim=4,
    action_dim=1,
    horizon=100,
    dt=0.04,
    early_termination=False,
    reward=inverted_pendulum_reward,
    termination=None,
    reward_formula="-th^2  (obs = [x, th, xdot, thdot])",
    termination_formula="none",
    make_simulator=lambda num_threads=None: MujocoSimulator(INVERTED_PENDULUM_TASK, num_threads),
    base="Gymnasium inverted_pendulum.xml; the action is the raw motor control (gear 100)",
    original_task="gym_invertedPendulum",
    deviations=(
        "The original wrapper ran 101 transitions (step counter > horizon); we run exactly 100. Pass "
        "horizon=101 to make_env to replay the original count.",
        "Gymnasium's model limits the control to +-3 (gym 0.7.4's did not); the benchmark's actions stay in "
        "[-1, 1], so this only matters for out-of-range actions.",
    ),
)


def _reacher_reset(model, rng):
    qpos = model.qpos0 + rng.uniform(-0.1, 0.1, model.nq)
    # gym 0.7.4's rejection test (|goal| < 2) always passes: the goal is uniform in the square
    qpos[-2:] = rng.uniform(-0.2, 0.2, 2)
    qvel = rng.uniform(-0.005, 0.005, model.nv)
    qvel[-2:] = 0.0
    return qpos, qvel


REACHER_TASK = MujocoTask(
    model_path=gymnasium_asset("reacher.xml"),
    frame_skip=2,
    observation=ReacherObservation,
    reset=_reacher_reset,
)


def reacher_reward(obs, action, xp):
    return -xp.sqrt(xp.sum(obs[..., 8:11] ** 2, -1)) - xp.sum(action**2, -1)


REACHER = EnvDefinition(
    name="Reacher",
    observation_dim=11,
    action_dim=2,
    horizon=50,
    dt=0.02,
    early_termination=False,
    reward=reacher_reward,
    termination=None,
    reward_formula="-||fingertip - target|| - |a|^2  (the distance of the start state, not squared)",
    termination_formula="none",
    make_simulator=lambda num_threads=None: MujocoSimulator(REACHER_TASK, num_threads),
    base="Gymnasium reacher.xml; 11-dim gym-v1 observation (z offset kept)",
    original_task="gym_reacher",
    deviations=(
        "fingertip - target is evaluated at the new state; gym 0.7.4 read body positions one physics substep "
        "stale (before the last substep).",
    ),
)
