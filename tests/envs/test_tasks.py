"""Env strings: the four forms build flat float32 TorchRL envs, seeded and resumable, and bad names are named."""
from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import DMControlEnv, EnvBase, GymEnv, StepCounter
from torchrl.envs.utils import check_env_specs

import torchrl_mbrl.suite
from torchrl_mbrl.envs import (
    TASK_FORMS, ObservationNoise, action_bounds, clip_actions, env_state_dict, flat_float_env, get_task,
    load_env_state_dict, register_env, registered_envs, rescales_actions, task_problem, unregister_env,
    with_transforms,
)
from torchrl_mbrl.envs.tasks import InitialStateRNG, Task, _register_suite_tasks

ROOT = Path(__file__).resolve().parents[2]


class PointEnv(EnvBase):
    """A point on a plane, read back from the tensordict each step (its entries are its state): a float64
    ``"position"`` and a nested float64 ``("state", "velocity")``, a float64 action, and a torch RNG for its
    initial states."""

    def __init__(self):
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite(
            position=Unbounded((2,), dtype=torch.float64),
            state=Composite(velocity=Unbounded((2,), dtype=torch.float64)),
        )
        self.state_spec = self.observation_spec.clone()
        self.action_spec = Bounded(-1.0, 1.0, (2,), dtype=torch.float64)
        self.reward_spec = Unbounded((1,), dtype=torch.float32)
        self.rng = torch.Generator()

    def _reset(self, tensordict=None, **kwargs):
        position = torch.rand(2, generator=self.rng, dtype=torch.float64)
        return TensorDict(position=position, state=TensorDict(velocity=torch.zeros(2, dtype=torch.float64)))

    def _step(self, tensordict):
        velocity = tensordict["state", "velocity"] + 0.1 * tensordict["action"]
        position = tensordict["position"] + 0.1 * velocity
        false = torch.zeros(1, dtype=torch.bool)
        return TensorDict(position=position, state=TensorDict(velocity=velocity),
                          reward=-position.pow(2).sum(-1, keepdim=True).float(), done=false, terminated=false.clone())

    def _set_seed(self, seed):
        self.rng.manual_seed(seed)


class CameraEnv(PointEnv):
    """:class:`PointEnv` that also renders uint8 pixels."""

    def __init__(self):
        super().__init__()
        self.observation_spec["pixels"] = Unbounded((3, 4, 4), dtype=torch.uint8)

    def _reset(self, tensordict=None, **kwargs):
        return super()._reset().set("pixels", torch.zeros(3, 4, 4, dtype=torch.uint8))

    def _step(self, tensordict):
        return super()._step(tensordict).set("pixels", torch.zeros(3, 4, 4, dtype=torch.uint8))


def point_reward(observation, action, next_observation=None):
    return -observation[..., :2].pow(2).sum(-1, keepdim=True)


@pytest.fixture
def point_task():
    task = register_env("test-point", PointEnv, reward=point_reward, horizon=50, early_termination=False)
    yield task
    unregister_env("test-point")


FORMS = ["gym:Pendulum-v1", "gym:InvertedPendulum-v5", "dmc:cartpole-swingup", "test-point"]


@pytest.mark.parametrize("name", FORMS)
def test_each_form_builds_a_flat_float32_env_that_passes_the_spec_check(name, point_task):
    task = get_task(name)
    env = task.make(seed=0, obs_noise=0.01, action_noise=0.01)
    check_env_specs(env)
    observation, action = env.observation_spec["observation"], env.full_action_spec[env.action_key]
    assert observation.dtype == torch.float32 and action.dtype == torch.float32
    assert (task.observation_dim, task.action_dim) == (observation.shape[-1], action.shape[-1])
    assert task.action_low.shape == task.action_high.shape == (task.action_dim,)
    td = env.rollout(3)
    assert td["next", "observation"].dtype == td["next", "reward"].dtype == torch.float32


def test_gym_ids_take_their_horizon_from_gymnasium():
    pendulum, inverted, cheetah = (get_task(f"gym:{i}") for i in ("Pendulum-v1", "InvertedPendulum-v5", "HalfCheetah-v5"))
    assert (pendulum.horizon, inverted.horizon, cheetah.horizon) == (200, 1000, 1000)
    assert pendulum.kind == "gym" and pendulum.reward is None and not pendulum.simulator and pendulum.early_termination
    assert (cheetah.observation_dim, cheetah.action_dim) == (17, 6)
    assert torch.equal(pendulum.action_high, torch.tensor([2.0]))
    assert get_task("gym:Pendulum-v1") is pendulum  # one Task per id: its dims are read once


def test_float64_gym_observations_come_out_float32():
    raw = GymEnv("InvertedPendulum-v5")
    assert raw.observation_spec["observation"].dtype == torch.float64
    assert get_task("gym:InvertedPendulum-v5").make(seed=0).reset()["observation"].dtype == torch.float32


def test_dm_control_tasks_by_either_prefix():
    task = get_task("dmc/cartpole-swingup")
    assert task is get_task("dmc:cartpole-swingup")
    assert (task.name, task.kind, task.horizon, task.early_termination) == ("dmc:cartpole-swingup", "dmc", 1000, False)
    assert (task.episode_horizon(8), task.episode_horizon(3), task.episode_horizon()) == (125, 334, 1000)
    assert task.make(seed=0, action_repeat=8).base_env.frame_skip == 8


@pytest.mark.parametrize("name", FORMS)
def test_seeds_reproduce_the_initial_states(name, point_task):
    task = get_task(name)
    first, again, other = (task.make(seed=s).reset()["observation"] for s in (3, 3, 4))
    assert torch.equal(first, again) and not torch.equal(first, other)


def test_seeds_reproduce_the_noise(point_task):
    task = get_task("gym:Pendulum-v1")
    envs = [task.make(seed=2, obs_noise=0.1, action_noise=0.1) for _ in range(2)]
    assert any(isinstance(t, ObservationNoise) for t in envs[0].transform)
    first, second = (env.rollout(4, actions=torch.full((4, 1), 0.5)) for env in envs)
    assert torch.equal(first["next", "observation"], second["next", "observation"])
    assert not torch.equal(first["next", "observation"], task.make(seed=3, obs_noise=0.1).rollout(
        4, actions=torch.full((4, 1), 0.5))["next", "observation"])


@pytest.mark.parametrize("name", FORMS)
def test_a_restored_env_draws_the_same_initial_states(name, point_task):
    task = get_task(name)
    env = task.make(seed=0, obs_noise=0.01)
    env.rollout(3)
    expected = env.reset()["observation"]  # saved at an episode start: the episode about to begin
    state = env_state_dict(env)
    env.rollout(3)
    later = env.reset()["observation"]
    restored = task.make(seed=123, obs_noise=0.01)
    assert not load_env_state_dict(restored, state)
    assert torch.equal(restored.reset()["observation"], expected)
    assert not torch.equal(later, expected)
    env.rollout(3)  # saved mid-episode: the RNG as it is now, so the next reset matches
    state = env_state_dict(env)
    expected = env.reset()["observation"]
    load_env_state_dict(restored, state)
    assert torch.equal(restored.reset()["observation"], expected)


def test_registered_envs_carry_their_functions_and_flatten_dict_observations(point_task):
    assert point_task.name in registered_envs() and "Pendulum" not in registered_envs()
    task = get_task("test-point")
    assert task is point_task and task.kind == "registered" and task.reward is point_reward
    assert (task.horizon, task.early_termination, task.definition, task.simulator) == (50, False, None, False)
    env = task.make(seed=0)
    td = env.reset()
    # position then velocity (spec order, nested key included); the leaves the env reads back stay float64
    assert torch.equal(td["observation"], torch.cat([td["position"], td["state", "velocity"]]).float())
    assert td["position"].dtype == torch.float64
    assert any(isinstance(t, InitialStateRNG) for t in env.transform)


def test_a_registered_raw_dm_control_env_is_flattened_and_resumable():
    register_env("test-balance", lambda: DMControlEnv("cartpole", "balance"), horizon=1000)
    try:
        task = get_task("test-balance")
        env = task.make(seed=0)
        check_env_specs(env)
        assert env.observation_spec["observation"].shape == (5,) and task.observation_dim == 5
        expected = env.reset()["observation"]
        state = env_state_dict(env)
        restored = task.make(seed=1)
        load_env_state_dict(restored, state)
        assert torch.equal(restored.reset()["observation"], expected)
    finally:
        unregister_env("test-balance")


def test_tasks_pickle_for_process_collectors():
    for name in ("gym:Pendulum-v1", "dmc:cartpole-swingup"):
        task = pickle.loads(pickle.dumps(get_task(name)))
        assert task.name == name and task.make(seed=0).reset()["observation"].dtype == torch.float32


def test_flat_float_env_leaves_a_float32_observation_alone_and_picks_keys():
    env = GymEnv("Pendulum-v1")
    assert flat_float_env(env) is env
    picked = flat_float_env(PointEnv(), observation_keys=[("state", "velocity")])
    assert picked.observation_spec["observation"].shape == (2,)
    assert picked.observation_spec["observation"].dtype == torch.float32


def test_flat_float_env_refuses_pixels_discrete_actions_and_unknown_keys():
    with pytest.raises(ValueError, match=r"observation entries \['pixels'\] are not float vectors .*observation_keys="):
        flat_float_env(CameraEnv())
    assert flat_float_env(CameraEnv(), observation_keys=["position"]).observation_spec["observation"].shape == (2,)
    with pytest.raises(ValueError, match=r"observation_keys=\['speed'\]: not in the observation spec"):
        flat_float_env(PointEnv(), observation_keys=["speed"])
    discrete = PointEnv()
    discrete.action_spec = Categorical(3)
    with pytest.raises(ValueError, match="action 'action' is torch.int64 .*continuous, float action"):
        flat_float_env(discrete)


def test_bad_names_are_named_with_the_forms_and_close_matches():
    assert TASK_FORMS in task_problem("foo")
    assert "did you mean 'gym:Pendulum-v1'?" in task_problem("gym/Pendulum-v1")
    assert "did you mean 'gym:Pendulum-v1'?" in task_problem("Pendulum-v1")
    assert "did you mean 'dmc:cartpole-swingup'?" in task_problem("dm_control:cartpole-swingup")
    assert "did you mean 'HalfCheetah'?" in task_problem("HalfCheeta")
    problem = task_problem("gym:Pendulum-v9")
    assert problem.startswith("unknown Gymnasium id 'Pendulum-v9'") and "gym:Pendulum-v1" in problem and "\n" not in problem
    assert task_problem("dmc:cartpole-swingupp").startswith(
        "unknown dm_control task 'dmc:cartpole-swingupp' (did you mean dmc:cartpole-swingup")
    assert "non-empty string" in task_problem("") and "non-empty string" in task_problem(None)
    with pytest.raises(ValueError, match="unknown env 'foo'; expected a suite env"):
        get_task("foo")
    for valid in ("Hopper-ET", "gym:HalfCheetah-v5", "dmc/cartpole-swingup", "dmc:walker-walk"):
        assert task_problem(valid) is None


def test_task_problem_builds_nothing():
    calls = []
    register_env("test-counted", lambda: calls.append(1) or PointEnv())
    try:
        assert task_problem("test-counted") is None and get_task("test-counted") and not calls
        get_task("test-counted").make()
        assert calls == [1]
    finally:
        unregister_env("test-counted")


def test_registration_mistakes_are_refused(point_task):
    with pytest.raises(ValueError, match="'test-point' is already registered; pass overwrite=True"):
        register_env("test-point", PointEnv)
    assert register_env("test-point", PointEnv, overwrite=True).horizon is None
    with pytest.raises(ValueError, match="'HalfCheetah' is a suite env"):
        register_env("HalfCheetah", PointEnv)
    for bad in ("gym:Point", "my/point", "", " point"):
        with pytest.raises(ValueError, match="must be a non-empty string without ':' or '/'"):
            register_env(bad, PointEnv)
    with pytest.raises(ValueError, match="horizon must be a positive integer or None, got 0"):
        register_env("test-other", PointEnv, horizon=0)
    with pytest.raises(ValueError, match="factory must be callable"):
        register_env("test-other", PointEnv())
    with pytest.raises(ValueError, match="'test-other' is not registered"):
        unregister_env("test-other")
    suite_task = Task(name="test-point", kind="suite", builder=lambda **kwargs: PointEnv())
    with pytest.raises(ValueError, match="register_env\\('test-point'\\) clashes with the suite's test-point"):
        _register_suite_tasks([suite_task])  # a suite imported after a user took one of its names
    register_env("test-other", lambda: gymnasium.make("Pendulum-v1"))
    try:
        with pytest.raises(TypeError, match="returned a TimeLimit, not a TorchRL EnvBase; wrap a Gymnasium env with torchrl.envs.GymWrapper"):
            get_task("test-other").make()
    finally:
        unregister_env("test-other")


def test_options_and_action_repeat_only_where_they_apply(point_task):
    with pytest.raises(ValueError, match=r"gym:Pendulum-v1: unknown option\(s\) 'horizon'; only suite envs take options"):
        get_task("gym:Pendulum-v1").make(horizon=10)
    with pytest.raises(ValueError, match="test-point: action_repeat=2: only dmc: tasks repeat actions; use 1"):
        get_task("test-point").make(action_repeat=2)
    with pytest.raises(ValueError, match="HalfCheetah: action_repeat=2: the suite's envs keep MBBL's own frame skip"):
        get_task("HalfCheetah").make(action_repeat=2)
    with pytest.raises(ValueError, match="obs_noise must be a finite number >= 0, got -1"):
        get_task("gym:Pendulum-v1").make(obs_noise=-1)
    assert get_task("Hopper").make(seed=0, horizon=7).rollout(20, break_when_any_done=False)["next", "truncated"][6]


def test_suite_names_resolve_to_their_definitions():
    for name in torchrl_mbrl.suite.ENV_NAMES:
        task, definition = get_task(name), torchrl_mbrl.suite.env_spec(name)
        assert task.definition is definition and task.kind == "suite" and task.simulator
        assert (task.horizon, task.early_termination) == (definition.horizon, definition.early_termination)
        assert (task.observation_dim, task.action_dim) == (definition.observation_dim, definition.action_dim)
    task = get_task("Pendulum")
    obs = torch.randn(4, 3)
    assert torch.equal(task.reward(obs, torch.zeros(4, 1)), torchrl_mbrl.suite.reward_module("Pendulum")(
        TensorDict(observation=obs, action=torch.zeros(4, 1), batch_size=[4]))["reward"])
    actions = torch.full((3, 1), 0.5)
    assert torch.equal(task.make(seed=5, obs_noise=0.1).rollout(3, actions=actions)["next", "observation"],
                       torchrl_mbrl.suite.make_env("Pendulum", seed=5, obs_noise=0.1).rollout(3, actions=actions)[
                           "next", "observation"])


def _python(code: str, **env) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **env})


def test_modules_named_in_the_environment_register_before_a_name_is_unknown(tmp_path):
    (tmp_path / "my_envs.py").write_text(textwrap.dedent("""
        from torchrl.envs import GymEnv
        from torchrl_mbrl.envs import register_env
        register_env("my-pendulum", lambda: GymEnv("Pendulum-v1"), horizon=200)
    """))
    (tmp_path / "broken_envs.py").write_text("raise RuntimeError('no such robot')\n")
    code = ("from torchrl_mbrl.envs import get_task, task_problem; print(task_problem('my-pendulum')); "
            "print(task_problem('your-pendulum')); print(get_task('my-pendulum').make(seed=0).reset()['observation'].shape)")
    done = _python(code, TORCHRL_MBRL_ENVS=" my_envs ,broken_envs", PYTHONPATH=str(tmp_path))
    assert done.returncode == 0, done.stderr[-2000:]
    # found although a later module fails; the failing module named for a name that stays unknown
    assert done.stdout.strip().split("\n")[-3:] == [
        "None", "TORCHRL_MBRL_ENVS names 'broken_envs', which failed to import: RuntimeError: no such robot",
        "torch.Size([3])"]


def test_the_generic_module_needs_neither_the_suite_nor_dm_control():
    code = ("import sys; from torchrl_mbrl.envs import get_task, task_problem; "
            "assert 'torchrl_mbrl.suite' not in sys.modules and 'dm_control' not in sys.modules, 'imported'; "
            "assert get_task('gym:Pendulum-v1').horizon == 200; print(task_problem('Pendulum')); "
            "sys.modules['dm_control'] = None; print(task_problem('dmc:cartpole-swingup'))")  # as if not installed
    done = _python(code)
    assert done.returncode == 0, done.stderr[-2000:]
    suite_line, dmc_line = done.stdout.strip().split("\n")[-2:]
    assert "suite names need `import torchrl_mbrl.suite` first" in suite_line
    assert "needs the 'dmc' extra" in dmc_line and "pip install 'torchrl_mbrl[dmc]'" in dmc_line


class BoxEnv(EnvBase):
    """One step of a 2-d action into a counter, bounded [-1, 1] x [-2, 2] (or unbounded): the action it received is
    its observation, so a test sees what reached the env."""

    def __init__(self, bounded: bool = True):
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite(observation=Unbounded((2,)))
        self.action_spec = (Bounded(torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 2.0]), (2,)) if bounded
                            else Unbounded((2,)))
        self.reward_spec = Unbounded((1,))

    def _reset(self, tensordict=None):
        return TensorDict(observation=torch.zeros(2))

    def _step(self, tensordict):
        return TensorDict(observation=tensordict["action"].clone(), reward=torch.zeros(1),
                          done=torch.zeros(1, dtype=torch.bool), terminated=torch.zeros(1, dtype=torch.bool))

    def _set_seed(self, seed):
        pass


def test_actions_are_clipped_to_per_action_bounds_and_an_unbounded_spec_is_named():
    env = clip_actions(BoxEnv())
    reached = env.rollout(1, lambda td: td.set("action", torch.tensor([5.0, -5.0])))["next", "observation"]
    assert reached.flatten().tolist() == [1.0, -2.0]  # each action within its own bounds
    assert action_bounds(BoxEnv())[1].tolist() == [1.0, 2.0] and rescales_actions(BoxEnv())
    assert action_bounds(GymEnv("Pendulum-v1")) == (-2.0, 2.0)  # one bound for all: plain floats
    assert action_bounds(BoxEnv(bounded=False)) is None and not rescales_actions(BoxEnv(bounded=False))
    with pytest.raises(ValueError, match=r"^clip_actions=true: the env's action spec \(Unbounded\w*\) has no bounds"):
        clip_actions(BoxEnv(bounded=False))
    nested = with_transforms(clip_actions(GymEnv("Pendulum-v1")), StepCounter())
    assert type(nested.base_env).__name__ == "GymEnv"  # one TransformedEnv, not one inside another
