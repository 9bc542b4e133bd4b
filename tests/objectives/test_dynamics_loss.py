"""Dynamics losses: key handling, per-member rows, NLL/MSE values, SLBO's multi-step unroll by hand."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.objectives import DynamicsLoss, MultiStepDynamicsLoss


def _batch(shape, obs=3, act=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(observation=torch.randn(*shape, obs, generator=g), action=torch.randn(*shape, act, generator=g), batch_size=shape)
    td["next", "observation"] = td["observation"] * 0.5 + td["action"]
    return td


def test_loss_keys_are_remappable():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    loss = DynamicsLoss(model)
    loss.set_keys(observation="obs", next_observation=("next", "obs"))
    td = _batch((2, 16)).rename_key_("observation", "obs")
    td.rename_key_(("next", "observation"), ("next", "obs"))
    assert torch.isfinite(loss(td)["loss_dynamics"])
    with pytest.raises(KeyError, match="'obs'"):
        loss(_batch((2, 16)))


def test_mse_is_the_member_sum_of_mean_squared_errors():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    td = _batch((2, 32))
    out = DynamicsLoss(model)(td)
    mean, _ = model.member_outputs(td["observation"], td["action"])
    target = model.normalized_target(td["observation"], td["next", "observation"])
    torch.testing.assert_close(out["loss_dynamics"], (mean - target).pow(2).mean(dim=(1, 2)).sum())
    assert "loss_logvar_bounds" not in out.keys()


def test_nll_matches_the_gaussian_formula():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,), probabilistic=True)
    td = _batch((2, 32))
    out = DynamicsLoss(model, logvar_bound_coeff=0.5)(td)
    mean, logvar = model.member_outputs(td["observation"], td["action"])
    target = model.normalized_target(td["observation"], td["next", "observation"])
    nll = ((mean - target).pow(2) / logvar.exp() + logvar).mean(dim=(1, 2)).sum()
    torch.testing.assert_close(out["loss_dynamics"], nll)
    bounds = model.net.max_logvar.sum() - model.net.min_logvar.sum()
    torch.testing.assert_close(out["loss_logvar_bounds"], 0.5 * bounds)


def test_each_member_learns_only_from_its_own_rows():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    td = _batch((2, 16))
    DynamicsLoss(model)(td)["loss_dynamics"].backward()
    grads = model.net.layers[0].weight.grad.clone()
    model.zero_grad()
    changed = td.clone()
    changed[1]["next", "observation"] += 5.0  # only member 1's rows change
    DynamicsLoss(model)(changed)["loss_dynamics"].backward()
    torch.testing.assert_close(model.net.layers[0].weight.grad[0], grads[0])
    assert not torch.allclose(model.net.layers[0].weight.grad[1], grads[1])


def test_weight_decay_term():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8, 8), weight_decay=[0.1, 0.0, 1.0])
    out = DynamicsLoss(model)(_batch((2, 8)))
    w = [layer.weight for layer in model.net.layers]
    expected = 0.1 * 0.5 * w[0].pow(2).sum() + 1.0 * 0.5 * w[2].pow(2).sum()
    torch.testing.assert_close(out["loss_weight_decay"], expected)


def test_bad_loss_type():
    with pytest.raises(ValueError, match="unknown loss_type 'l3'"):
        DynamicsLoss(EnsembleWorldModel(3, 1, num_members=1), loss_type="l3")
    with pytest.raises(ValueError, match="probabilistic"):
        DynamicsLoss(EnsembleWorldModel(3, 1, num_members=1), loss_type="nll")


def _linear_model(a: torch.Tensor, b: torch.Tensor) -> EnsembleWorldModel:
    """A single linear member: delta = o A + a B (no hidden layers, identity normalisers)."""
    model = EnsembleWorldModel(2, 1, num_members=1, hidden_sizes=())
    with torch.no_grad():
        model.net.layers[0].weight.copy_(torch.cat([a, b], 0).unsqueeze(0))
        model.net.layers[0].bias.zero_()
    return model


def test_multi_step_loss_equals_a_hand_computed_unroll():
    a = torch.tensor([[0.1, -0.2], [0.3, 0.0]])
    b = torch.tensor([[1.0, 0.5]])
    model = _linear_model(a, b)
    model.target_normalizer.std.copy_(torch.tensor([2.0, 0.5]))  # errors are measured in delta-std units
    model.target_normalizer.mean.zero_()
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(4, 3, 2, generator=g)
    act = torch.randn(4, 3, 1, generator=g)
    nxt = torch.randn(4, 3, 2, generator=g)
    done = torch.zeros(4, 3, 1, dtype=torch.bool)
    done[1, 0] = True  # row 1: only its first step counts
    td = TensorDict(observation=obs, action=act, batch_size=[4, 3])
    td["next", "observation"] = nxt
    td["next", "done"] = done
    out = MultiStepDynamicsLoss(model)(td)

    total, count = 0.0, 0
    for n in range(4):
        state = obs[n, 0]
        for t in range(3):
            delta_normalised = (state - model.input_normalizer.mean[:2]) / model.input_normalizer.std[:2] @ a
            delta_normalised = delta_normalised + (act[n, t] - model.input_normalizer.mean[2:]) / model.input_normalizer.std[2:] @ b
            state = state + delta_normalised * torch.tensor([2.0, 0.5])
            if n == 1 and t > 0:
                continue
            total += torch.linalg.norm((state - nxt[n, t]) / torch.tensor([2.0, 0.5]))
            count += 1
    torch.testing.assert_close(out["loss_dynamics"], total / count)
    assert out["error_per_step"].shape == (3,)


def test_slbo_variant_compares_each_predicted_change_with_the_true_one_in_rms():
    """SLBO's code: the error of step t is delta(o^_t, a_t) - (o_{t+1} - o_t), from the unrolled o^_t, and its
    norm is divided by sqrt(obs_dim)."""
    a = torch.tensor([[0.1, -0.2], [0.3, 0.0]])
    b = torch.tensor([[1.0, 0.5]])
    model = _linear_model(a, b)
    std = torch.tensor([2.0, 0.5])
    model.target_normalizer.std.copy_(std)
    model.target_normalizer.mean.zero_()
    g = torch.Generator().manual_seed(4)
    obs, act, nxt = torch.randn(5, 2, 2, generator=g), torch.randn(5, 2, 1, generator=g), torch.randn(5, 2, 2, generator=g)
    td = TensorDict(observation=obs, action=act, batch_size=[5, 2])
    td["next", "observation"] = nxt
    td["next", "done"] = torch.zeros(5, 2, 1, dtype=torch.bool)
    out = MultiStepDynamicsLoss(model, error="delta", norm="rms")(td)
    total = 0.0
    for n in range(5):
        state = obs[n, 0]
        for t in range(2):
            delta = ((state @ a) + act[n, t] @ b) * std
            total += torch.linalg.norm((delta - (nxt[n, t] - obs[n, t])) / std) / 2**0.5
            state = state + delta
    torch.testing.assert_close(out["loss_dynamics"], total / 10)
    # the first step is the same under both forms; the second differs by the accumulated error
    state_form = MultiStepDynamicsLoss(model)(td)
    torch.testing.assert_close(out["error_per_step"][0] * 2**0.5, state_form["error_per_step"][0])
    with pytest.raises(ValueError, match="error"):
        MultiStepDynamicsLoss(model, error="states")


def test_multi_step_loss_with_one_step_equals_the_norm_of_the_one_step_error():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    td = _batch((6, 1))
    td["next", "done"] = torch.zeros(6, 1, 1, dtype=torch.bool)
    out = MultiStepDynamicsLoss(model)(td)
    mean, _ = model.member_outputs(td["observation"][:, 0], td["action"][:, 0])
    target = model.normalized_target(td["observation"][:, 0], td["next", "observation"][:, 0])
    torch.testing.assert_close(out["loss_dynamics"], (mean - target).norm(dim=-1).mean(-1).sum())


def test_multi_step_gradients_reach_the_model():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    td = _batch((5, 4))
    MultiStepDynamicsLoss(model)(td)["loss_dynamics"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.net.parameters())


def test_a_reward_head_is_fitted_by_the_same_loss():
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(16,), learn_reward=True)
    td = TensorDict(observation=torch.randn(2, 8, 3), action=torch.randn(2, 8, 1), batch_size=[2, 8])
    td["next", "observation"] = td["observation"] + 0.1
    with pytest.raises(KeyError, match="reward"):
        DynamicsLoss(model)(td)
    td["next", "reward"] = td["observation"][..., :1] * 2
    model.fit_normalizers(*(td.get(k).reshape(-1, td.get(k).shape[-1]) for k in ("observation", "action")),
                          td["next", "observation"].reshape(-1, 3), td["next", "reward"].reshape(-1, 1))
    target = model.normalized_target(td["observation"], td["next", "observation"], td["next", "reward"])
    assert target.shape == (2, 8, 4)  # [delta, reward]
    mean, _ = model.member_outputs(td["observation"], td["action"])
    expected = (mean - target).pow(2).mean(dim=(-2, -1)).sum()
    torch.testing.assert_close(DynamicsLoss(model, loss_type="mse")(td)["loss_dynamics"], expected)
    with pytest.raises(ValueError, match="fits the dynamics only"):
        MultiStepDynamicsLoss(model)
