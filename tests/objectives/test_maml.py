"""MB-MPO's MAML-TRPO objective: the inner step, the second-order outer gradient, the KL curvature, the
reduction to TRPO, and the per-task policies of the collectors."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch.func import functional_call
from torch.nn.utils import parameters_to_vector
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_mbrl.collectors import ImaginedCollector, InitialStateSampler
from torchrl_mbrl.modules import TaskCyclingPolicy, gaussian_actor, gaussian_network, value_network
from torchrl_mbrl.objectives import MAMLTRPOLoss, TRPOLoss
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, imagined_env, make_env


def _actor(seed=0):
    torch.manual_seed(seed)
    return gaussian_actor(3, 1, hidden_sizes=(8,))


def _batches(actor, tasks=3, n=40, seed=1):
    """Pre- and post-update task batches of the actor's own samples, with advantages that depend on them."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(2):
        td = TensorDict(observation=torch.randn(tasks, n, 3, generator=g), batch_size=[tasks, n])
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = actor(td)
        td["advantage"] = td["action"].squeeze(-1) * torch.arange(1.0, tasks + 1)[:, None] - td["observation"][..., 0]
        out.append(td)
    return out


def _flat_grad(loss: MAMLTRPOLoss, pre, post):
    surrogate, _ = loss._outer(pre, post)
    params = list(loss.meta_parameters().values())
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(surrogate(), params)])


def test_adaptation_moves_each_task_and_leaves_the_meta_policy_alone():
    actor = _actor()
    before = parameters_to_vector(actor.parameters()).clone()
    pre, post = _batches(actor)
    adapted = MAMLTRPOLoss(actor, inner_lr=0.1).adapt(pre)
    assert adapted.batch_size == (3,)
    assert torch.equal(parameters_to_vector(actor.parameters()), before)  # the actor's own parameters are intact
    theta = dict(gaussian_network(actor).named_parameters())
    moved = [float((adapted[k]["0.2.weight"] - theta["0.2.weight"].detach()).abs().max()) for k in range(3)]
    assert all(m > 0 for m in moved) and len(set(moved)) == 3  # each task its own step
    # the step is alpha times the gradient of mean(log pi * standardised advantage) of that task
    adv = pre["advantage"][1]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    params = {k: v.detach().requires_grad_() for k, v in theta.items()}
    loc, scale = functional_call(gaussian_network(actor), params, (pre["observation"][1],))
    log_prob = torch.distributions.Normal(loc, scale).log_prob(pre["action"][1]).sum(-1)
    grads = torch.autograd.grad((log_prob * adv).mean(), list(params.values()))
    for (name, p), g in zip(params.items(), grads):
        torch.testing.assert_close(adapted[1][name], p.detach() + 0.1 * g, rtol=1e-5, atol=1e-6)


def test_the_adapted_parameters_change_the_outer_objective():
    actor = _actor()
    pre, post = _batches(actor)
    plain = MAMLTRPOLoss(actor, inner_lr=0.0)(TensorDict(pre=pre, post=post, batch_size=[]))
    adapted = MAMLTRPOLoss(actor, inner_lr=0.5)(TensorDict(pre=pre, post=post, batch_size=[]))
    assert float(plain["kl"]) == pytest.approx(0.0, abs=1e-6)  # the post batches came from theta itself
    assert not torch.allclose(plain["loss_objective"], adapted["loss_objective"])
    assert float(adapted["kl"]) > 0


def test_the_outer_gradient_has_its_second_order_term():
    actor = _actor()
    pre, post = _batches(actor)
    second = _flat_grad(MAMLTRPOLoss(actor, inner_lr=0.5), pre, post)
    first = _flat_grad(MAMLTRPOLoss(actor, inner_lr=0.5, first_order=True), pre, post)
    gap = float((second - first).norm() / first.norm())
    assert gap > 1e-3, gap
    # at a tiny inner step the two agree: the term is alpha times a Hessian product
    small = _flat_grad(MAMLTRPOLoss(actor, inner_lr=1e-5), pre, post)
    small_first = _flat_grad(MAMLTRPOLoss(actor, inner_lr=1e-5, first_order=True), pre, post)
    assert float((small - small_first).norm() / small_first.norm()) < gap * 1e-2


def test_the_fisher_vector_product_matches_finite_differences_of_the_kl_gradient():
    actor = _actor()
    pre, post = _batches(actor)
    loss = MAMLTRPOLoss(actor, inner_lr=0.3)
    with torch.no_grad():  # move theta away from the data's policy so the KL has curvature and slope
        for p in actor.parameters():
            p.add_(0.05)
    _, kl = loss._outer(pre, post)
    params = list(loss.meta_parameters().values())

    def kl_grad():
        return torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl(), params, create_graph=True)])

    v = torch.randn(sum(p.numel() for p in params), generator=torch.Generator().manual_seed(0))
    exact = torch.cat([h.reshape(-1) for h in torch.autograd.grad(kl_grad() @ v, params)])
    theta = parameters_to_vector(params).detach()
    eps = 1e-3
    with torch.no_grad():
        torch.nn.utils.vector_to_parameters((theta + eps * v).double().float(), params)
    plus = kl_grad().detach()
    with torch.no_grad():
        torch.nn.utils.vector_to_parameters(theta - eps * v, params)
    minus = kl_grad().detach()
    torch.testing.assert_close(exact, (plus - minus) / (2 * eps), rtol=2e-2, atol=2e-4)


def test_with_no_inner_step_the_outer_step_is_a_trpo_step():
    actor = _actor()
    pre, post = _batches(actor, tasks=1, n=200)
    twin = _actor()  # same initial weights
    stats = MAMLTRPOLoss(actor, inner_lr=0.0, damping=0.1, max_backtracks=10, backtrack_ratio=0.5).update(pre, post)
    trpo = TRPOLoss(twin, value_network(3, hidden_sizes=(4,)), damping=0.1, max_backtracks=10, backtrack_ratio=0.5)
    reference = trpo.update_actor(post[0].clone())
    assert float(stats["step_fraction"]) == float(reference["step_fraction"]) > 0
    torch.testing.assert_close(parameters_to_vector(actor.parameters()), parameters_to_vector(twin.parameters()),
                               rtol=1e-4, atol=1e-5)


def test_the_imagined_collector_acts_with_each_tasks_parameters():
    actor = _actor()
    env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
    source = ImaginedCollector(env, actor, num_rollouts=6, horizon=3, start_sampler=InitialStateSampler(env_spec("Pendulum"), seed=0))
    pre, _ = _batches(actor)
    adapted = MAMLTRPOLoss(actor, inner_lr=0.5).adapt(pre)
    batch = source.rollout(task_params=adapted)
    network = gaussian_network(actor)
    for row in range(6):
        loc, _ = functional_call(network, dict(adapted[row // 2].items()), (batch["observation"][row],))
        torch.testing.assert_close(batch["loc"][row], loc)
    with pytest.raises(ValueError, match="multiple"):
        ImaginedCollector(env, actor, num_rollouts=5, horizon=3, start_sampler=InitialStateSampler(env_spec("Pendulum"))
                          ).rollout(task_params=adapted)


def test_the_task_cycling_policy_plays_one_task_per_episode():
    actor = _actor()
    pre, _ = _batches(actor)
    adapted = MAMLTRPOLoss(actor, inner_lr=0.5).adapt(pre)
    policy = TaskCyclingPolicy(actor)
    env = TransformedEnv(make_env("Pendulum", seed=0), InitTracker())
    collector = Collector(env, policy, frames_per_batch=600, total_frames=600)
    policy.set_task_params(adapted)  # after the collector's probe call: the first path plays task 0
    batch = next(iter(collector))
    collector.shutdown()
    network = gaussian_network(actor)
    for task in range(3):
        episode = batch[task * 200 : (task + 1) * 200]
        loc, _ = functional_call(network, dict(adapted[task].items()), (episode["observation"],))
        torch.testing.assert_close(episode["loc"], loc)
    state = policy.state_dict()
    fresh = TaskCyclingPolicy(_actor(seed=5))
    fresh.load_state_dict(state)
    assert fresh.task == policy.task and torch.equal(fresh.task_params["0.0.weight"], policy.task_params["0.0.weight"])
