"""ModelEnv: specs, rollouts on learned and true dynamics, termination schemes, the fast path, gradients."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import check_env_specs

from torchrl_mbrl.suite import ENV_NAMES, env_spec, ground_truth_dynamics, imagined_env, make_env
from torchrl_mbrl.modules import EnsembleWorldModel


def _model(name: str, **kw) -> EnsembleWorldModel:
    d = env_spec(name)
    torch.manual_seed(0)
    return EnsembleWorldModel(d.observation_dim, d.action_dim, num_members=kw.pop("num_members", 4), hidden_sizes=(32, 32), **kw)


def _start(obs: torch.Tensor) -> TensorDict:
    return TensorDict(observation=obs, batch_size=obs.shape[:-1])


@pytest.mark.parametrize("name", ENV_NAMES)
def test_check_env_specs_learned(name):
    starts = torch.randn(8, env_spec(name).observation_dim)
    check_env_specs(imagined_env(_model(name, propagation="fixed_model"), name, termination_handling="mask",
                                 start_observations=starts))


@pytest.mark.parametrize("name", ["Pendulum", "HalfCheetah", "Hopper-ET"])
def test_check_env_specs_ground_truth(name):
    check_env_specs(imagined_env(ground_truth_dynamics(name), name, start_observations=make_env(name, seed=0).reset()["observation"]))


@pytest.mark.parametrize("propagation", ["expectation", "fixed_model", "random_model", "distribution"])
@pytest.mark.parametrize("batch", [(6,), (3, 4)])
def test_rollout_shapes_for_any_batch(propagation, batch):
    env = imagined_env(_model("HalfCheetah", propagation=propagation, probabilistic=True), "HalfCheetah")
    td = env.rollout(7, auto_reset=False, tensordict=env.reset(_start(torch.randn(*batch, 17))))
    assert td.batch_size == (*batch, 7)
    assert td["next", "observation"].shape == (*batch, 7, 17)
    assert td["next", "reward"].shape == (*batch, 7, 1)


def test_fixed_model_members_are_kept_for_the_rollout():
    env = imagined_env(_model("HalfCheetah", propagation="fixed_model"), "HalfCheetah")
    td = env.rollout(5, auto_reset=False, tensordict=env.reset(_start(torch.randn(2, 8, 17))))
    members = td["member_index"]
    assert (members == members[..., :1]).all()
    assert sorted(members[0, :, 0].tolist()) == [0, 0, 1, 1, 2, 2, 3, 3]  # particles spread over members


def test_fast_path_equals_the_env_rollout():
    for propagation in ("expectation", "fixed_model"):
        env = imagined_env(_model("Hopper-ET", propagation=propagation), "Hopper-ET", termination_handling="mask")
        obs = torch.randn(4, 6, 11)
        actions = torch.rand(4, 6, 9, 3) * 2 - 1
        returns, traj = env.imagine(obs, actions, return_trajectory=True)
        td = env.rollout(9, actions=[actions[..., t, :] for t in range(9)], auto_reset=False, tensordict=env.reset(_start(obs)))
        torch.testing.assert_close(returns, td["next", "reward"].sum((-2, -1)))
        torch.testing.assert_close(traj["next", "observation"], td["next", "observation"])
        torch.testing.assert_close(traj["next", "terminated"], td["next", "terminated"])


def test_discounted_returns():
    env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
    obs, actions = torch.randn(3, 3), torch.rand(3, 5, 1)
    returns, traj = env.imagine(obs, actions, gamma=0.9, return_trajectory=True)
    weights = 0.9 ** torch.arange(5.0)
    torch.testing.assert_close(returns, (traj["next", "reward"].squeeze(-1) * weights).sum(-1))


def test_ground_truth_imagination_reproduces_the_real_env():
    env = make_env("Hopper", seed=0)
    real = env.rollout(20)
    imagined = imagined_env(ground_truth_dynamics("Hopper"), "Hopper")
    returns, traj = imagined.imagine(real[0]["observation"], real["action"], return_trajectory=True)
    torch.testing.assert_close(traj["next", "observation"], real["next", "observation"], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(returns, real["next", "reward"].sum(), atol=1e-3, rtol=1e-4)


def _falling_hopper():
    """Hopper-ET observations whose height drops 0.1 per step from 1.0: terminal from step 3 (z <= 0.7)."""

    class Falling(torch.nn.Module):
        def predict(self, observation, action):
            return observation - torch.nn.functional.one_hot(torch.tensor(0), 11).to(observation) * 0.1

    obs = torch.zeros(2, 11)
    obs[:, 0] = 1.0
    return Falling(), obs


@pytest.mark.parametrize("termination", ["ignore", "mask", "penalty"])
def test_termination_schemes(termination):
    model, obs = _falling_hopper()
    env = imagined_env(model, "Hopper-ET", termination_handling=termination, termination_penalty=10.0)
    actions = torch.zeros(2, 6, 3)
    _, traj = env.imagine(obs, actions, return_trajectory=True)
    free = imagined_env(model, "Hopper-ET")  # "ignore": the plain suite reward at every step
    _, ref = free.imagine(obs, actions, return_trajectory=True)
    reward, ref_reward = traj["next", "reward"][0, :, 0], ref["next", "reward"][0, :, 0]
    terminated = traj["next", "terminated"][0, :, 0]
    # heights after each step: 0.9 0.8 0.7 0.6 0.5 0.4 -> the step into z = 0.7 (index 2) is the first terminal one
    if termination == "ignore":
        assert not terminated.any()
        torch.testing.assert_close(reward, ref_reward)
    elif termination == "mask":
        assert terminated.tolist() == [False, False, True, True, True, True]
        torch.testing.assert_close(reward[:3], ref_reward[:3])  # the step into the terminal state counts
        assert (reward[3:] == 0).all()
    else:
        assert not terminated.any()
        torch.testing.assert_close(reward, ref_reward - 10.0 * torch.tensor([0, 0, 1, 1, 1, 1.0]))
    td = env.rollout(6, actions=[actions[:, t] for t in range(6)], auto_reset=False, tensordict=env.reset(_start(obs)))
    torch.testing.assert_close(td["next", "reward"], traj["next", "reward"])  # all rows ran the 6 steps


def test_gradients_flow_to_model_and_policy():
    model = _model("HalfCheetah", probabilistic=True, propagation="fixed_model")
    env = imagined_env(model, "HalfCheetah", differentiable=True)
    policy_net = torch.nn.Sequential(torch.nn.Linear(17, 6), torch.nn.Tanh())
    policy = TensorDictModule(policy_net, in_keys=["observation"], out_keys=["action"])
    td = env.rollout(5, policy, auto_reset=False, tensordict=env.reset(_start(torch.randn(8, 17))))
    td["next", "reward"].sum().backward()
    assert policy_net[0].weight.grad is not None and policy_net[0].weight.grad.abs().sum() > 0
    assert model.net.layers[0].weight.grad.abs().sum() > 0
    # and through the fast path, to an action sequence being optimised
    actions = torch.zeros(8, 5, 6, requires_grad=True)
    env.imagine(torch.randn(8, 17), actions).sum().backward()
    assert actions.grad.abs().sum() > 0


def test_rollouts_are_detached_by_default():
    """The default env builds no graph (policy, model, reward): its rollouts can go into a replay buffer."""
    model = _model("HalfCheetah", probabilistic=True, propagation="fixed_model")
    env = imagined_env(model, "HalfCheetah")
    assert not env.differentiable
    policy = TensorDictModule(torch.nn.Linear(17, 6), in_keys=["observation"], out_keys=["action"])
    td = env.rollout(3, policy, auto_reset=False, tensordict=env.reset(_start(torch.randn(4, 17))))
    assert not any(v.requires_grad for v in td.values(True, True))
    stepped = env.step(env.reset(_start(torch.randn(4, 17))).set("action", torch.zeros(4, 6, requires_grad=True)))
    assert not stepped["next", "observation"].requires_grad
    actions = torch.zeros(4, 3, 6, requires_grad=True)
    assert not env.imagine(torch.randn(4, 17), actions).requires_grad
    assert torch.is_grad_enabled()  # the caller's grad mode is left as it was


def test_argument_less_resets_draw_from_the_start_pool():
    pool = torch.randn(10, 17)
    env = imagined_env(_model("HalfCheetah"), "HalfCheetah", start_observations=pool, seed=0)
    obs = env.reset(TensorDict(batch_size=[32]))["observation"]
    assert obs.shape == (32, 17)
    assert all(any(torch.equal(o, p) for p in pool) for o in obs)


def test_bad_input():
    with pytest.raises(ValueError, match="unknown termination_handling 'stop'; valid: ignore, mask, penalty"):
        imagined_env(_model("Hopper-ET"), "Hopper-ET", termination_handling="stop")
    with pytest.raises(ValueError, match="unknown env"):
        imagined_env(_model("Hopper-ET"), "Hopper-XT")
    env = imagined_env(_model("Hopper-ET"), "Hopper-ET")
    with pytest.raises(ValueError, match="expected actions of shape"):
        env.imagine(torch.zeros(4, 11), torch.zeros(4, 5, 2))


# ---- the generic constructor: any model, reward, termination and specs --------------------------------------
def _pendulum_specs():
    from torchrl.data import Bounded, Unbounded

    return dict(observation_spec=Unbounded((3,)), action_spec=Bounded(-1.0, 1.0, (1,)))


def test_generic_env_takes_a_callable_reward_and_termination():
    from torchrl_mbrl.envs.imagined import ModelEnv

    model = ground_truth_dynamics("Pendulum")
    seen = {}

    def reward(obs, action, next_obs):  # (...) rewards are accepted as well as (..., 1)
        seen["shapes"] = (obs.shape, action.shape, next_obs.shape)
        return next_obs[..., 0] - action[..., 0] ** 2

    env = ModelEnv(model, reward=reward, termination=lambda next_obs: next_obs[..., 2] > 0.5,
                      termination_handling="mask", start_observations=torch.randn(4, 3), **_pendulum_specs())
    check_env_specs(env)
    obs, actions = torch.tensor([[1.0, 0.0, 0.0]]).expand(6, 3), torch.rand(6, 5, 1) * 2 - 1
    returns, traj = env.imagine(obs, actions, return_trajectory=True)
    assert seen["shapes"] == ((6, 3), (6, 1), (6, 3))
    nxt = traj["next", "observation"]
    expected = nxt[..., 0] - actions[..., 0] ** 2
    done = (nxt[..., 2] > 0.5).cumsum(-1) > 0
    alive = torch.cat([torch.ones(6, 1, dtype=torch.bool), ~done[:, :-1]], 1)  # the step into it counts
    torch.testing.assert_close(returns, (expected * alive).sum(-1))


def test_generic_env_takes_a_tensordict_module_reward_over_the_next_observation():
    from torchrl_mbrl.envs.imagined import ModelEnv

    module = TensorDictModule(lambda nxt, act: nxt[..., :1] - act, in_keys=[("next", "observation"), "action"], out_keys=["r"])
    env = ModelEnv(ground_truth_dynamics("Pendulum"), reward=module, **_pendulum_specs())
    td = env.rollout(4, auto_reset=False, tensordict=env.reset(_start(torch.tensor([[0.0, 1.0, 0.0]]).expand(3, 3))))
    torch.testing.assert_close(td["next", "reward"], td["next", "observation"][..., :1] - td["action"])
    with pytest.raises(ValueError, match="reads \\['state'\\]"):
        ModelEnv(ground_truth_dynamics("Pendulum"), reward=TensorDictModule(lambda s: s, ["state"], ["r"]), **_pendulum_specs())


def test_generic_env_copies_specs_from_a_real_env_and_demands_them():
    from torchrl.envs import GymEnv

    from torchrl_mbrl.envs.imagined import ModelEnv

    gym = GymEnv("Pendulum-v1")
    env = ModelEnv(ground_truth_dynamics("Pendulum"), reward=lambda o, a, n: o[..., :1], env=gym)
    assert torch.equal(env.full_action_spec["action"].space.high, torch.tensor([2.0]))  # Pendulum-v1's torque bound
    assert env.observation_spec["observation"].shape == (3,)
    with pytest.raises(ValueError, match="needs its specs"):
        ModelEnv(ground_truth_dynamics("Pendulum"), reward=lambda o, a, n: o[..., :1])
    with pytest.raises(ValueError, match="predicts no reward"):
        ModelEnv(ground_truth_dynamics("Pendulum"), env=gym)
    with pytest.raises(ValueError, match="needs a termination function"):
        ModelEnv(ground_truth_dynamics("Pendulum"), reward=lambda o, a, n: o, env=gym, termination_handling="mask")


def test_a_learned_reward_head_drives_imagination():
    """An ensemble that learns the reward with its dynamics: imagined returns from the head match the
    analytic ones the head was trained on."""
    from torchrl_mbrl.envs.imagined import ModelEnv
    from torchrl_mbrl.trainers import DynamicsTrainer

    torch.manual_seed(0)
    env = make_env("Pendulum", seed=0)
    data = torch.cat([env.rollout(200) for _ in range(10)])
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(64, 64), learn_reward=True)
    assert ("next", "reward") in model.out_keys and model(data[:4].clone())["next", "reward"].shape == (4, 1)
    DynamicsTrainer(model, epochs=60, batch_size=64, holdout_ratio=0.0, seed=0).fit(data)
    learned = ModelEnv(model, env=env, start_observations=data["observation"])  # reward=None: the model's head
    analytic = imagined_env(model, "Pendulum")
    check_env_specs(learned)
    obs, actions = data["observation"][:64], torch.rand(64, 10, 1) * 2 - 1
    r_learned, r_analytic = learned.imagine(obs, actions), analytic.imagine(obs, actions)
    assert (r_learned - r_analytic).abs().mean() < 0.05 * r_analytic.abs().mean() + 0.5, (r_learned - r_analytic).abs().mean()
    assert torch.corrcoef(torch.stack([r_learned, r_analytic]))[0, 1] > 0.95


def test_members_given_at_reset_or_to_imagine_are_used():
    env = imagined_env(_model("HalfCheetah", propagation="fixed_model"), "HalfCheetah")
    members = torch.tensor([3, 3, 0, 1])
    start = _start(torch.randn(4, 17)).set("member_index", members)
    assert torch.equal(env.reset(start)["member_index"], members)
    obs, actions = torch.randn(4, 17), torch.rand(4, 3, 6)
    same = env.imagine(obs[[0, 0]], actions[[0, 0]], members=torch.tensor([3, 1]))
    assert not torch.equal(same[0], same[1])  # one start, two members: two predictions
    torch.testing.assert_close(same[0], env.imagine(obs[[0]], actions[[0]], members=torch.tensor([3]))[0])


def test_dict_in_keys_modules_are_called_through_their_tensordict():
    """A module mapping keys to keyword arguments must not be called positionally."""
    from torchrl_mbrl.envs.imagined import ModelEnv

    module = TensorDictModule(lambda action, obs: obs[..., :1] - 10 * action,  # keyword -> entry
                              in_keys={"obs": "observation", "action": "action"}, out_keys=["r"])
    env = ModelEnv(ground_truth_dynamics("Pendulum"), reward=module, **_pendulum_specs())
    obs, act = torch.randn(5, 3), torch.rand(5, 1)
    torch.testing.assert_close(env.reward_fn(obs, act, obs), obs[..., :1] - 10 * act)


def test_the_env_generator_follows_the_global_seed_and_checkpoints():
    model = _model("HalfCheetah", propagation="random_model")
    model.fit_normalizers(torch.randn(100, 17), torch.rand(100, 6), torch.randn(100, 17))  # members then differ

    def draws(global_seed, env=None):
        torch.manual_seed(global_seed)
        env = env or imagined_env(model, "HalfCheetah")
        start = env.reset(_start(torch.zeros(64, 17)))
        still = lambda td: td.set("action", torch.zeros(64, 6))  # noqa: E731 - no draws from the global RNG
        return env, env.rollout(3, still, auto_reset=False, tensordict=start)["next", "observation"]

    (_, a), (_, b), (_, c) = draws(0), draws(0), draws(1)
    assert torch.equal(a, b) and not torch.equal(a, c)  # TS-1 members drawn from the env's generator
    env, _ = draws(0)
    state = env.state_dict()
    _, after = draws(5, env)
    restored = imagined_env(model, "HalfCheetah")
    restored.load_state_dict(state)
    _, again = draws(7, restored)
    assert torch.equal(after, again)


def test_a_reward_module_is_registered_with_the_env():
    from torchrl_mbrl.envs.imagined import ModelEnv

    learned = TensorDictModule(torch.nn.Bilinear(3, 1, 1), in_keys=["observation", "action"], out_keys=["r"])
    env = ModelEnv(ground_truth_dynamics("Pendulum"), reward=learned, **_pendulum_specs())
    assert any(k.startswith("reward_module.") for k in env.state_dict())
    assert env.imagine(torch.randn(2, 3), torch.rand(2, 4, 1)).shape == (2,)


def test_scheme_b_scores_the_predicted_next_observation_with_no_mask_and_no_penalty():
    """PETS's ET planning objective (POPLIN's gym_fhopper cost): every step scores r(o_{t+1}, a_t), whose alive
    bonus says whether the prediction is alive; nothing is masked and nothing extra is subtracted."""
    from torchrl_mbrl.envs import RewardFunction

    model = ground_truth_dynamics("Hopper-ET")
    env = imagined_env(model, "Hopper-ET", termination_handling="ignore", reward_observation="next")
    obs = torch.zeros(6, 11)
    obs[:, 0] = torch.linspace(0.6, 1.3, 6)  # heights on both sides of the terminal boundary (0.7)
    actions = torch.rand(6, 4, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    returns, trajectory = env.imagine(obs, actions, return_trajectory=True)
    reward = RewardFunction(env_spec("Hopper-ET"))
    nxt = trajectory["next", "observation"]
    expected = reward(nxt, trajectory["action"], nxt)
    torch.testing.assert_close(trajectory["next", "reward"].squeeze(-1), expected.reshape(6, 4))
    torch.testing.assert_close(returns, expected.reshape(6, 4).sum(-1))
    current = imagined_env(model, "Hopper-ET", termination_handling="ignore").imagine(obs, actions)
    assert not torch.allclose(current, returns), "the default scores the current observation"
    with pytest.raises(ValueError, match="unknown reward_observation 'previous'; valid: current, next"):
        imagined_env(model, "Hopper-ET", reward_observation="previous")


def test_bfloat16_autocast_warns_where_the_hardware_emulates_it(monkeypatch):
    import warnings

    import torchrl_mbrl.envs.imagined as imagined

    native = imagined.native_bfloat16
    assert native("cuda") and not native("meta")
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    monkeypatch.setattr(imagined, "native_bfloat16", lambda device: False)
    with pytest.warns(RuntimeWarning, match="without native bfloat16"):
        imagined_env(model, "Pendulum", autocast=True)
    monkeypatch.setattr(imagined, "native_bfloat16", lambda device: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        imagined_env(model, "Pendulum", autocast=True)


class _Recorder(torch.nn.Module):
    """A model that records the keywords its predict receives."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def predict(self, observation, action, **keywords):
        self.seen.append(sorted(keywords))
        return observation


@pytest.mark.parametrize("declared, received", [(None, ["generator"]), (frozenset(), []), (frozenset({"generator"}), ["generator"])])
def test_a_model_gets_the_predict_keywords_it_declares(declared, received):
    """Declared keywords are passed; a model without the declaration gets what its signature names (all of them
    for ``**keywords``; ``members`` only goes to a model with members)."""
    model = _Recorder()
    if declared is not None:
        model.predict_keywords = declared
    env = imagined_env(model, "Pendulum")
    env.imagine(torch.zeros(2, 3), torch.zeros(2, 4, 1), generator=torch.Generator().manual_seed(0))
    assert model.seen == [received] * 4


def test_a_model_with_only_predict_is_a_dynamics_model_and_a_model_without_is_refused():
    from torchrl_mbrl.envs.imagined import DynamicsModel, ModelEnv

    class Still(torch.nn.Module):
        def predict(self, observation, action):
            return observation

    assert isinstance(Still(), DynamicsModel)
    returns = imagined_env(Still(), "Pendulum").imagine(torch.zeros(2, 3), torch.zeros(2, 4, 1))
    assert returns.shape == (2,) and bool(torch.isfinite(returns).all())
    with pytest.raises(TypeError, match=r"the model must have predict\(observation, action\) \(a DynamicsModel\), got Linear"):
        ModelEnv(torch.nn.Linear(3, 3), reward=lambda o, a, n: o[..., :1], **_pendulum_specs())
    model = _Recorder()
    model.predict_keywords = frozenset({"members", "seed"})
    with pytest.raises(ValueError, match=r"_Recorder.predict_keywords names \['seed'\]; valid: generator, members, return_reward"):
        imagined_env(model, "Pendulum")


def test_the_public_hooks_are_the_envs_own_stream_precision_and_particles(monkeypatch):
    import torchrl_mbrl.envs.imagined as imagined

    ensemble = imagined_env(_model("Pendulum", propagation="fixed_model"), "Pendulum", seed=3)
    assert ensemble.generator is ensemble._generator
    assert torch.equal(ensemble.state_dict()["_extra_state"]["generator"], ensemble.generator.get_state())
    with ensemble.autocast_context():
        assert not torch.is_autocast_enabled("cpu")
    monkeypatch.setattr(imagined, "native_bfloat16", lambda device: True)  # no warning on this host
    with imagined_env(_Recorder(), "Pendulum", autocast=True).autocast_context("cpu"):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    torch.testing.assert_close(ensemble.distinct_particles(8), torch.full((4,), 0.25))  # the model's answer
    assert imagined_env(_Recorder(), "Pendulum").distinct_particles(8) is None  # a model without the capability


def test_tensor_callable_unwraps_only_plain_modules():
    from torchrl_mbrl.envs.imagined import tensor_callable

    net = torch.nn.Linear(3, 1)
    assert tensor_callable(TensorDictModule(net, in_keys=["observation"], out_keys=["action"])) is net
    assert tensor_callable(TensorDictModule(net, in_keys={"input": "observation"}, out_keys=["action"])) is None
    hooked = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    hooked.register_forward_hook(lambda *args: None)
    assert tensor_callable(hooked) is None


def test_the_world_model_requires_only_observation_and_action():
    model = _model("Pendulum", propagation="fixed_model")
    assert model.in_keys == ["observation", "action"] and model.optional_in_keys == ["member_index"]
    obs, act = torch.randn(8, 3), torch.rand(8, 1)
    assigned = model(TensorDict(observation=obs, action=act, batch_size=[8]))["next", "observation"]
    torch.testing.assert_close(assigned, model.predict(obs, act))  # without members: assign_members's
    members = torch.full((8,), 2)
    given = model(TensorDict(observation=obs, action=act, member_index=members, batch_size=[8]))["next", "observation"]
    torch.testing.assert_close(given, model.predict(obs, act, members=members))


# ---- guards at the boundary: start states, dict and float64 observations, batches -----------------------------
def test_resets_without_start_observations_draw_from_a_real_env_given_or_refuse():
    from torchrl.data import Bounded, Unbounded

    from torchrl_mbrl.envs.imagined import ModelEnv

    model = ground_truth_dynamics("Pendulum")
    reward = lambda o, a, n: o[..., :1]  # noqa: E731
    env = ModelEnv(model, reward=reward, env=make_env("Pendulum"), start_observations=make_env("Pendulum", seed=3))
    twin = make_env("Pendulum", seed=3)  # the same start stream
    assert torch.equal(env.reset()["observation"], twin.reset()["observation"])
    four = env.reset(TensorDict(batch_size=[4]))["observation"]
    assert four.shape == (4, 3) and torch.equal(four, torch.stack([twin.reset()["observation"] for _ in range(4)]))
    check_env_specs(env)
    # the env the specs come from is never reset behind its user's back: without a start source, refuse
    from torchrl.envs.utils import step_mdp

    zero = lambda td: td.set("action", torch.zeros(td.batch_size + (1,)))  # noqa: E731
    collecting, twin = make_env("Pendulum", seed=0), make_env("Pendulum", seed=0)
    episode, twin_episode = collecting.rollout(5, zero), twin.rollout(5, zero)
    specs_from_it = ModelEnv(model, reward=reward, env=collecting)
    for refused in (specs_from_it, ModelEnv(model, reward=reward, observation_spec=Unbounded((3,)),
                                            action_spec=Bounded(-1.0, 1.0, (1,)))):
        with pytest.raises(ValueError, match=r"no start observations: pass them, env.reset\(TensorDict.*start_observations="):
            refused.rollout(3)
    going_on = collecting.rollout(3, zero, auto_reset=False, tensordict=step_mdp(episode[-1]))
    twin_going_on = twin.rollout(3, zero, auto_reset=False, tensordict=step_mdp(twin_episode[-1]))
    torch.testing.assert_close(going_on["next", "observation"], twin_going_on["next", "observation"])
    with pytest.raises(KeyError, match="no observation 'obs'"):
        ModelEnv(model, reward=reward, env=collecting, start_observations=make_env("Pendulum"), observation_key="obs")


def test_dict_and_float64_observations_are_refused_with_the_fix():
    from torchrl.data import Bounded, Composite, Unbounded

    from torchrl_mbrl.envs.imagined import ModelEnv

    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    reward = lambda o, a, n: o[..., :1]  # noqa: E731
    act = Bounded(-1.0, 1.0, (1,))
    nested = Composite(position=Unbounded((2,)), velocity=Unbounded((1,)))
    with pytest.raises(TypeError, match=r"is a dict of entries \['position', 'velocity'\].*flat_float_env\(env\) or .*CatTensors"):
        ModelEnv(model, reward=reward, observation_spec=nested, action_spec=act)
    with pytest.raises(TypeError, match=r"observations are torch.float64 but the model computes in torch.float32.*DoubleToFloat"):
        ModelEnv(model, reward=reward, observation_spec=Unbounded((3,), dtype=torch.float64), action_spec=act)
    with pytest.raises(TypeError, match=r"actions are torch.float64.*DoubleToFloat"):
        ModelEnv(model, reward=reward, observation_spec=Unbounded((3,)), action_spec=Bounded(-1.0, 1.0, (1,), dtype=torch.float64))
    env = ModelEnv(model, reward=reward, observation_spec=Unbounded((3,)), action_spec=act)
    with pytest.raises(TypeError, match="float64 but the model computes in torch.float32"):
        env.reset(_start(torch.zeros(2, 3, dtype=torch.float64)))
    with pytest.raises(TypeError, match="float64 but the model computes in torch.float32"):
        env.imagine(torch.zeros(2, 3, dtype=torch.float64), torch.zeros(2, 4, 1))


def test_a_raw_dm_control_env_is_refused_with_the_fix():
    pytest.importorskip("dm_control")
    from torchrl.envs import DMControlEnv

    from torchrl_mbrl.envs.imagined import ModelEnv

    raw = DMControlEnv("cartpole", "swingup")
    with pytest.raises(KeyError, match=r"no observation 'observation' \(its observations: \['position', 'velocity'\]\).*CatTensors"):
        ModelEnv(EnsembleWorldModel(5, 1, hidden_sizes=(8,), learn_reward=True), env=raw)


def test_a_random_policy_over_the_action_spec_acts_on_every_row():
    from torchrl.envs.utils import RandomPolicy

    env = imagined_env(_model("Pendulum", propagation="fixed_model"), "Pendulum")
    start = env.reset(_start(torch.randn(4, 3)))
    td = env.rollout(2, RandomPolicy(env.action_spec), auto_reset=False, tensordict=start)
    assert td.batch_size == (4, 2) and td["action"].shape == (4, 2, 1)
    assert not torch.equal(td["action"][0], td["action"][1])  # one draw per row, not one for the batch
    one_row = TensorDictModule(lambda obs: torch.zeros(1, 1), in_keys=["observation"], out_keys=["action"])
    with pytest.raises(RuntimeError, match=r"takes the start TensorDict's batch \(4,\): the policy must act on every row"):
        env.rollout(2, one_row, auto_reset=False, tensordict=env.reset(_start(torch.randn(4, 3))))
