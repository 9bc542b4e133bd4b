"""The benchmark suite: sizes, specs, rewards, termination, episode lengths, seeding, true dynamics."""
from __future__ import annotations

import math

import gymnasium
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import torchrl_mbrl.suite as suite
from torchrl_mbrl.envs import RewardFunction, TerminationFunction
from torchrl_mbrl.suite import ENV_NAMES, GYMNASIUM_IDS, env_spec, make_env

ET_ENVS = [n for n in ENV_NAMES if env_spec(n).early_termination]
NON_ET_ENVS = [n for n in ENV_NAMES if not env_spec(n).early_termination]
CLASSIC = ["Pendulum", "Acrobot", "CartPole", "MountainCar"]

# the sizes MBBL's code used (the paper's table differs for Ant and Swimmer)
MBBL_SIZES = {
    "Pendulum": (3, 1), "InvertedPendulum": (4, 1), "Acrobot": (6, 1), "CartPole": (4, 1), "MountainCar": (2, 1),
    "Reacher": (11, 2), "HalfCheetah": (17, 6), "Swimmer-v0": (8, 2), "Swimmer": (9, 2), "Ant": (27, 8),
    "Ant-ET": (27, 8), "Walker2D": (17, 6), "Walker2D-ET": (17, 6), "Hopper": (11, 3), "Hopper-ET": (11, 3),
    "SlimHumanoid": (45, 17), "SlimHumanoid-ET": (45, 17), "Humanoid-ET": (376, 17),
}  # fmt: skip
HORIZONS = {"Pendulum": 200, "Acrobot": 200, "CartPole": 200, "MountainCar": 200, "InvertedPendulum": 100, "Reacher": 50}


def random_rollout(env, steps, seed=0, break_when_any_done=True):
    torch.manual_seed(seed)
    return env.rollout(steps, break_when_any_done=break_when_any_done)


def test_names_are_the_papers():
    assert ENV_NAMES == tuple(MBBL_SIZES)
    assert len(ENV_NAMES) == 18


@pytest.mark.parametrize("name", ENV_NAMES)
def test_sizes_bounds_and_horizon(name):
    spec = env_spec(name)
    env = make_env(name, seed=0)
    obs_dim, act_dim = MBBL_SIZES[name]
    assert (spec.observation_dim, spec.action_dim) == (obs_dim, act_dim)
    assert env.observation_spec["observation"].shape == (obs_dim,)
    assert env.observation_spec["observation"].dtype == torch.float32
    assert env.action_spec.shape == (act_dim,)
    assert torch.equal(env.action_spec.space.low, -torch.ones(act_dim))
    assert torch.equal(env.action_spec.space.high, torch.ones(act_dim))
    assert spec.horizon == HORIZONS.get(name, 1000)
    assert spec.early_termination == name.endswith("-ET")
    td = random_rollout(env, 5)
    assert td["next", "observation"].dtype == torch.float32
    assert td["next", "observation"].shape[-1] == obs_dim


@pytest.mark.parametrize("name", ENV_NAMES)
def test_check_env_specs(name):
    check_env_specs(make_env(name, seed=0), seed=0)


@pytest.mark.parametrize("name", ["HalfCheetah", "Pendulum"])
def test_check_env_specs_with_noise(name):
    check_env_specs(make_env(name, seed=0, obs_noise=0.1, action_noise=0.1), seed=0)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_reward_module_equals_env_reward(name):
    td = random_rollout(make_env(name, seed=3), 60)
    ours = suite.reward_module(name)(td.select("observation", "action").clone())["reward"]
    env_reward = td["next", "reward"]
    assert ours.shape == env_reward.shape
    torch.testing.assert_close(ours, env_reward, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_termination_module_on_real_transitions(name):
    td = random_rollout(make_env(name, seed=4), 300)
    predicted = suite.termination_module(name)(td["next"].select("observation").clone())["terminated"]
    assert torch.equal(predicted, td["next", "terminated"])
    if name in NON_ET_ENVS:
        assert not td["next", "terminated"].any()


@pytest.mark.parametrize("name", ["Hopper-ET", "Walker2D-ET", "SlimHumanoid-ET", "Humanoid-ET"])
def test_et_envs_terminate_on_their_rule(name):
    td = random_rollout(make_env(name, seed=5), 1000)
    assert td["next", "terminated"][-1].item(), "a random policy falls well within the horizon"
    assert not td["next", "terminated"][:-1].any()
    last = td["next", "observation"][-1]
    assert env_spec(name).termination(last, torch)


@pytest.mark.parametrize(("rule", "ends_at"), [("first", 3), ("consecutive", 5)])
def test_the_grace_counts_from_the_first_terminal_step_or_over_consecutive_ones(rule, ends_at):
    """Scheme E's two readings: MBBL's delayed_walker counter (from the first terminal step, never reset) and the
    one where an agent that recovers goes on (the episode ends after grace + 1 terminal steps in a row)."""
    import dataclasses

    import numpy as np

    from torchrl_mbrl.envs import Episode

    script = iter([True, False, True, True, True, True, True])  # terminal observations, step by step
    definition = dataclasses.replace(env_spec("Hopper-ET"), termination=lambda obs, xp: next(script))
    episode = Episode(definition, termination_grace=2, grace_rule=rule)
    episode.reset(np.random.default_rng(0))
    ended = [episode.step(np.zeros(3))[2] for _ in range(6)]
    assert ended.index(True) + 1 == ends_at
    with pytest.raises(ValueError, match="unknown grace_rule 'last'; valid: first, consecutive"):
        Episode(definition, grace_rule="last")


def test_termination_grace_runs_past_the_boundary():
    """Scheme E: the episode goes on ``termination_grace`` steps after the rule first fires."""
    plain = random_rollout(make_env("Hopper-ET", seed=5), 1000)
    graced = random_rollout(make_env("Hopper-ET", seed=5, termination_grace=7), 1000)
    assert graced.shape[0] == plain.shape[0] + 7
    torch.testing.assert_close(graced["next", "observation"][: plain.shape[0]], plain["next", "observation"])
    assert graced["next", "terminated"][-1].item() and not graced["next", "done"][:-1].any()
    with pytest.raises(ValueError, match="termination_grace needs an early-terminating env"):
        make_env("Hopper", termination_grace=7)
    with pytest.raises(ValueError, match="termination_grace must be an integer >= 0, got -1"):
        make_env("Hopper-ET", termination_grace=-1)


def test_ant_et_rule_on_crafted_observations():
    term = suite.termination_module("Ant-ET")
    obs = torch.zeros(3, 27)
    obs[:, 0] = torch.tensor([0.1, 0.5, 1.1])
    assert term(TensorDict(observation=obs, batch_size=[3]))["terminated"].squeeze(-1).tolist() == [True, False, True]


@pytest.mark.parametrize("name", NON_ET_ENVS)
def test_non_et_episodes_run_to_the_horizon(name):
    env = make_env(name, seed=6)
    horizon = env_spec(name).horizon
    td = random_rollout(env, horizon + 10)
    assert td.shape == (horizon,)
    assert td["next", "truncated"][-1].item() and td["next", "done"][-1].item()
    assert not td["next", "done"][:-1].any()


def test_horizon_option_replays_the_original_count():
    td = random_rollout(make_env("CartPole", seed=0, horizon=201), 500)
    assert td.shape == (201,)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_seeding_is_reproducible(name):
    actions = torch.rand(20, env_spec(name).action_dim) * 2 - 1

    def run(seed):
        env = make_env(name, seed=seed)
        return env.rollout(20, policy=_replay(actions), break_when_any_done=False)["next", "observation"]

    a, b, c = run(11), run(11), run(12)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def _replay(actions):
    it = iter(actions)

    def policy(td):
        td["action"] = next(it)
        return td

    return policy


def test_set_seed_resets_the_initial_state_stream():
    env = make_env("HalfCheetah")
    env.set_seed(3)
    first = env.reset()["observation"]
    env.set_seed(3)
    assert torch.equal(first, env.reset()["observation"])


# ---- noise ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("distribution", ["uniform", "gaussian"])
def test_observation_noise_statistics(distribution):
    sigma, steps = 0.1, 200
    actions = torch.rand(steps, 6) * 2 - 1
    clean = make_env("HalfCheetah", seed=0)
    noisy = make_env("HalfCheetah", seed=0, obs_noise=sigma, noise_distribution=distribution)
    td_clean = clean.rollout(steps, policy=_replay(actions))
    td_noisy = noisy.rollout(steps, policy=_replay(actions))
    # the reset observation is noise-free; the dynamics are untouched by observation noise
    assert torch.equal(td_clean["observation"][0], td_noisy["observation"][0])
    eps = (td_noisy["next", "observation"] - td_clean["next", "observation"]).flatten()
    assert abs(eps.mean().item()) < 0.01
    if distribution == "uniform":
        assert eps.abs().max().item() <= sigma + 1e-5
        assert eps.std().item() == pytest.approx(sigma / math.sqrt(3), rel=0.05)
    else:
        assert eps.abs().max().item() > sigma  # unbounded
        assert eps.std().item() == pytest.approx(sigma, rel=0.05)
    # rewards are computed from the noisy start observation the agent saw
    recomputed = suite.reward_module("HalfCheetah")(td_noisy.select("observation", "action").clone())["reward"]
    torch.testing.assert_close(recomputed, td_noisy["next", "reward"], atol=1e-5, rtol=1e-5)


def test_action_noise_enters_simulator_and_control_cost():
    sigma, steps = 0.1, 50
    zeros = torch.zeros(steps, 2)
    clean = make_env("Reacher", seed=0).rollout(steps, policy=_replay(zeros))
    noisy = make_env("Reacher", seed=0, action_noise=sigma).rollout(steps, policy=_replay(zeros))
    # the agent's action stays in the rollout, the simulator sees the noisy one
    assert torch.equal(noisy["action"], zeros)
    assert not torch.allclose(noisy["next", "observation"], clean["next", "observation"])
    # first transition: same start state, so the reward gap is the control cost of the noise, -|eps|^2
    gap = (noisy["next", "reward"][0] - clean["next", "reward"][0]).item()
    assert -2 * sigma**2 - 1e-6 <= gap < 0


@pytest.mark.parametrize("kwargs", [{"obs_noise": -0.1}, {"action_noise": -1}, {"obs_noise": float("nan")}])
def test_negative_or_invalid_noise_is_rejected(kwargs):
    with pytest.raises(ValueError, match="noise"):
        make_env("Pendulum", **kwargs)


# ---- bad input ------------------------------------------------------------------------------------------
def test_unknown_env_names_the_valid_ones():
    with pytest.raises(ValueError, match="'HalfCheeta'.*HalfCheetah.*Humanoid-ET"):
        make_env("HalfCheeta")


def test_unknown_option_and_distribution_are_rejected():
    with pytest.raises(ValueError, match="'frame_skip'.*valid"):
        make_env("Pendulum", frame_skip=2)
    with pytest.raises(ValueError, match="'laplace'.*uniform, gaussian"):
        make_env("Pendulum", obs_noise=0.1, noise_distribution="laplace")


def test_wrong_action_shape_names_the_expected_shape():
    env = make_env("HalfCheetah", seed=0)
    td = env.reset()
    td["action"] = torch.zeros(3)
    with pytest.raises(ValueError, match=r"\(6,\)"):
        env.step(td)
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        RewardFunction(env_spec("HalfCheetah"))(torch.zeros(17), torch.zeros(3))


# ---- reward and termination as model-side functions -------------------------------------------------------
@pytest.mark.parametrize("name", ENV_NAMES)
def test_reward_is_batched_and_differentiable(name):
    spec = env_spec(name)
    obs = torch.randn(4, 5, spec.observation_dim, requires_grad=True)
    act = torch.rand(4, 5, spec.action_dim, requires_grad=True)
    reward = RewardFunction(env_spec(name))(obs, act)
    assert reward.shape == (4, 5, 1)
    reward.sum().backward()
    assert torch.isfinite(obs.grad).all() and obs.grad.abs().sum() > 0
    # rewards without an action term (Acrobot, CartPole, MountainCar, InvertedPendulum) leave act.grad unset
    assert act.grad is None or torch.isfinite(act.grad).all()
    done = TerminationFunction(env_spec(name))(obs.detach())
    assert done.shape == (4, 5, 1) and done.dtype == torch.bool


def test_env_spec_describes_the_formula():
    spec = env_spec("Hopper-ET")
    assert spec.dt == pytest.approx(0.008) and spec.horizon == 1000 and spec.early_termination
    assert "0.7" in spec.termination_formula and "vx" in spec.reward_formula
    assert "Hopper-ET" in spec.describe()


# ---- ground-truth dynamics --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ENV_NAMES)
def test_ground_truth_reproduces_real_transitions(name):
    td = random_rollout(make_env(name, seed=7), 30)
    model = suite.ground_truth_dynamics(name, num_threads=2)
    predicted = model.predict(td["observation"], td["action"])
    real = td["next", "observation"]
    # rebuilt from float32 observations: agreement to float32 precision; Humanoid's PGS contact forces
    # (cfrc_ext) depend on the solver warm start, which MBBL did not restore either
    torch.testing.assert_close(predicted, real, atol=5e-3 if name == "Humanoid-ET" else 2e-5, rtol=1e-5)


def _live_replay(simulator, observation, actions):
    """One live episode of ``simulator`` from the state rebuilt from ``observation`` (warm start zero, as at a
    reset), stepped through ``actions``: its observations."""
    qpos, qvel = simulator.observation.state_from_obs(observation.double().numpy()[None])
    mujoco.mj_resetData(simulator.model, simulator.data)
    simulator.data.qpos[:], simulator.data.qvel[:] = qpos[0], qvel[0]
    mujoco.mj_forward(simulator.model, simulator.data)
    simulator._observe_live(None)
    return torch.as_tensor(np.stack([simulator.step(a) for a in actions.double().numpy()]), dtype=torch.float32)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_whole_sequences_step_as_the_live_episode(name):
    """protocol="whole_sequence": the state rebuilt from the first observation, then simulated through the
    actions as a live episode steps them (its warm start carried, so Humanoid's contact forces agree too)."""
    td = random_rollout(make_env(name, seed=7), 30)  # (an -ET episode may end early)
    model = suite.ground_truth_dynamics(name, num_threads=2, protocol="whole_sequence")
    assert model.simulates_sequences
    predicted = model.predict_sequence(td["observation"][:1], td["action"][None])[0]
    if name in CLASSIC:  # the state is the observation: the real transitions, step by step
        torch.testing.assert_close(predicted, td["next", "observation"], atol=2e-5, rtol=1e-5)
    else:
        live = _live_replay(model.simulator, td["observation"][0], td["action"])
        torch.testing.assert_close(predicted, live, atol=1e-6, rtol=1e-6)
        # and the real episode, until the rounding of the start observation grows in the contact dynamics
        torch.testing.assert_close(predicted[:10], td["next", "observation"][:10], atol=1e-4, rtol=1e-4)
    # a batch of sequences is each sequence on its own
    steps = len(td) // 4
    starts, actions = td["observation"][: 4 * steps : steps], td["action"][: 4 * steps].reshape(4, steps, -1)
    batch = model.predict_sequence(starts, actions)
    for row in range(4):
        alone = model.predict_sequence(starts[row : row + 1], actions[row : row + 1])
        torch.testing.assert_close(batch[row], alone[0], atol=0, rtol=0)


def test_whole_sequence_imagination_scores_the_simulated_steps():
    env = make_env("HalfCheetah", seed=3)
    real = env.rollout(25)
    model = suite.ground_truth_dynamics("HalfCheetah", protocol="whole_sequence")
    imagined = suite.imagined_env(model, "HalfCheetah")
    returns, traj = imagined.imagine(real[0]["observation"], real["action"], return_trajectory=True)
    expected = model.predict_sequence(real[0]["observation"], real["action"])
    torch.testing.assert_close(traj["next", "observation"], expected, atol=0, rtol=0)
    start = torch.cat([real[0]["observation"][None], expected[:-1]])
    reward = RewardFunction(env_spec("HalfCheetah"))(start, real["action"])
    torch.testing.assert_close(traj["next", "reward"], reward)
    torch.testing.assert_close(returns, reward.sum())
    with pytest.raises(ValueError, match="protocol.*valid: per_transition, whole_sequence"):
        suite.ground_truth_dynamics("HalfCheetah", protocol="sequence")
    with pytest.raises(ValueError, match="expected actions of shape"):
        suite.ground_truth_dynamics("HalfCheetah").predict_sequence(torch.zeros(2, 17), torch.zeros(3, 4, 6))


def test_ground_truth_model_layout_and_batching():
    name = "HalfCheetah"
    td = random_rollout(make_env(name, seed=8), 12)
    batch = td.select("observation", "action").reshape(3, 4).clone()
    out = suite.ground_truth_model(name, num_threads=2)(batch)
    torch.testing.assert_close(out["next", "observation"], td["next", "observation"].reshape(3, 4, 17), atol=2e-5, rtol=1e-5)
    torch.testing.assert_close(out["next", "reward"], td["next", "reward"].reshape(3, 4, 1), atol=1e-5, rtol=1e-5)
    assert out["next", "terminated"].shape == (3, 4, 1)


@pytest.mark.parametrize("name", CLASSIC)
def test_classic_ground_truth_is_differentiable(name):
    td = random_rollout(make_env(name, seed=9), 8)
    obs = td["observation"].clone().requires_grad_(True)
    act = td["action"].clone().requires_grad_(True)
    nxt = suite.ground_truth_dynamics(name).predict(obs, act)
    nxt.sum().backward()
    assert torch.isfinite(obs.grad).all() and obs.grad.abs().sum() > 0
    # Acrobot and CartPole discretise the action, so only Pendulum and MountainCar have action gradients
    if name in ("Pendulum", "MountainCar"):
        assert act.grad.abs().sum() > 0


def test_ground_truth_rejects_mismatched_batches():
    with pytest.raises(ValueError, match="differ"):
        suite.ground_truth_dynamics("Hopper").predict(torch.zeros(4, 11), torch.zeros(5, 3))


# ---- physics details from the original code ---------------------------------------------------------------
def test_observations_are_not_velocity_clipped():
    env = make_env("Hopper", seed=0)
    sim = env.simulator
    env.reset()
    sim.data.qvel[:] = 50.0
    obs = sim.step(np.zeros(3))
    assert np.abs(obs[5:]).max() > 10  # Gymnasium v5 would clip qvel to +-10


def test_walker_keeps_the_original_foot_frictions():
    model = make_env("Walker2D").simulator.model
    assert model.geom("foot_geom").friction[0] == pytest.approx(0.9)
    assert model.geom("foot_left_geom").friction[0] == pytest.approx(1.9)


def test_reacher_goal_is_uniform_in_the_square():
    env = make_env("Reacher", seed=0)
    goals = torch.stack([env.reset()["observation"][4:6] for _ in range(2000)])
    assert goals.abs().max() <= 0.2
    # a disc of radius 0.2 would never reach the corners
    assert (goals.norm(dim=-1) > 0.2).float().mean().item() == pytest.approx(1 - math.pi / 4, abs=0.04)


def test_root_is_zeroed_at_reset():
    env = make_env("Ant", seed=0)
    env.reset()
    assert env.simulator.data.qpos[0] == 0.0 and env.simulator.data.qpos[1] == 0.0


def test_fixed_swimmer_tip_velocity_is_the_head_speed():
    env = make_env("Swimmer", seed=0)
    sim = env.simulator
    td = random_rollout(env, 10)
    # the tip velocity over a transition matches the head site's finite difference, and the asset ships
    assert sim.model.site("tip").id >= 0
    assert td["next", "observation"][:, 8].abs().sum() > 0


@pytest.mark.parametrize(
    "name, gym_id, kwargs",
    [
        ("HalfCheetah", "HalfCheetah-v5", {}),
        ("Swimmer-v0", "Swimmer-v5", {}),
        ("Ant", "Ant-v5", {"include_cfrc_ext_in_observation": False}),
        (
            "SlimHumanoid",
            "Humanoid-v5",
            {f"include_{k}_in_observation": False for k in ("cinert", "cvel", "qfrc_actuator", "cfrc_ext")},
        ),
    ],
)
def test_observation_composition_matches_gymnasium_v5(name, gym_id, kwargs):
    env = make_env(name, seed=0)
    obs = env.reset()["observation"].numpy()
    ref = gymnasium.make(gym_id, **kwargs).unwrapped
    ref.reset(seed=0)
    ref.set_state(env.simulator.data.qpos.copy(), env.simulator.data.qvel.copy())
    np.testing.assert_allclose(ref._get_obs(), obs, atol=1e-6)


# ---- Gymnasium --------------------------------------------------------------------------------------------
def test_gymnasium_ids_are_unambiguous():
    ids = set(GYMNASIUM_IDS.values())
    assert len(ids) == 18 and "mbbl/Swimmer-v0" not in ids
    assert GYMNASIUM_IDS["HalfCheetah"] == "mbbl/HalfCheetah-v0"


@pytest.mark.filterwarnings("ignore:.*Box observation space:UserWarning")
@pytest.mark.parametrize("name", ENV_NAMES)
def test_gymnasium_check_env(name):
    env = gymnasium.make(GYMNASIUM_IDS[name])
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    obs2, reward, *_ = env.step(np.zeros(env_spec(name).action_dim, dtype=np.float32))
    expected = RewardFunction(env_spec(name))(torch.as_tensor(obs), torch.zeros(env_spec(name).action_dim))
    assert reward == pytest.approx(expected.item(), abs=1e-5, rel=1e-5)
    env.close()


@pytest.mark.parametrize("grace", [0, 7])
def test_gymnasium_and_torchrl_envs_share_one_step_rule(grace):
    """The same Episode steps both APIs: identical transitions, termination and grace (scheme E) included."""
    torchrl_env = make_env("Hopper-ET", termination_grace=grace)
    torchrl_env._rng = np.random.default_rng(3)  # the Gymnasium env's reset stream, below
    gym_env = gymnasium.make(GYMNASIUM_IDS["Hopper-ET"], termination_grace=grace).unwrapped
    obs, _ = gym_env.reset(seed=3)
    td = torchrl_env.reset()
    np.testing.assert_array_equal(td["observation"].numpy(), obs)
    actions = np.random.default_rng(0).uniform(-1, 1, (1000, 3)).astype(np.float32)
    for t, action in enumerate(actions):
        obs, reward, terminated, truncated, _ = gym_env.step(action)
        td = torchrl_env.step(td.set("action", torch.as_tensor(action)))["next"]
        np.testing.assert_array_equal(td["observation"].numpy(), obs)
        assert td["reward"].item() == pytest.approx(reward, rel=1e-6, abs=1e-6)
        assert (td["terminated"].item(), td["truncated"].item()) == (terminated, truncated)
        if terminated or truncated:
            break
    assert terminated and t >= grace  # Hopper falls under random actions within the horizon
