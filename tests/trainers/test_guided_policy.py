"""GPS's S-step: the precision-weighted loss, the original's weight normalisation, the variance update."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.modules import GuidedPolicyActor, GuidedPolicyNetwork
from torchrl_mbrl.objectives import GuidedPolicyLoss
from torchrl_mbrl.trainers import GuidedPolicyTrainer


def test_the_loss_is_half_the_squared_error_with_identity_precision_and_weighs_by_precision():
    policy = torch.nn.Linear(3, 2)
    loss = GuidedPolicyLoss(policy)
    obs, target = torch.randn(8, 3), torch.randn(8, 2)
    td = TensorDict(observation=obs, target_action=target, target_precision=torch.eye(2).expand(8, 2, 2), batch_size=[8])
    diff = target - policy(obs)
    assert torch.allclose(loss(td)["loss_policy"], 0.5 * diff.pow(2).sum(-1).mean())
    assert torch.allclose(loss(td)["loss_policy"], torch.nn.functional.mse_loss(policy(obs), target))  # A / 2 = 1
    precision = torch.diag(torch.tensor([4.0, 0.0])).expand(8, 2, 2)  # only the first action counts, fourfold
    td["target_precision"] = precision
    assert torch.allclose(loss(td)["loss_policy"], 2.0 * diff[:, 0].pow(2).mean())
    with pytest.raises(ValueError, match="target_precision"):
        loss(td.set("target_precision", torch.ones(8, 3, 3)))


def test_the_weights_are_normalised_as_the_original():
    weights = torch.tensor([0.001, 0.5, 1.0, 1.0, 2.0, 9.0], dtype=torch.float64)
    ours = GuidedPolicyTrainer.robust_weights(weights)
    w = weights.numpy() * (weights.numel() / weights.sum().item())
    mn = np.median(w[(w > 1e-2).nonzero()])
    expected = np.minimum(w, 2 * mn) / mn
    assert np.allclose(ours.numpy(), expected)


def test_the_s_step_fits_the_targets_and_sets_the_variance_from_the_precisions():
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    network = GuidedPolicyNetwork(2, 1, hidden_sizes=(40,))
    trainer = GuidedPolicyTrainer(network, iterations=1500, weight_decay=0.0, seed=0)
    obs = 3.0 * torch.randn(400, 2, generator=g) + 5.0
    target = (obs[:, :1] - obs[:, 1:]) / 3.0  # a linear law of the whitened inputs
    precision = torch.full((400, 1, 1), 4.0)
    losses = trainer.fit(obs, target, precision)
    assert np.mean(losses[-100:]) < 0.05 * np.mean(losses[:100])
    assert torch.allclose(network.variance, torch.tensor([0.25]))  # 1 / diag(mean precision)
    scale, shift = network.scale.clone(), network.shift.clone()
    assert torch.allclose(shift, obs.mean(0), atol=1e-5)
    trainer.fit(obs + 10.0, target, precision)
    assert torch.equal(network.scale, scale) and torch.equal(network.shift, shift)  # whitening fixed at the first fit


def test_the_actor_adds_the_policy_noise_except_when_deterministic():
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    network = GuidedPolicyNetwork(3, 2)
    network.variance.copy_(torch.tensor([4.0, 1.0]))
    actor = GuidedPolicyActor(network)
    td = TensorDict(observation=torch.randn(5, 3), noise=torch.ones(5, 2), batch_size=[5])
    mean = network(td["observation"])
    assert torch.allclose(actor(td.clone())["action"], mean + torch.tensor([2.0, 1.0]))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.allclose(actor(td.clone())["action"], mean)
    assert torch.allclose(actor(td.exclude("noise"))["action"], mean)
