"""The MuJoCo locomotion tasks: HalfCheetah, the Swimmers, Ant, Walker2D, Hopper and the Humanoids.

Observations are raw ``qpos`` (without the root x, or x and y) and ``qvel``, unclipped; rewards use the
velocity stored in the start observation, as MBBL's wrappers did. The -ET variants share everything with
their base task except the alive bonus and the termination rule.

Faithful to the original (and unlike Gymnasium v5): the root x (and y) starts at exactly 0 (MBBL reset
twice and rebuilt the state from the observation; sampling once and zeroing the root gives the same
distribution); the ET alive bonus is read from the start observation, so the step into a terminal state
still earns it; the non-ET variants pay a constant alive bonus even when fallen; Humanoid actions are
clamped to the model's ctrlrange [-0.4, 0.4] by MuJoCo while the control cost sees the raw action; and
left_hip_y's range is restored to gym 0.7.4's [-120, 20] degrees (Gymnasium: [-110, 20]).
"""
from __future__ import annotations

from importlib import resources

import mujoco

from torchrl_mbrl.envs.definition import EnvDefinition
from torchrl_mbrl.envs.mujoco_sim import (
    MujocoSimulator,
    MujocoTask,
    QposQvelObservation,
    TipVelocityObservation,
    gymnasium_asset,
    uniform_reset,
)


def _definition(name, task, *, obs, act, dt, reward, formula, termination=None, stop="none", base, original, notes=()):
    return EnvDefinition(
        name=name,
        observation_dim=obs,
        action_dim=act,
        horizon=1000,
        dt=dt,
        early_termination=termination is not None,
        reward=reward,
        termination=termination,
        reward_formula=formula,
        termination_formula=stop,
        make_simulator=lambda num_threads=None: MujocoSimulator(task, num_threads),
        base=base,
        original_task=original,
        deviations=tuple(notes),
    )


def _ctrl_cost(action, xp, coeff):
    return coeff * xp.sum(action**2, -1)


# ---- HalfCheetah ------------------------------------------------------------------------------------------
HALF_CHEETAH_TASK = MujocoTask(
    model_path=gymnasium_asset("half_cheetah.xml"),
    frame_skip=5,
    observation=lambda: QposQvelObservation(skip=1),
    reset=uniform_reset(0.1, 0.1, qvel_gaussian=True, zero_root=1),
)
HALF_CHEETAH = _definition(
    "HalfCheetah",
    HALF_CHEETAH_TASK,
    obs=17,
    act=6,
    dt=0.05,
    reward=lambda o, a, xp: o[..., 8] - _ctrl_cost(a, xp, 0.1),
    formula="vx - 0.1|a|^2  (vx = obs[8])",
    base="Gymnasium half_cheetah.xml",
    original="gym_cheetah",
)

# ---- Swimmers ---------------------------------------------------------------------------------------------
SWIMMER_V0_TASK = MujocoTask(
    model_path=gymnasium_asset("swimmer.xml"),
    frame_skip=4,
    observation=lambda: QposQvelObservation(skip=2),
    reset=uniform_reset(0.1, 0.1, zero_root=2),
)
SWIMMER_V0 = _definition(
    "Swimmer-v0",
    SWIMMER_V0_TASK,
    obs=8,
    act=2,
    dt=0.04,
    reward=lambda o, a, xp: o[..., 3] - _ctrl_cost(a, xp, 1e-4),
    formula="vx - 1e-4|a|^2  (vx = obs[3], the middle link's velocity)",
    base="Gymnasium swimmer.xml",
    original="gym_swimmer",
)

FIXED_SWIMMER_TASK = MujocoTask(
    model_path=resources.files("torchrl_mbrl.suite") / "assets" / "fixed_swimmer.xml",
    frame_skip=4,
    observation=lambda: TipVelocityObservation(skip=2, site="tip", dt=0.04),
    reset=uniform_reset(0.1, 0.1),
)
SWIMMER = _definition(
    "Swimmer",
    FIXED_SWIMMER_TASK,
    obs=9,
    act=2,
    dt=0.04,
    reward=lambda o, a, xp: o[..., 8] - _ctrl_cost(a, xp, 1e-4),
    formula="vx_tip - 1e-4|a|^2  (vx_tip = obs[8], finite-difference head-tip velocity)",
    base="envs/assets/fixed_swimmer.xml (the swimmer with its velocity sensor at the head tip)",
    original="gym_fswimmer",
    notes=(
        "The reset observation's tip velocity is 0; the original carried over a stale value from the "
        "previous episode.",
        "The tip velocity is the finite difference of the tip's x between the exact states before and after "
        "the transition; the original read both positions one physics substep stale.",
    ),
)

# ---- Ant --------------------------------------------------------------------------------------------------
ANT_TASK = MujocoTask(
    model_path=gymnasium_asset("ant.xml"),
    frame_skip=5,
    observation=lambda: QposQvelObservation(skip=2),
    reset=uniform_reset(0.1, 0.1, qvel_gaussian=True, zero_root=2),
)


def _ant_reward(alive):
    return lambda o, a, xp: o[..., 13] - _ctrl_cost(a, xp, 0.1) - 3.0 * (o[..., 0] - 0.57) ** 2 + alive(o[..., 0])


ANT = _definition(
    "Ant",
    ANT_TASK,
    obs=27,
    act=8,
    dt=0.05,
    reward=_ant_reward(lambda z: 1.0),
    formula="vx - 0.1|a|^2 - 3(z - 0.57)^2 + 1  (z = obs[0], vx = obs[13])",
    base="Gymnasium ant.xml, no contact forces in the observation",
    original="gym_ant",
)
ANT_ET = _definition(
    "Ant-ET",
    ANT_TASK,
    obs=27,
    act=8,
    dt=0.05,
    reward=_ant_reward(lambda z: ((z >= 0.2) & (z <= 1.0)) * 1.0),
    formula="vx - 0.1|a|^2 - 3(z - 0.57)^2 + 1[0.2 <= z <= 1]",
    termination=lambda o, xp: (o[..., 0] > 1.0) | (o[..., 0] < 0.2),
    stop="z > 1.0 or z < 0.2",
    base="Gymnasium ant.xml, no contact forces in the observation",
    original="gym_fant",
)

# ---- Walker2D ---------------------------------------------------------------------------------------------
# walker2d.xml keeps the original foot frictions (right 0.9, left 1.9); walker2d_v5.xml sets both to 1.9
WALKER_TASK = MujocoTask(
    model_path=gymnasium_asset("walker2d.xml"),
    frame_skip=4,
    observation=lambda: QposQvelObservation(skip=1),
    reset=uniform_reset(0.005, 0.005, zero_root=1),
)


def _walker_healthy(o):
    return (o[..., 0] > 0.8) & (o[..., 0] < 2.0) & (o[..., 1] > -1.0) & (o[..., 1] < 1.0)


def _alive_walker_reward(alive):
    return lambda o, a, xp: o[..., 8] - _ctrl_cost(a, xp, 0.1) - 3.0 * (o[..., 0] - 1.3) ** 2 + alive(o)


WALKER = _definition(
    "Walker2D",
    WALKER_TASK,
    obs=17,
    act=6,
    dt=0.008,
    reward=_alive_walker_reward(lambda o: 1.0),
    formula="vx - 0.1|a|^2 - 3(z - 1.3)^2 + 1  (z = obs[0], vx = obs[8])",
    base="Gymnasium walker2d.xml (foot frictions 0.9 / 1.9)",
    original="gym_walker2d",
)
WALKER_ET = _definition(
    "Walker2D-ET",
    WALKER_TASK,
    obs=17,
    act=6,
    dt=0.008,
    reward=_alive_walker_reward(lambda o: _walker_healthy(o) * 1.0),
    formula="vx - 0.1|a|^2 - 3(z - 1.3)^2 + 1[0.8 < z < 2 and |angle| < 1]",
    termination=lambda o, xp: ~_walker_healthy(o),
    stop="z >= 2.0 or z <= 0.8 or |angle| >= 1.0",
    base="Gymnasium walker2d.xml (foot frictions 0.9 / 1.9)",
    original="gym_fwalker2d",
)

# ---- Hopper -----------------------------------------------------------------------------------------------
HOPPER_TASK = MujocoTask(
    model_path=gymnasium_asset("hopper.xml"),
    frame_skip=4,
    observation=lambda: QposQvelObservation(skip=1),
    reset=uniform_reset(0.005, 0.005, zero_root=1),
)


def _hopper_healthy(o):
    return (o[..., 0] > 0.7) & (o[..., 1] > -0.2) & (o[..., 1] < 0.2)


def _alive_hopper_reward(alive):
    return lambda o, a, xp: o[..., 5] - _ctrl_cost(a, xp, 0.1) - 3.0 * (o[..., 0] - 1.3) ** 2 + alive(o)


HOPPER = _definition(
    "Hopper",
    HOPPER_TASK,
    obs=11,
    act=3,
    dt=0.008,
    reward=_alive_hopper_reward(lambda o: 1.0),
    formula="vx - 0.1|a|^2 - 3(z - 1.3)^2 + 1  (z = obs[0], vx = obs[5])",
    base="Gymnasium hopper.xml",
    original="gym_hopper",
)
HOPPER_ET = _definition(
    "Hopper-ET",
    HOPPER_TASK,
    obs=11,
    act=3,
    dt=0.008,
    reward=_alive_hopper_reward(lambda o: _hopper_healthy(o) * 1.0),
    formula="vx - 0.1|a|^2 - 3(z - 1.3)^2 + 1[z > 0.7 and |angle| < 0.2]",
    termination=lambda o, xp: ~_hopper_healthy(o),
    stop="z <= 0.7 or |angle| >= 0.2",
    base="Gymnasium hopper.xml",
    original="gym_fhopper",
)


# ---- Humanoids --------------------------------------------------------------------------------------------
def _restore_hip_range(spec: mujoco.MjSpec) -> None:
    # gym 0.7.4's humanoid.xml let left_hip_y reach -120 degrees; Gymnasium's stops at -110
    spec.joint("left_hip_y").range = [-120.0, 20.0]


def _humanoid_with_force_probe(spec: mujoco.MjSpec) -> None:
    _restore_hip_range(spec)
    # an acceleration sensor makes mj_forward compute cfrc_ext, which the 376-dim observation reads
    spec.worldbody.first_body().add_site(name="force_probe")
    spec.add_sensor(type=mujoco.mjtSensor.mjSENS_ACCELEROMETER, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="force_probe")


SLIM_HUMANOID_TASK = MujocoTask(
    model_path=gymnasium_asset("humanoid.xml"),
    frame_skip=5,
    observation=lambda: QposQvelObservation(skip=2),
    reset=uniform_reset(0.01, 0.01),
    edit=_restore_hip_range,
)
HUMANOID_TASK = MujocoTask(
    model_path=gymnasium_asset("humanoid.xml"),
    frame_skip=5,
    observation=lambda: QposQvelObservation(skip=2, extra_fields=("cinert", "cvel", "qfrc_actuator", "cfrc_ext")),
    reset=uniform_reset(0.01, 0.01),
    edit=_humanoid_with_force_probe,
)


def _humanoid_reward(o, a, xp):
    return (50.0 / 3.0) * o[..., 22] - _ctrl_cost(a, xp, 0.1) + 5.0 * ((o[..., 0] >= 1.0) & (o[..., 0] <= 2.0))


def _humanoid_et_reward(o, a, xp):
    impact = xp.clip(5e-7 * xp.sum(o[..., -84:] ** 2, -1), None, 10.0)
    return _humanoid_reward(o, a, xp) - impact


def _humanoid_fallen(o, xp):
    return (o[..., 0] < 1.0) | (o[..., 0] > 2.0)


HUMANOID_FORMULA = "(0.25/0.015) vx - 0.1|a|^2 + 5 * 1[1 <= z <= 2]  (z = obs[0], vx = obs[22])"
SLIM_HUMANOID = _definition(
    "SlimHumanoid",
    SLIM_HUMANOID_TASK,
    obs=45,
    act=17,
    dt=0.015,
    reward=_humanoid_reward,
    formula=HUMANOID_FORMULA,
    base="Gymnasium humanoid.xml, qpos/qvel observation",
    original="gym_nostopslimhumanoid",
)
SLIM_HUMANOID_ET = _definition(
    "SlimHumanoid-ET",
    SLIM_HUMANOID_TASK,
    obs=45,
    act=17,
    dt=0.015,
    reward=_humanoid_reward,
    formula=HUMANOID_FORMULA,
    termination=_humanoid_fallen,
    stop="z < 1.0 or z > 2.0",
    base="Gymnasium humanoid.xml, qpos/qvel observation",
    original="gym_slimhumanoid",
)
HUMANOID_ET = _definition(
    "Humanoid-ET",
    HUMANOID_TASK,
    obs=376,
    act=17,
    dt=0.015,
    reward=_humanoid_et_reward,
    formula=HUMANOID_FORMULA[: HUMANOID_FORMULA.index("  (")] + " - min(5e-7 |cfrc_ext|^2, 10)",
    termination=_humanoid_fallen,
    stop="z < 1.0 or z > 2.0",
    base="Gymnasium humanoid.xml, gym-v1's 376-dim observation (qpos, qvel, cinert, cvel, qfrc_actuator, cfrc_ext)",
    original="gym_humanoid",
    notes=(
        "cinert, cvel, qfrc_actuator and cfrc_ext are computed by mj_forward at the new state; gym 0.7.4 read "
        "them from MuJoCo 1.31's last substep, so their values are not comparable.",
    ),
)
