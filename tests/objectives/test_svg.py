"""SVG1Loss: replaying the inferred noise, the value gradient against finite differences, the clipped weights."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.modules import EnsembleWorldModel, gaussian_actor, value_network
from torchrl_mbrl.objectives import SVG1Loss, gaussian_kl
from torchrl_mbrl.suite import env_spec, make_env


def _loss(env: str = "Pendulum", hidden=(16,), **kw) -> SVG1Loss:
    torch.manual_seed(0)
    spec = env_spec(env)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, hidden_sizes=hidden, state_dependent_std=True)
    model = EnsembleWorldModel(spec.observation_dim, spec.action_dim, num_members=1, hidden_sizes=hidden, probabilistic=True)
    return SVG1Loss(actor, value_network(spec.observation_dim, hidden_sizes=hidden), model, RewardFunction(spec), **kw)


def _transitions(loss: SVG1Loss, env: str = "Pendulum", steps: int = 200) -> TensorDict:
    """Real transitions collected with the loss's actor, as the recipe stores them."""
    collector = Collector(make_env(env, seed=0), loss.actor_network, frames_per_batch=steps, total_frames=steps)
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    model = loss.model
    model.fit_normalizers(batch["observation"], batch["action"], batch["next", "observation"])
    return batch


@pytest.mark.parametrize("env", ["Pendulum", "Hopper-ET"])
def test_replaying_the_inferred_noise_at_the_behaviour_policy_gives_the_stored_transition(env):
    loss = _loss(env)
    batch = _transitions(loss, env)
    replayed = loss.replay(batch)
    torch.testing.assert_close(replayed["action"], batch["action"], rtol=0, atol=1e-6)
    torch.testing.assert_close(replayed["next_observation"], batch["next", "observation"], rtol=0, atol=1e-5)
    torch.testing.assert_close(replayed["loc"], batch["loc"])
    # the analytic reward of the replayed action is the env's reward of the stored step
    torch.testing.assert_close(loss.reward(batch["observation"], replayed["action"]), batch["next", "reward"],
                               rtol=1e-5, atol=1e-5)
    # at the behaviour policy every importance weight is 1 and the KL penalty 0
    out = loss(batch)
    assert out["importance_weight"].item() == pytest.approx(1.0, abs=1e-5) and out["clip_fraction"] == 0
    assert out["kl"].item() == pytest.approx(0.0, abs=1e-6)


def test_the_policy_gradient_matches_finite_differences_of_the_one_step_value():
    """With the inferred noise and the weights held at their values, the policy's objective is
    ``-mean(w [r(s, mu + sigma eta) + gamma (1 - d) V(f(s, a') + sigma_f(s, a') xi)])``; the loss's autograd
    gradient must be its derivative in every policy parameter (float64 central differences)."""
    loss = _loss(hidden=(6,), kl_coeff=0.0, gamma=0.9, max_importance_weight=1.2)
    batch = _transitions(loss, steps=40).to(torch.float64)
    loss = loss.to(torch.float64)
    with torch.no_grad():  # a policy other than the behaviour one: weights away from 1, some clipped
        for p in loss.actor_network_params.values(True, True):
            p.add_(0.3 * torch.randn_like(p))
    batch["next", "terminated"][::7] = True  # some terminal steps: no value after them
    fixed = loss.replay(batch)
    eta, xi = fixed["action_noise"], fixed["model_noise"]
    with torch.no_grad():
        loc, scale = loss.policy(batch["observation"])
        log_pi = torch.distributions.Normal(loc, scale).log_prob(batch["action"]).sum(-1)
        weight = (log_pi - batch["action_log_prob"]).exp().clamp(max=1.2).unsqueeze(-1)
    assert 0 < float((weight == 1.2).float().mean()) < 1 and float(weight.std()) > 0.1
    continues = 1.0 - batch["next", "terminated"].double()

    def objective() -> torch.Tensor:
        loc, scale = loss.policy(batch["observation"])
        action = loc + scale * eta
        mean, std = loss.model.mean_std(batch["observation"], action)
        value = loss.value_network(TensorDict(observation=mean + std * xi, batch_size=[40]))["state_value"]
        return -(weight * (loss.reward(batch["observation"], action) + 0.9 * continues * value)).mean()

    params = list(loss.actor_network_params.values(True, True))
    grad = torch.autograd.grad(loss(batch)["loss_actor"], params)
    eps = 1e-6
    with torch.no_grad():
        for p, g in zip(params, grad):
            flat, flat_grad = p.view(-1), g.reshape(-1)
            for i in range(0, flat.numel(), max(1, flat.numel() // 5)):  # a few entries of every tensor
                flat[i] += eps
                up = objective()
                flat[i] -= 2 * eps
                down = objective()
                flat[i] += eps
                assert float(flat_grad[i]) == pytest.approx(float((up - down) / (2 * eps)), rel=1e-5, abs=1e-9)


def test_importance_weights_are_clipped_and_weight_both_losses():
    loss = _loss(max_importance_weight=5.0)
    batch = _transitions(loss, steps=64)
    base = loss(batch)
    for shift, expected in ((-10.0, 5.0), (-0.5, math.exp(0.5))):
        shifted = batch.clone()
        shifted["action_log_prob"] = batch["action_log_prob"] + shift  # pi / pi_b = exp(-shift)
        out = loss(shifted)
        assert out["importance_weight"].item() == pytest.approx(expected, rel=1e-4)
        assert out["clip_fraction"].item() == (1.0 if expected == 5.0 else 0.0)
        assert out["loss_value"].item() == pytest.approx(expected * base["loss_value"].item(), rel=1e-4)
        assert out["loss_actor"].item() == pytest.approx(expected * base["loss_actor"].item(), rel=1e-4)


def test_each_loss_reaches_only_its_own_networks():
    loss = _loss()
    batch = _transitions(loss, steps=64)
    with torch.no_grad():
        for p in loss.actor_network_params.values(True, True):
            p.add_(0.1 * torch.randn_like(p))  # a KL > 0
    out = loss(batch)
    groups = {"actor": list(loss.actor_network_params.values(True, True)),
              "value": list(loss.value_network_params.values(True, True)), "model": list(loss.model.parameters())}
    for name, expected in (("loss_actor", {"actor"}), ("loss_kl", {"actor"}), ("loss_value", {"value"})):
        reached = set()
        for group, params in groups.items():
            grads = torch.autograd.grad(out[name], params, retain_graph=True, allow_unused=True)
            if any(g is not None and bool(g.abs().sum() > 0) for g in grads):
                reached.add(group)
        assert reached == expected, name


def test_the_td_target_uses_the_target_network_and_stops_at_terminal_steps():
    loss = _loss(gamma=0.5)
    batch = _transitions(loss, steps=32)
    batch["next", "terminated"][:16] = True
    with torch.no_grad():
        for p in loss.target_value_network_params.values(True, True):
            p.zero_()
        last = list(loss.target_value_network_params.values(True, True))[-1]
        last.fill_(2.0)  # the target network is the constant 2
    value = loss.value_network(batch.select("observation").clone())["state_value"].detach()
    target = batch["next", "reward"] + 0.5 * 2.0 * (~batch["next", "terminated"]).float()
    expected = 0.5 * (value - target).square().mean()
    assert loss(batch)["loss_value"].item() == pytest.approx(expected.item(), rel=1e-5)


def test_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    loc_p, loc_q = torch.randn(10, 3, generator=g), torch.randn(10, 3, generator=g)
    scale_p, scale_q = torch.rand(10, 3, generator=g) + 0.1, torch.rand(10, 3, generator=g) + 0.1
    expected = torch.distributions.kl_divergence(torch.distributions.Normal(loc_p, scale_p),
                                                 torch.distributions.Normal(loc_q, scale_q)).sum(-1)
    torch.testing.assert_close(gaussian_kl(loc_p, scale_p, loc_q, scale_q), expected)


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="max_importance_weight > 0"):
        _loss(max_importance_weight=0.0)
    with pytest.raises(TypeError, match="IndependentNormal"):
        spec = env_spec("Pendulum")
        SVG1Loss(gaussian_actor(3, 1, squashed=True), value_network(3), EnsembleWorldModel(3, 1, num_members=1, probabilistic=True),
                 RewardFunction(spec))
