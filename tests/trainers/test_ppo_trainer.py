"""PPOUpdater: MBBL's PPO schedule (the learning runs are the PPO recipe's tests)."""
from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector

from torchrl_mbrl.finite import NonFiniteError
from torchrl_mbrl.modules import gaussian_actor, value_network
from torchrl_mbrl.suite import make_env
from torchrl_mbrl.trainers import PPOUpdater
from torchrl_mbrl.trainers.ppo import estimate_advantages, tainted_steps


def test_the_learning_rate_decays_linearly_to_zero():
    actor, critic = gaussian_actor(3, 1, hidden_sizes=(8,)), value_network(3, hidden_sizes=(8,))
    ppo = PPOUpdater(actor, critic, lr=1e-3, lr_decay_steps=1000)
    assert [ppo.learning_rate(s) for s in (0, 500, 1000, 5000)] == [1e-3, 5e-4, 0.0, 0.0]
    assert PPOUpdater(actor, critic, lr=1e-3).learning_rate(10**9) == 1e-3
    with pytest.raises(ValueError, match="epochs"):
        PPOUpdater(actor, critic, epochs=0)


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
        PPOUpdater(actor, critic, epochs=1, value_epochs=value_epochs, num_minibatches=4).update(batch, 0)
        results[value_epochs] = ([p.clone() for p in actor.parameters()], [p.clone() for p in critic.parameters()])
    (actor_a, critic_a), (actor_b, critic_b) = results[1], results[3]
    assert all(torch.equal(a, b) for a, b in zip(actor_a, actor_b))
    assert not all(torch.equal(a, b) for a, b in zip(critic_a, critic_b))


def test_gradients_left_on_the_policy_do_not_enter_the_first_step():
    """MB-MF clones the policy before PPO takes it over: whatever gradient is on it then, the update is the one a
    resumed process (no gradients) makes."""
    policies = []
    for stale in (False, True):
        actor, critic, batch = batch_of(0)
        if stale:
            for p in (*actor.parameters(), *critic.parameters()):
                p.grad = torch.ones_like(p)
        torch.manual_seed(1)
        PPOUpdater(actor, critic, epochs=1, value_epochs=1, num_minibatches=2).update(batch, 0)
        policies.append([p.clone() for p in (*actor.parameters(), *critic.parameters())])
    assert all(torch.equal(a, b) for a, b in zip(*policies))


def two_episodes(seed: int = 0):
    """400 Pendulum steps from one collector: two 200-step episodes."""
    torch.manual_seed(seed)
    actor, critic = gaussian_actor(3, 1, hidden_sizes=(8,)), value_network(3, hidden_sizes=(8,))
    collector = Collector(make_env("Pendulum", seed=seed), actor, frames_per_batch=400, total_frames=400)
    batch = next(iter(collector))
    collector.shutdown()
    return actor, critic, batch


def test_steps_that_depend_on_a_nan_are_left_out_and_the_others_keep_their_advantages():
    """A NaN reward at step 250 taints the advantages of steps 200-250 (GAE sums later rewards into earlier steps
    of the same episode); the first episode and steps 251-399 keep exactly the advantages of the clean batch."""
    actor, critic, batch = two_episodes()
    ppo = PPOUpdater(actor, critic)
    clean, rejected = estimate_advantages(ppo.loss, batch.clone(), bootstrap_truncated=False)
    assert rejected == 0 and clean.shape == (400,)
    faulty = batch.clone()
    faulty["next", "reward"][250] = float("nan")
    assert tainted_steps(faulty).nonzero().flatten().tolist() == list(range(200, 251))
    kept, rejected = estimate_advantages(ppo.loss, faulty, bootstrap_truncated=False)
    assert rejected == 51 and kept.shape == (349,)
    untouched = torch.cat([torch.arange(200), torch.arange(251, 400)])
    for key in ("advantage", "value_target"):
        assert torch.equal(kept[key], clean[key][untouched]), key  # no NaN crossed the episode end at step 199

    metrics = ppo.update(faulty, 0)
    assert metrics["data/rejected_transitions"] == 51 and torch.isfinite(metrics["train/loss_objective"])
    assert all(torch.isfinite(p).all() for p in (*actor.parameters(), *critic.parameters()))


def test_tainted_steps_follow_each_env_and_episode_of_a_batch():
    from tensordict import TensorDict

    reward = torch.zeros(2, 5, 1)
    reward[0, 3] = reward[1, 0] = float("nan")
    done = torch.zeros(2, 5, 1, dtype=torch.bool)
    done[0, 1] = done[1, 0] = True  # env 0: episodes [0, 1], [2, 4]; env 1: [0], [1, 4]
    td = TensorDict({("next", "reward"): reward, ("next", "done"): done}, batch_size=[2, 5])
    assert tainted_steps(td).int().tolist() == [[0, 0, 1, 1, 0], [1, 0, 0, 0, 0]]


def test_an_update_that_leaves_a_network_nonfinite_fails_naming_it(monkeypatch):
    actor, critic, batch = batch_of(0)
    ppo = PPOUpdater(actor, critic, epochs=1, value_epochs=1, num_minibatches=2)
    step = ppo.optim_critic.step

    def diverging_step(*args, **kwargs):  # as an exploding value loss would leave it
        out = step(*args, **kwargs)
        with torch.no_grad():
            next(critic.parameters()).fill_(float("inf"))
        return out

    monkeypatch.setattr(ppo.optim_critic, "step", diverging_step)
    with pytest.raises(NonFiniteError, match="PPO update: critic went non-finite"):
        ppo.update(batch, 0)
