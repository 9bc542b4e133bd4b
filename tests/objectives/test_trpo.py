"""TRPO: conjugate gradient, Fisher-vector products, the trust-region step, real and imagined batches."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch.func import functional_call
from torch.nn.utils import parameters_to_vector
from torchrl.collectors import Collector
from torchrl.modules import IndependentNormal
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ValueEstimators

from torchrl_mbrl.suite import ground_truth_dynamics, imagined_env, make_env
from torchrl_mbrl.modules import gaussian_actor, value_network
from torchrl_mbrl.objectives import TRPOLoss, conjugate_gradient


def _loss(obs_dim=3, act_dim=1, hidden=(16,), **kw) -> TRPOLoss:
    torch.manual_seed(0)
    return TRPOLoss(gaussian_actor(obs_dim, act_dim, hidden_sizes=hidden), value_network(obs_dim, hidden_sizes=hidden), **kw)


def _batch(loss: TRPOLoss, n=256, obs_dim=3) -> TensorDict:
    g = torch.Generator().manual_seed(1)
    td = TensorDict(observation=torch.randn(n, obs_dim, generator=g), batch_size=[n])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # sampled actions, as collected
        td = loss.actor_network(td)
    td["advantage"] = td["action"].sum(-1) - td["observation"][:, 0]  # prefers large actions, state dependent
    td["value_target"] = torch.randn(n, 1, generator=g)
    return td


def test_conjugate_gradient_solves_an_spd_system():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(12, 12, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(12, dtype=torch.float64)
    b = torch.randn(12, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=40)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-6, atol=1e-8)
    # 12 iterations suffice in exact arithmetic for a 12-dim system
    assert torch.linalg.norm(a @ conjugate_gradient(lambda v: a @ v, b, iters=12) - b) < 1e-6


def test_fisher_vector_products_match_the_explicit_fisher():
    loss = _loss(obs_dim=2, hidden=(), damping=0.0)  # a linear-Gaussian policy: 2 + 1 + 1 parameters
    td = _batch(loss, n=64, obs_dim=2)
    named = {n: p for n, p in loss.actor_network.named_parameters() if p.requires_grad}
    theta0 = parameters_to_vector(named.values()).detach()
    with torch.no_grad():
        old = loss._dist(td)

    def mean_kl(theta):  # the mean KL as a pure function of the flat parameters
        chunks, i = {}, 0
        for name, p in named.items():
            chunks[name] = theta[i : i + p.numel()].reshape(p.shape)
            i += p.numel()
        out = functional_call(loss.actor_network, chunks, (td.copy(),))
        return torch.distributions.kl_divergence(old, IndependentNormal(out["loc"], out["scale"])).mean()

    fisher = torch.autograd.functional.hessian(mean_kl, theta0)  # the Fisher: the KL's Hessian at theta_old
    assert fisher.shape == (4, 4) and torch.linalg.eigvalsh(fisher).min() > 0
    for seed in range(3):
        v = torch.randn(4, generator=torch.Generator().manual_seed(seed))
        torch.testing.assert_close(loss.fisher_vector_product(td, old, v), fisher @ v, rtol=1e-4, atol=1e-6)
    loss.damping = 0.1
    v = torch.ones(4)
    torch.testing.assert_close(loss.fisher_vector_product(td, old, v), fisher @ v + 0.1 * v, rtol=1e-4, atol=1e-6)


def test_a_trpo_step_improves_the_surrogate_within_the_trust_region():
    for max_kl in (0.01, 0.001):
        loss = _loss(max_kl=max_kl)
        td = _batch(loss)
        stats = loss.update_actor(td)
        assert stats["step_fraction"] > 0
        assert stats["improvement"] > 0
        assert 0 < stats["kl"] <= max_kl
        # the reported figures are those of the new policy
        with torch.no_grad():
            old = loss.actor_network.get_dist(td.copy())
        assert loss.mean_kl(td, old) == 0  # sanity: KL to itself


def test_a_step_that_cannot_improve_is_rejected():
    loss = _loss()
    td = _batch(loss)
    td["advantage"] = torch.zeros(td.shape[0])
    loss.normalize_advantage = False
    before = parameters_to_vector(loss.actor_network.parameters()).clone()
    stats = loss.update_actor(td)
    assert stats["step_fraction"] == 0
    torch.testing.assert_close(parameters_to_vector(loss.actor_network.parameters()), before)


def test_entropy_bonus_enters_the_surrogate():
    loss = _loss(entropy_coeff=0.5)
    td = _batch(loss)
    adv = torch.zeros(td.shape[0])
    with torch.no_grad():
        dist = loss._dist(td)
        logp = dist.log_prob(td["action"])
    torch.testing.assert_close(loss.surrogate(td, logp, adv), 0.5 * dist.entropy().mean())


def test_trpo_on_a_real_collector_batch_with_gae():
    env = make_env("Pendulum", seed=0)
    loss = _loss()
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    collector = Collector(env, loss.actor_network, frames_per_batch=400, total_frames=400)
    batch = next(iter(collector))
    collector.shutdown()
    stats = loss.update_actor(batch)
    assert "advantage" in batch.keys()  # written by the GAE estimator
    assert 0 <= stats["kl"] <= loss.max_kl
    critic = loss(batch)["loss_critic"]
    critic.backward()
    assert all(p.grad is not None for p in loss.critic_network.parameters())


def test_trpo_on_imagined_trajectories():
    env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
    loss = _loss()
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    start = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]).expand(32, 3).clone(), batch_size=[32])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        traj = env.rollout(20, loss.actor_network, auto_reset=False, tensordict=env.reset(start)).contiguous()
    stats = loss.update_actor(traj)
    assert stats["step_fraction"] > 0 and 0 < stats["kl"] <= loss.max_kl
    assert traj["advantage"].shape == (32, 20, 1)  # GAE along each trajectory's time dimension


def test_bad_hyper_parameters():
    with pytest.raises(ValueError, match="max_kl"):
        _loss(max_kl=0.0)
