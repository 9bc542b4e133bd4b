"""Behaviour cloning onto a growing demonstration set, and the expert relabelling DAgger uses."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_mbrl.modules import gaussian_actor
from torchrl_mbrl.trainers import BehaviourCloning, expert_actions


def demonstrations(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    return TensorDict(observation=obs, action=torch.tanh(obs[:, :2] - 0.5 * obs[:, 2:]), batch_size=[n])


def test_cloning_fits_the_mean_of_the_actor_itself():
    actor = gaussian_actor(3, 2, hidden_sizes=(32,), init_log_std=-0.5)
    cloning = BehaviourCloning(actor, lr=3e-3, batch_size=50, epochs=60, seed=0)
    data = demonstrations(500)
    cloning.add(data)
    fit = cloning.fit()
    assert fit.train_loss[-1] < 0.05 * fit.train_loss[0] and fit.val_loss < 0.01
    assert fit.samples == 450  # 10% held out
    out = actor(data[:100].select("observation"))
    assert (out["loc"] - data["action"][:100]).square().mean() < 0.01  # the policy in a collector learned
    assert torch.allclose(out["scale"], torch.tensor(-0.5).exp())  # the log-std gets no gradient


def test_each_fit_runs_epochs_of_whole_minibatches_in_one_order(monkeypatch):
    actor = gaussian_actor(3, 2, hidden_sizes=(8,))
    cloning = BehaviourCloning(actor, batch_size=40, epochs=3, validation_ratio=0.1, seed=0)
    cloning.add(demonstrations(100))  # 90 train rows: 2 whole minibatches of 40 per epoch, 10 rows left out
    seen = []
    original = cloning.loss.forward

    def record(td):
        seen.append(td.get("observation").clone())
        return original(td)

    monkeypatch.setattr(cloning.loss, "forward", record)
    cloning.fit()
    assert len(seen) == 3 * 2 + 1  # 3 epochs x 2 batches, then the validation pass
    assert torch.equal(seen[0], seen[2]) and torch.equal(seen[1], seen[3])  # the same order every epoch
    assert seen[-1].shape[0] == 10


def test_noise_perturbs_every_stored_action_and_accumulates():
    cloning = BehaviourCloning(gaussian_actor(3, 2, hidden_sizes=(8,)), seed=0)
    data = demonstrations(20000)
    cloning.add(data)
    cloning.perturb_actions(0.1)
    first = cloning.dataset["action"] - data["action"]
    assert abs(float(first.std()) - 0.1) < 0.003 and bool((first != 0).all())
    cloning.perturb_actions(0.1)
    assert abs(float((cloning.dataset["action"] - data["action"]).std()) - 0.1 * 2 ** 0.5) < 0.004
    with pytest.raises(ValueError, match="std >= 0"):
        cloning.perturb_actions(-1.0)


def test_the_set_grows_and_the_state_round_trips():
    def fresh():
        torch.manual_seed(0)
        actor = gaussian_actor(3, 2, hidden_sizes=(8,))
        return actor, BehaviourCloning(actor, batch_size=50, epochs=2, seed=1)

    actor_a, a = fresh()
    a.add(demonstrations(200))
    a.add(demonstrations(100, seed=1).reshape(10, 10))  # any batch shape, flattened
    assert len(a) == 300
    a.fit()
    state = copy.deepcopy(a.state_dict())  # as a checkpoint holds it (Adam's state_dict shares its tensors)
    actor_b, b = fresh()
    actor_b.load_state_dict(actor_a.state_dict())
    b.load_state_dict(state)
    assert torch.equal(b.dataset["action"], a.dataset["action"])
    b.load_state_dict(a.state_dict())  # in memory: the sets are copies, not one set perturbed twice
    b.perturb_actions(1.0)
    assert not torch.equal(b.dataset["action"], a.dataset["action"])
    b.load_state_dict(state)
    assert a.fit().train_loss == b.fit().train_loss  # same order, same Adam state


def test_cloning_refuses_what_it_cannot_fit():
    cloning = BehaviourCloning(gaussian_actor(3, 2, hidden_sizes=(8,)), batch_size=500)
    with pytest.raises(ValueError, match="no demonstrations"):
        cloning.fit()
    cloning.add(demonstrations(100))
    with pytest.raises(ValueError, match="batch_size=500 exceeds the 90"):
        cloning.fit()
    with pytest.raises(ValueError, match="validation_ratio"):
        BehaviourCloning(gaussian_actor(3, 2), validation_ratio=1.0)


class CountingExpert(TensorDictModule):
    """a = obs[..., :1] * 2, and counts its resets and calls."""

    def __init__(self):
        super().__init__(lambda o: 2 * o[..., :1], in_keys=["observation"], out_keys=["action"])
        self.resets = self.calls = 0

    def forward(self, td, *args, **kwargs):
        self.calls += 1
        return super().forward(td, *args, **kwargs)

    def reset(self):
        self.resets += 1


def test_expert_actions_relabel_every_state_in_chunks():
    expert = CountingExpert()
    obs = torch.randn(7, 5, 3)  # e.g. a collector batch (envs, time)
    actions = expert_actions(expert, obs, chunk_size=8)
    assert actions.shape == (7, 5, 1) and torch.equal(actions, 2 * obs[..., :1])
    assert expert.calls == 5 and expert.resets == 6  # ceil(35 / 8) chunks, each planned afresh; left reset
    with pytest.raises(ValueError, match="chunk_size"):
        expert_actions(expert, obs, chunk_size=0)


def test_a_fit_leaves_no_gradient_on_the_policy():
    """MB-MF's PPO steps the cloned policy next: a gradient left on it would enter PPO's first step in a straight
    run and not in one resumed from a checkpoint (which holds no gradients)."""
    actor = gaussian_actor(3, 2, hidden_sizes=(8,))
    cloning = BehaviourCloning(actor, batch_size=50, epochs=2, seed=0)
    cloning.add(demonstrations(200))
    cloning.fit()
    assert [p.grad for p in actor.parameters()] == [None] * len(list(actor.parameters()))


def test_pairs_with_a_nan_or_inf_are_left_out_of_the_set():
    cloning = BehaviourCloning(gaussian_actor(3, 2, hidden_sizes=(8,)), batch_size=50, epochs=2, seed=0)
    data = demonstrations(200)
    data["observation"][3, 1] = float("nan")
    data["action"][7, 0] = float("inf")
    assert cloning.add(data) == 2 and len(cloning) == 198
    assert torch.isfinite(cloning.dataset["observation"]).all() and torch.isfinite(cloning.dataset["action"]).all()
    assert cloning.add(demonstrations(10)) == 0 and len(cloning) == 208
    assert all(map(math.isfinite, cloning.fit().train_loss))


def test_a_policy_that_goes_nonfinite_in_a_fit_fails_naming_the_phase(monkeypatch):
    from torchrl_mbrl.finite import NonFiniteError

    actor = gaussian_actor(3, 2, hidden_sizes=(8,))
    cloning = BehaviourCloning(actor, batch_size=50, epochs=2, seed=0)
    cloning.add(demonstrations(100))
    step = cloning.optimizer.step

    def diverging_step(*args, **kwargs):  # as an exploding gradient would leave it
        out = step(*args, **kwargs)
        with torch.no_grad():
            next(actor.parameters())[0, 0] = float("nan")
        return out

    monkeypatch.setattr(cloning.optimizer, "step", diverging_step)
    with pytest.raises(NonFiniteError, match="behaviour cloning: policy went non-finite"):
        cloning.fit()
