"""MuJoCo simulators of the suite: one live episode, and the batched ground-truth model on the same model.

The live episode steps one ``MjData`` (``mj_step`` repeated ``frame_skip`` times). The ground-truth model
rebuilds every state from its observation as MBBL did (unobserved root coordinates set to 0, nothing else
restored), then rolls all of them forward at once on a thread pool with ``mujoco.rollout``, each action
held for ``frame_skip`` physics steps. Observation terms that are not plain ``qpos``/``qvel`` (Reacher's
fingertip offset, the fixed Swimmer's tip velocity, Humanoid's inertias and forces) are read from MuJoCo at
the new state: those environments step on one ``mujoco.batch.Batch`` instead, which computes the fields in
the same threaded call. Whole open-loop sequences (``predict_sequence``) rebuild the state from the first
observation only and carry it, warm start included, through every step: one ``mujoco.rollout`` call of
H x frame_skip physics steps, or H batch steps where fields are read.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import mujoco
import numpy as np
import torch
from mujoco import batch as mj_batch
from mujoco import rollout as mj_rollout

__all__ = [
    "MujocoTask",
    "MujocoSimulator",
    "QposQvelObservation",
    "ReacherObservation",
    "TipVelocityObservation",
    "uniform_reset",
    "gymnasium_asset",
]

Fields = Mapping[str, np.ndarray]


def gymnasium_asset(filename: str) -> Path:
    """Path of a MuJoCo model shipped with Gymnasium (``gymnasium/envs/mujoco/assets``)."""
    import gymnasium.envs.mujoco

    return Path(gymnasium.envs.mujoco.__file__).parent / "assets" / filename


class QposQvelObservation:
    """``qpos[skip:] ⊕ qvel``, then MjData fields read at the new state, each flattened per sample.

    ``skip`` root coordinates (x, or x and y) are not observed; the state rebuilt from an observation sets
    them to 0, which is exact for the translation-invariant locomotion models.
    """

    def __init__(self, skip: int, extra_fields: Sequence[str] = ()):
        self.skip = skip
        self.fields = tuple(extra_fields)
        # cinert/cvel/qfrc_actuator/cfrc_ext need the full forward pass; plain qpos/qvel need nothing
        self.stage = "forward" if self.fields else None
        self.needs_before = False

    def bind(self, model: mujoco.MjModel) -> QposQvelObservation:
        self.nq, self.nv = model.nq, model.nv
        return self

    def observe(self, qpos: np.ndarray, qvel: np.ndarray, now: Fields, before: Fields | None) -> np.ndarray:
        parts = [qpos[:, self.skip :], qvel] + [now[f].reshape(len(qpos), -1) for f in self.fields]
        return np.concatenate(parts, axis=-1)

    def state_from_obs(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.nq - self.skip
        qpos = np.zeros((len(obs), self.nq))
        qpos[:, self.skip :] = obs[:, :n]
        return qpos, obs[:, n : n + self.nv]


class TipVelocityObservation(QposQvelObservation):
    """The fixed Swimmer's observation: ``qpos[2:] ⊕ qvel ⊕ vx_tip``.

    ``vx_tip`` is the finite-difference x-velocity of a site over the transition, (x_after - x_before) / dt,
    with both positions evaluated at the exact states (MBBL read them one physics substep stale).
    """

    def __init__(self, skip: int, site: str, dt: float):
        super().__init__(skip)
        self.site, self.dt = site, dt
        self.fields = ("site_xpos",)
        self.stage = "kinematics"
        self.needs_before = True

    def bind(self, model: mujoco.MjModel) -> TipVelocityObservation:
        super().bind(model)
        self.site_id = model.site(self.site).id
        return self

    def observe(self, qpos, qvel, now, before):
        x_now = now["site_xpos"][:, self.site_id, 0]
        # at reset there is no previous position: the tip velocity starts at 0
        vx = np.zeros_like(x_now) if before is None else (x_now - before["site_xpos"][:, self.site_id, 0]) / self.dt
        return np.concatenate([qpos[:, self.skip :], qvel, vx[:, None]], axis=-1)

    def state_from_obs(self, obs):
        return super().state_from_obs(obs[:, :-1])


class ReacherObservation:
    """Reacher's 11 dims: ``cos q0, cos q1, sin q0, sin q1, target xy, arm qvel, fingertip - target (xyz)``."""

    fields = ("xpos",)
    stage = "kinematics"
    needs_before = False

    def bind(self, model: mujoco.MjModel) -> ReacherObservation:
        self.nq, self.nv = model.nq, model.nv
        self.fingertip, self.target = model.body("fingertip").id, model.body("target").id
        return self

    def observe(self, qpos, qvel, now, before):
        xpos = now["xpos"]
        return np.concatenate(
            [np.cos(qpos[:, :2]), np.sin(qpos[:, :2]), qpos[:, 2:4], qvel[:, :2], xpos[:, self.fingertip] - xpos[:, self.target]],
            axis=-1,
        )

    def state_from_obs(self, obs):
        qpos = np.stack([np.arctan2(obs[:, 2], obs[:, 0]), np.arctan2(obs[:, 3], obs[:, 1]), obs[:, 4], obs[:, 5]], -1)
        qvel = np.zeros((len(obs), self.nv))
        qvel[:, :2] = obs[:, 6:8]  # the target does not move
        return qpos, qvel


ResetFn = Callable[[mujoco.MjModel, np.random.Generator], tuple[np.ndarray, np.ndarray]]


def uniform_reset(qpos_noise: float, qvel_noise: float, *, qvel_gaussian: bool = False, zero_root: int = 0) -> ResetFn:
    """Gym's reset: ``qpos0 + U(±qpos_noise)``, ``U(±qvel_noise)`` (or ``qvel_noise * N(0, 1)``), root zeroed.

    ``zero_root`` leading qpos entries (root x, or x and y) are set to exactly 0 afterwards, as MBBL's reset
    did for the walker-type environments.
    """

    def reset(model: mujoco.MjModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        qpos = model.qpos0 + rng.uniform(-qpos_noise, qpos_noise, model.nq)
        if qvel_gaussian:
            qvel = qvel_noise * rng.standard_normal(model.nv)
        else:
            qvel = rng.uniform(-qvel_noise, qvel_noise, model.nv)
        qpos[:zero_root] = 0.0
        return qpos, qvel

    return reset


@dataclass(frozen=True)
class MujocoTask:
    """How one environment uses a MuJoCo model.

    Attributes:
        model_path: the MJCF file.
        frame_skip: physics steps per transition (the action is held over them).
        observation: a ``*Observation`` object (``fields``, ``stage``, ``observe``, ``state_from_obs``).
        reset: samples ``(qpos, qvel)`` of an initial state.
        edit: optional changes to the model, applied to its ``MjSpec`` before compiling.
    """

    model_path: Path
    frame_skip: int
    observation: Callable[[], object]
    reset: ResetFn
    edit: Callable[[mujoco.MjSpec], None] | None = None

    def compile(self) -> mujoco.MjModel:
        spec = mujoco.MjSpec.from_file(str(self.model_path))
        if self.edit is not None:
            self.edit(spec)
        with warnings.catch_warnings():
            # Gymnasium's half_cheetah.xml uses the deprecated (still honoured) settotalmass attribute
            warnings.filterwarnings("ignore", message=".*settotalmass.*")
            return spec.compile()


_STAGES = {"kinematics": mujoco.mjtStage.mjSTAGE_POS, "forward": mujoco.mjtStage.mjSTAGE_ACC}


class MujocoSimulator:
    """A live MuJoCo episode plus the batched ground-truth model of the same physics.

    Args:
        task: the environment's :class:`MujocoTask`.
        num_threads: threads for the batched ground-truth model (default: all cores).
    """

    def __init__(self, task: MujocoTask, num_threads: int | None = None):
        self.task = task
        self.model = task.compile()
        self.data = mujoco.MjData(self.model)
        self.frame_skip = task.frame_skip
        self.observation = task.observation().bind(self.model)
        self.num_threads = num_threads or os.cpu_count() or 1
        self._fields_before = None
        # batched machinery, built on the first predict()
        self._rollout = None
        self._thread_data = None
        self._batch = None
        self._buffers = None
        self._nstate = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS.value)

    # ---- live episode ----------------------------------------------------------------------------
    def _read_fields(self) -> dict[str, np.ndarray]:
        stage = self.observation.stage
        if stage == "kinematics":
            mujoco.mj_kinematics(self.model, self.data)
        elif stage == "forward":
            mujoco.mj_forward(self.model, self.data)
        return {f: getattr(self.data, f)[None].copy() for f in self.observation.fields}

    def _observe_live(self, before) -> np.ndarray:
        now = self._read_fields()
        obs = self.observation.observe(self.data.qpos[None], self.data.qvel[None], now, before)
        self._fields_before = now
        return obs[0]

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = self.task.reset(model, rng)
        mujoco.mj_forward(model, data)
        return self._observe_live(None)

    def step(self, action: np.ndarray) -> np.ndarray:
        # MuJoCo clamps ctrl to the ctrlrange of ctrllimited actuators (Humanoid's +-0.4)
        self.data.ctrl[:] = action
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        return self._observe_live(self._fields_before)

    # MuJoCo's integration state is everything mj_step reads (time, qpos, qvel, act, warm start, ctrl,
    # applied forces, mocap, ...); derived fields are recomputed by the next step and observation. The
    # previous step's fields are kept too: the fixed Swimmer's tip velocity differences against them.
    _STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

    def state_dict(self) -> dict:
        """The live episode's full physical state, bit for bit, as plain tensors (``torch.load(weights_only=True)``
        reads it back)."""
        physics = np.empty(mujoco.mj_stateSize(self.model, self._STATE_SPEC.value))
        mujoco.mj_getState(self.model, self.data, physics, self._STATE_SPEC.value)
        before = None
        if self.observation.needs_before and self._fields_before is not None:
            before = {f: torch.from_numpy(v.copy()) for f, v in self._fields_before.items()}
        return {"state_spec": int(self._STATE_SPEC.value), "physics": torch.from_numpy(physics),
                "fields_before": before}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved: the next :meth:`step` continues that episode.

        Raises:
            ValueError: the state was saved from another model (or a MuJoCo version whose state layout differs).
        """
        spec, physics = int(state["state_spec"]), state["physics"].detach().cpu().numpy().astype(np.float64)
        size = mujoco.mj_stateSize(self.model, spec)
        if physics.shape != (size,):
            raise ValueError(f"the saved MuJoCo state has {physics.size} values where this model's state (spec {spec}) "
                             f"has {size}: it was saved from another environment or MuJoCo version")
        mujoco.mj_resetData(self.model, self.data)  # clears what the state does not hold (derived fields)
        mujoco.mj_setState(self.model, self.data, physics, spec)
        before = state.get("fields_before")
        self._fields_before = None if before is None else {f: v.numpy().copy() for f, v in before.items()}

    # ---- batched ground-truth model ------------------------------------------------------------------
    def predict_numpy(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Next observations ``(B, obs_dim)`` from observations ``(B, obs_dim)`` and actions ``(B, action_dim)``:
        each transition a sequence of one, from the state rebuilt from its observation."""
        return self.predict_sequence_numpy(obs, np.asarray(action)[:, None])[:, 0]

    def predict_sequence_numpy(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Observations ``(B, H, obs_dim)`` after each of H transitions: the state rebuilt from the start
        observations ``(B, obs_dim)`` once, then simulated through the actions ``(B, H, action_dim)`` with MuJoCo's
        warm start carried along, as one live episode would step (one ``mujoco.rollout`` call of H x frame_skip
        physics steps for plain qpos/qvel observations)."""
        qpos, qvel = self.observation.state_from_obs(obs.astype(np.float64, copy=False))
        actions = np.asarray(actions, dtype=np.float64)
        if self.observation.fields:
            return self._sequence_on_batch(qpos, qvel, actions)
        return self._sequence_by_rollout(qpos, qvel, actions)

    def _sequence_by_rollout(self, qpos: np.ndarray, qvel: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Plain qpos/qvel observations: one ``mujoco.rollout`` call over the batch."""
        if self._rollout is None:
            self._rollout = mj_rollout.Rollout(nthread=self.num_threads)
            self._thread_data = [mujoco.MjData(self.model) for _ in range(self.num_threads)]
        (n, horizon, nu), skip = actions.shape, self.frame_skip
        nq, nv, steps = self.model.nq, self.model.nv, horizon * skip
        if self._buffers is None or self._buffers[2].shape[:2] != (n, steps):
            # preallocated, so that the rollout call can skip its argument checks and allocations
            self._buffers = (
                [self.model] * n,
                np.zeros((n, self._nstate)),
                np.zeros((n, steps, nu)),
                np.zeros((n, steps, self._nstate)),
                np.zeros((n, steps, self.model.nsensordata)),
            )
        models, start, control, states, sensordata = self._buffers
        start[:, 1 : 1 + nq] = qpos  # full-physics state layout: time, qpos, qvel, act, ...
        start[:, 1 + nq : 1 + nq + nv] = qvel
        control.reshape(n, horizon, skip, nu)[:] = actions[:, :, None, :]  # each action held for frame_skip steps
        self._rollout.rollout(
            models, self._thread_data, start, control, nstep=steps, state=states, sensordata=sensordata, skip_checks=True,
        )
        after = states[:, skip - 1 :: skip].reshape(n * horizon, -1)  # the state after each transition
        obs = self.observation.observe(after[:, 1 : 1 + nq], after[:, 1 + nq : 1 + nq + nv], None, None)
        return obs.reshape(n, horizon, -1)

    def _sequence_on_batch(self, qpos: np.ndarray, qvel: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Observations with derived MjData fields: each transition one ``mujoco.batch`` call that steps and
        computes them."""
        n, horizon = actions.shape[:2]
        b, bound = self._batch_of(n)
        ids = None if n == b.nsim else np.arange(n)
        stage, fields = _STAGES[self.observation.stage], self.observation.fields
        bound["qpos"][:n], bound["qvel"][:n] = qpos, qvel
        bound["qacc_warmstart"][:n] = 0.0  # not recoverable from an observation (MBBL did not restore it)
        before = None
        if self.observation.needs_before:
            b.forward(ids, stage=stage)
            before = {f: bound[f][:n].copy() for f in fields}
        observations = []
        for t in range(horizon):  # from the second transition on, the batch carries the warm start
            bound["ctrl"][:n] = actions[:, t]
            b.step(ids, nstep=self.frame_skip, stage=stage)  # frame_skip physics steps, then the observation's stages
            now = {f: bound[f][:n] for f in fields}
            observations.append(self.observation.observe(bound["qpos"][:n], bound["qvel"][:n], now, before))
            if self.observation.needs_before:  # the next step overwrites the bound fields
                before = {f: field.copy() for f, field in now.items()}
        return np.stack(observations, axis=1)

    def _batch_of(self, n: int):
        if self._batch is None or self._batch.nsim < n:
            self._batch = mj_batch.Batch(self.model, n, nthread=self.num_threads)
            # fields must be bound before a call to be copied out by it
            names = ("qpos", "qvel", "ctrl", "qacc_warmstart") + self.observation.fields
            self._bound = {f: self._batch.bind(f) for f in names}
        return self._batch, self._bound

    def predict_sequence(self, observation: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        obs = observation.detach().to("cpu", torch.float64).numpy()
        act = actions.detach().to("cpu", torch.float64).numpy()
        nxt = self.predict_sequence_numpy(obs, act)
        return torch.as_tensor(nxt, dtype=observation.dtype).to(observation.device)

    def predict(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.predict_sequence(observation, action[:, None])[:, 0]

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None
