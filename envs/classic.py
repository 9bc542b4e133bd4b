"""Pendulum, Acrobot, CartPole and MountainCar with the dynamics of the gym release MBBL ran (0.7.4).

Each task's physics is a small class whose functions take the array namespace ``xp`` (numpy for the live
episode, torch for the batched, differentiable ground-truth model).
"""
from __future__ import annotations

import math

import numpy as np

from torchrl_mbrl.envs.classic_sim import ClassicSimulator
from torchrl_mbrl.envs.definition import EnvDefinition

CLASSIC_HORIZON_NOTE = (
    "The original wrapper ended the episode when its step counter exceeded the horizon, running one extra "
    "transition ({n} instead of {h}); we run exactly the stated horizon. Pass horizon={n} to make_env to "
    "replay the original count."
)


# ---------------------------------------------------------------------------------------------------------
# Pendulum (gym Pendulum-v0)
class PendulumDynamics:
    """theta = 0 is upright; explicit Euler, the angle advanced with the unclipped new velocity."""

    dt, g, m, l, max_speed, max_torque = 0.05, 10.0, 1.0, 1.0, 8.0, 2.0

    def initial_state(self, rng):
        return np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-1.0, 1.0)])

    def step(self, state, action, xp):
        th, thdot = state[..., 0], state[..., 1]
        u = xp.clip(2.0 * action[..., 0], -self.max_torque, self.max_torque)
        acc = -3.0 * self.g / (2.0 * self.l) * xp.sin(th + math.pi) + 3.0 / (self.m * self.l**2) * u
        newthdot = thdot + acc * self.dt
        newth = th + newthdot * self.dt
        return xp.stack([newth, xp.clip(newthdot, -self.max_speed, self.max_speed)], -1)

    def observe(self, state, xp):
        return xp.stack([xp.cos(state[..., 0]), xp.sin(state[..., 0]), state[..., 1]], -1)

    def state_from_obs(self, obs, xp):
        return xp.stack([xp.atan2(obs[..., 1], obs[..., 0]), obs[..., 2]], -1)


def pendulum_reward(obs, action, xp):
    u = xp.clip(2.0 * action[..., 0], -2.0, 2.0)
    return -(obs[..., 0] + 0.1 * xp.abs(obs[..., 1]) + 0.1 * obs[..., 2] ** 2 + 0.001 * u**2)


PENDULUM = EnvDefinition(
    name="Pendulum",
    observation_dim=3,
    action_dim=1,
    horizon=200,
    dt=0.05,
    early_termination=False,
    reward=pendulum_reward,
    termination=None,
    reward_formula="-(cos th + 0.1|sin th| + 0.1 thdot^2 + 0.001 (2a)^2)",
    termination_formula="none",
    make_simulator=lambda **_: ClassicSimulator(PendulumDynamics()),
    base="gym 0.7.4 Pendulum-v0 dynamics (torque = 2a, clipped to +-2)",
    original_task="gym_pendulum",
    # faithful to the original: theta = 0 is upright, so -cos(theta) is largest hanging down at rest
    deviations=(CLASSIC_HORIZON_NOTE.format(n=201, h=200),),
)


# ---------------------------------------------------------------------------------------------------------
# Acrobot (gym Acrobot-v1, "book" dynamics, RK4 over dt = 0.2)
class AcrobotDynamics:
    dt = 0.2
    l1, m1, m2, lc1, lc2, moi, g = 1.0, 1.0, 1.0, 0.5, 0.5, 1.0, 9.8
    max_vel_1, max_vel_2 = 4 * math.pi, 9 * math.pi

    def initial_state(self, rng):
        return rng.uniform(-0.1, 0.1, 4)

    def _dsdt(self, s, torque, xp):
        m1, m2, l1, lc1, lc2, i1, i2, g = self.m1, self.m2, self.l1, self.lc1, self.lc2, self.moi, self.moi, self.g
        th1, th2, dth1, dth2 = s[..., 0], s[..., 1], s[..., 2], s[..., 3]
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * xp.cos(th2)) + i1 + i2
        d2 = m2 * (lc2**2 + l1 * lc2 * xp.cos(th2)) + i2
        phi2 = m2 * lc2 * g * xp.cos(th1 + th2 - math.pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dth2**2 * xp.sin(th2)
            - 2 * m2 * l1 * lc2 * dth2 * dth1 * xp.sin(th2)
            + (m1 * lc1 + m2 * l1) * g * xp.cos(th1 - math.pi / 2)
            + phi2
        )
        ddth2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dth1**2 * xp.sin(th2) - phi2) / (m2 * lc2**2 + i2 - d2**2 / d1)
        ddth1 = -(d2 * ddth2 + phi1) / d1
        return xp.stack([dth1, dth2, ddth1, ddth2], -1)

    def step(self, state, action, xp):
        a = action[..., 0]
        # MBBL's 3-way discretisation of the continuous action into gym's torques {-1, 0, +1}
        torque = (a >= 0.33) * 1.0 - (a < -0.33) * 1.0
        h = self.dt
        k1 = self._dsdt(state, torque, xp)
        k2 = self._dsdt(state + h / 2 * k1, torque, xp)
        k3 = self._dsdt(state + h / 2 * k2, torque, xp)
        k4 = self._dsdt(state + h * k3, torque, xp)
        ns = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        wrap = lambda x: (x + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
        return xp.stack(
            [
                wrap(ns[..., 0]),
                wrap(ns[..., 1]),
                xp.clip(ns[..., 2], -self.max_vel_1, self.max_vel_1),
                xp.clip(ns[..., 3], -self.max_vel_2, self.max_vel_2),
            ],
            -1,
        )

    def observe(self, state, xp):
        th1, th2 = state[..., 0], state[..., 1]
        return xp.stack([xp.cos(th1), xp.sin(th1), xp.cos(th2), xp.sin(th2), state[..., 2], state[..., 3]], -1)

    def state_from_obs(self, obs, xp):
        return xp.stack(
            [xp.atan2(obs[..., 1], obs[..., 0]), xp.atan2(obs[..., 3], obs[..., 2]), obs[..., 4], obs[..., 5]], -1
        )


def acrobot_reward(obs, action, xp):
    return -(obs[..., 0] + obs[..., 0] * obs[..., 2] - obs[..., 1] * obs[..., 3])


ACROBOT = EnvDefinition(
    name="Acrobot",
    observation_dim=6,
    action_dim=1,
    horizon=200,
    dt=0.2,
    early_termination=False,
    reward=acrobot_reward,
    termination=None,
    reward_formula="-cos th1 - cos(th1 + th2)",
    termination_formula="none",
    make_simulator=lambda **_: ClassicSimulator(AcrobotDynamics()),
    base="gym 0.7.4 Acrobot-v1 book dynamics; torque -1 if a < -0.33, +1 if a >= 0.33, else 0",
    original_task="gym_acrobot",
    deviations=(CLASSIC_HORIZON_NOTE.format(n=201, h=200),),
)


# ---------------------------------------------------------------------------------------------------------
# CartPole (gym CartPole-v1)
class CartPoleDynamics:
    gravity, masscart, masspole, length, force_mag, tau = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02

    def initial_state(self, rng):
        return rng.uniform(-0.05, 0.05, 4)

    def step(self, state, action, xp):
        x, x_dot, theta, theta_dot = (state[..., i] for i in range(4))
        force = xp.where(action[..., 0] > 0, self.force_mag, -self.force_mag)
        total_mass = self.masscart + self.masspole
        polemass_length = self.masspole * self.length
        cos, sin = xp.cos(theta), xp.sin(theta)
        temp = (force + polemass_length * theta_dot**2 * sin) / total_mass
        thetaacc = (self.gravity * sin - cos * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * cos**2 / total_mass)
        )
        xacc = temp - polemass_length * thetaacc * cos / total_mass
        return xp.stack(
            [x + self.tau * x_dot, x_dot + self.tau * xacc, theta + self.tau * theta_dot, theta_dot + self.tau * thetaacc],
            -1,
        )

    def observe(self, state, xp):
        return state

    def state_from_obs(self, obs, xp):
        return obs


def cartpole_reward(obs, action, xp):
    return xp.cos(obs[..., 2]) - 0.01 * obs[..., 0] ** 2


CARTPOLE = EnvDefinition(
    name="CartPole",
    observation_dim=4,
    action_dim=1,
    horizon=200,
    dt=0.02,
    early_termination=False,
    reward=cartpole_reward,
    termination=None,
    reward_formula="cos th - 0.01 x^2  (obs = [x, xdot, th, thdot])",
    termination_formula="none",
    make_simulator=lambda **_: ClassicSimulator(CartPoleDynamics()),
    base="gym 0.7.4 CartPole-v1 dynamics; force +10 N if a > 0 else -10 N; no track limit",
    original_task="gym_cartpole",
    deviations=(CLASSIC_HORIZON_NOTE.format(n=201, h=200),),
)


# ---------------------------------------------------------------------------------------------------------
# MountainCar (gym MountainCarContinuous-v0)
class MountainCarDynamics:
    min_position, max_position, max_speed, power = -1.2, 0.6, 0.07, 0.0015

    def initial_state(self, rng):
        return np.array([rng.uniform(-0.6, -0.4), 0.0])

    def step(self, state, action, xp):
        position, velocity = state[..., 0], state[..., 1]
        force = xp.clip(action[..., 0], -1.0, 1.0)
        velocity = xp.clip(velocity + force * self.power - 0.0025 * xp.cos(3 * position), -self.max_speed, self.max_speed)
        position = xp.clip(position + velocity, self.min_position, self.max_position)
        # an inelastic left wall
        velocity = xp.where((position <= self.min_position) & (velocity < 0), 0.0 * velocity, velocity)
        return xp.stack([position, velocity], -1)

    def observe(self, state, xp):
        return state

    def state_from_obs(self, obs, xp):
        return obs


def mountain_car_reward(obs, action, xp):
    return obs[..., 0]


MOUNTAIN_CAR = EnvDefinition(
    name="MountainCar",
    observation_dim=2,
    action_dim=1,
    horizon=200,
    dt=1.0,  # the dynamics have no time unit: one step
    early_termination=False,
    reward=mountain_car_reward,
    termination=None,
    reward_formula="position",
    termination_formula="none",
    make_simulator=lambda **_: ClassicSimulator(MountainCarDynamics()),
    base="gym 0.7.4 MountainCarContinuous-v0 dynamics (action clipped to +-1); gym's goal bonus discarded",
    original_task="gym_mountain",
    deviations=(CLASSIC_HORIZON_NOTE.format(n=201, h=200),),
)
