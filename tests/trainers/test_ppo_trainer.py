"""PPOTrainer: MBBL's PPO schedule (the learning runs are the PPO recipe's tests)."""
from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector

from torchrl_mbrl.modules import gaussian_actor, value_network
from torchrl_mbrl.suite import make_env
from torchrl_mbrl.trainers import PPOTrainer


def test_the_learning_rate_decays_linearly_to_zero():
    actor, critic = gaussian_actor(3, 1, hidden_sizes=(8,)), value_network(3, hidden_sizes=(8,))
    ppo = PPOTrainer(actor, critic, lr=1e-3, lr_decay_steps=1000)
    assert [ppo.learning_rate(s) for s in (0, 500, 1000, 5000)] == [1e-3, 5e-4, 0.0, 0.0]
    assert PPOTrainer(actor, critic, lr=1e-3).learning_rate(10**9) == 1e-3
    with pytest.raises(ValueError, match="epochs"):
        PPOTrainer(actor, critic, epochs=0)


def batch_of(seed: int):
    torch.manual_seed(seed)
    actor, critic = gaussian_actor(3, 1, hidden_sizes=(8,)), value_network(3, hidden_sizes=(8,))
    collector = Collector(make_env("Pendulum", seed=seed), actor, frames_per_batch=200, total_frames=200)
    batch = next(iter(collector))
    collector.shutdown()
    return actor, critic, batch


def test_the_policy_steps_only_in_its_own_epochs():
    """With epochs=1 the policy after the update is the same with 1 or 3 value epochs; the value net is not."""
    results = {}
    for value_epochs in (1, 3):
        actor, critic, batch = batch_of(0)
        torch.manual_seed(1)
        PPOTrainer(actor, critic, epochs=1, value_epochs=value_epochs, num_minibatches=4).update(batch, 0)
        results[value_epochs] = ([p.clone() for p in actor.parameters()], [p.clone() for p in critic.parameters()])
    (actor_a, critic_a), (actor_b, critic_b) = results[1], results[3]
    assert all(torch.equal(a, b) for a, b in zip(actor_a, actor_b))
    assert not all(torch.equal(a, b) for a, b in zip(critic_a, critic_b))
