"""The live episode travels with the env state: a checkpoint taken mid-episode resumes that episode bit for bit."""
from __future__ import annotations

import dataclasses
import io

import pytest
import torch
from torchrl.envs import GymEnv
from torchrl.envs.utils import step_mdp

from torchrl_mbrl.envs import DefinitionEnv
from torchrl_mbrl.envs.transforms import env_state_dict, episode_tensordict, load_env_state_dict
from torchrl_mbrl.suite import ENV_NAMES, GYMNASIUM_IDS, env_spec, make_env

STEPS_BEFORE, STEPS_AFTER = 12, 18
NOISE = {"obs_noise": 0.1, "action_noise": 0.1}
ENTRIES = ("observation", "reward", "done", "terminated", "truncated")


def _actions(name: str, steps: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(steps, env_spec(name).action_dim, generator=torch.Generator().manual_seed(seed)) * 2 - 1


def _step(env, td, action):
    """One step from ``td`` with ``action``; ``(the step's output, the tensordict the next step starts from)``."""
    td = td.clone()
    td["action"] = action
    out = env.step(td)
    return out, step_mdp(out)


def _through_checkpoint(state: dict) -> dict:
    """``state`` written and read back as a checkpoint would be, with the strict loader."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


def _assert_same_steps(original, restored, td, td_restored, actions) -> int:
    """Step both envs with ``actions`` until the original's episode ends; the steps taken."""
    for t, action in enumerate(actions):
        out, td = _step(original, td, action)
        out_restored, td_restored = _step(restored, td_restored, action)
        for key in ENTRIES:
            assert torch.equal(out["next", key], out_restored["next", key]), f"step {t}: ('next', {key!r}) differs"
        if out["next", "done"].item():
            return t + 1
    return len(actions)


@pytest.mark.parametrize("noise", [False, True], ids=["clean", "noisy"])
@pytest.mark.parametrize("name", ENV_NAMES)
def test_a_mid_episode_state_continues_the_episode(name, noise):
    options = NOISE if noise else {}
    actions = _actions(name, STEPS_BEFORE + STEPS_AFTER)
    env = make_env(name, seed=3, num_threads=1, **options)
    td = env.reset()
    for action in actions[:STEPS_BEFORE]:
        out, td = _step(env, td, action)
        assert not out["next", "done"].item()  # the checkpoint falls inside the episode
    state = _through_checkpoint(env_state_dict(env))
    assert state["episode"]["t"] == STEPS_BEFORE

    restored = make_env(name, seed=99, num_threads=1, **options)  # other initial states and noise
    if noise:
        restored.reset()  # a collector resets its env when built; the load must override that episode
    assert load_env_state_dict(restored, state)
    td_restored = episode_tensordict(restored)
    assert torch.equal(td_restored["observation"], td["observation"])  # what the agent saw, noise included
    _assert_same_steps(env, restored, td, td_restored, actions[STEPS_BEFORE:])
    # the next episode starts from the same state too: the reset RNG came along
    assert torch.equal(env.reset()["observation"], restored.reset()["observation"])


@pytest.mark.parametrize("grace_rule", ["first", "consecutive"])
def test_an_episode_inside_its_termination_grace_continues(grace_rule):
    name, grace = "Hopper-ET", 6
    actions = _actions(name, 60)
    env = make_env(name, seed=0, num_threads=1, termination_grace=grace, grace_rule=grace_rule)
    td = env.reset()
    for t, action in enumerate(actions):
        out, td = _step(env, td, action)
        if env.episode._terminated_at is not None and env.episode.t - env.episode._terminated_at == 2:
            break
    assert env.episode._terminated_at is not None and env.episode.in_progress, "no grace period reached"
    state = _through_checkpoint(env_state_dict(env))
    assert state["episode"]["terminated_at"] == env.episode._terminated_at

    restored = make_env(name, seed=5, num_threads=1, termination_grace=grace, grace_rule=grace_rule)
    assert load_env_state_dict(restored, state)
    steps = _assert_same_steps(env, restored, td, episode_tensordict(restored), actions[t + 1 :])
    assert env.episode.done and steps < len(actions) - t - 1  # the grace ran out in both, at the same step


@pytest.mark.parametrize("when", ["before_reset", "after_reset", "after_done"])
def test_a_state_outside_an_episode_starts_a_new_one_as_before(when):
    """At an episode start or end the state holds no episode, and a restored env resets to the episode
    the original was about to start (the reset RNG rule)."""
    env = make_env("Pendulum", seed=4, horizon=5, obs_noise=0.1)
    if when != "before_reset":
        env.rollout(5 if when == "after_done" else 3)
    started = env.reset()["observation"] if when == "after_reset" else None  # a collector resets at an episode end
    state = env_state_dict(env)
    assert "episode" not in state
    following = env.reset()["observation"]
    expected = following if started is None else started  # the episode about to start when saved
    restored = make_env("Pendulum", seed=8, horizon=5, obs_noise=0.1)
    assert not load_env_state_dict(restored, _through_checkpoint(state))
    assert episode_tensordict(restored) is None
    assert torch.equal(restored.reset()["observation"], expected)


def test_a_state_written_before_episodes_were_saved_still_loads():
    env = make_env("HalfCheetah", seed=1, num_threads=1, obs_noise=0.1)
    env.rollout(4)
    state = env_state_dict(env)
    del state["episode"]  # the layout of older checkpoints: RNG streams only
    for key in list(state["transform"]):
        if key.endswith("_extra_state"):
            state["transform"][key].pop("last_observation", None)
    restored = make_env("HalfCheetah", seed=2, num_threads=1, obs_noise=0.1)
    assert not load_env_state_dict(restored, state)
    assert torch.equal(restored.reset()["observation"], env.reset()["observation"])


def test_envs_without_an_episode_state_say_so():
    env = GymEnv(GYMNASIUM_IDS["Pendulum"])  # the suite through Gymnasium: TorchRL's wrapper saves no episode
    env.set_seed(0)
    env.rollout(3)
    assert "episode" not in env_state_dict(env) and episode_tensordict(env) is None
    state = env_state_dict(_stepped("Pendulum"))
    with pytest.raises(ValueError, match="cannot continue one"):
        load_env_state_dict(env, state)


def test_an_episode_of_another_env_is_refused():
    state = env_state_dict(_stepped("Hopper"))
    with pytest.raises(ValueError, match="the saved episode is of Hopper, this env is Walker2D"):
        load_env_state_dict(make_env("Walker2D", seed=0, num_threads=1), state)


def _stepped(name: str):
    env = make_env(name, seed=0, num_threads=1)
    env.rollout(3)
    return env


def test_a_simulator_that_cannot_save_its_state_falls_back_to_a_new_episode():
    class StatelessSimulator:  # a user's simulator with only the Simulator protocol's methods
        def __init__(self):
            self._inner = env_spec("Pendulum").make_simulator()

        def reset(self, rng):
            return self._inner.reset(rng)

        def step(self, action):
            return self._inner.step(action)

    definition = dataclasses.replace(env_spec("Pendulum"), make_simulator=lambda **_: StatelessSimulator())
    env = DefinitionEnv(definition, seed=0)
    env.rollout(3)
    assert not env.episode_in_progress and "episode" not in env_state_dict(env)
    assert episode_tensordict(env) is None
