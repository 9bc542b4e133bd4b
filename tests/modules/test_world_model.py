"""EnsembleWorldModel: shapes, propagation semantics, initialisation, bounds, precision, persistence."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.modules import PROPAGATIONS, EnsembleMLP, EnsembleWorldModel

OBS, ACT = 5, 2


def _model(**kw) -> EnsembleWorldModel:
    torch.manual_seed(0)
    kw.setdefault("hidden_sizes", (16, 16))
    return EnsembleWorldModel(OBS, ACT, num_members=kw.pop("num_members", 4), **kw)


def _member_tagged(model: EnsembleWorldModel) -> EnsembleWorldModel:
    """Make member k predict delta = k + 1 on every dimension, whatever the input."""
    with torch.no_grad():
        for layer in model.net.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        head = model.net.layers[-1].bias
        for k in range(model.num_members):
            head[k, 0, :OBS] = k + 1.0
    return model


@pytest.mark.parametrize("propagation", PROPAGATIONS)
@pytest.mark.parametrize("probabilistic", [False, True])
@pytest.mark.parametrize("batch", [(7,), (3, 8), (2, 3, 4)])
def test_predict_shapes(propagation, probabilistic, batch):
    model = _model(probabilistic=probabilistic, propagation=propagation, sample_aleatoric=probabilistic)
    obs, act = torch.randn(*batch, OBS), torch.rand(*batch, ACT)
    nxt = model.predict(obs, act)
    assert nxt.shape == (*batch, OBS) and nxt.dtype == torch.float32 and torch.isfinite(nxt).all()
    td = TensorDict(observation=obs, action=act, batch_size=batch)
    assert model(td)["next", "observation"].shape == (*batch, OBS)


@pytest.mark.parametrize("probabilistic", [False, True])
def test_member_outputs_shapes(probabilistic):
    model = _model(probabilistic=probabilistic)
    mean, logvar = model.member_outputs(torch.randn(4, 9, OBS), torch.rand(4, 9, ACT))  # per-member rows
    assert mean.shape == (4, 9, OBS)
    assert (logvar is None) != probabilistic
    mean, _ = model.member_outputs(torch.randn(9, OBS), torch.rand(9, ACT))  # shared rows
    assert mean.shape == (4, 9, OBS)


def test_members_are_initialised_differently():
    net = EnsembleMLP(5, 8, 3, hidden_sizes=(32,))
    w = net.layers[0].weight
    for i in range(5):
        for j in range(i + 1, 5):
            assert not torch.allclose(w[i], w[j])
    assert torch.all(w.abs() <= 2 / (2 * 8**0.5) + 1e-6)  # truncated at 2 std


def test_expectation_is_the_member_mean():
    model = _member_tagged(_model(num_members=4, propagation="expectation"))
    obs = torch.randn(10, OBS)
    nxt = model.predict(obs, torch.rand(10, ACT))
    torch.testing.assert_close(nxt - obs, torch.full((10, OBS), 2.5))  # mean of 1..4
    model.set_elites([0, 3])
    torch.testing.assert_close(model.predict(obs, torch.rand(10, ACT)) - obs, torch.full((10, OBS), 2.5))
    model.set_elites([1, 2, 3])
    torch.testing.assert_close(model.predict(obs, torch.rand(10, ACT)) - obs, torch.full((10, OBS), 3.0))


def test_fixed_model_uses_the_given_members():
    model = _member_tagged(_model(num_members=4, propagation="fixed_model"))
    members = torch.tensor([[3, 0, 0, 2, 1, 1, 1]])  # unbalanced assignment
    obs = torch.zeros(1, 7, OBS)
    delta = model.predict(obs, torch.rand(1, 7, ACT), members=members)[..., 0]
    torch.testing.assert_close(delta, members.float() + 1)
    default = model.assign_members((6, 8))
    assert default.shape == (6, 8)
    assert all(torch.bincount(row, minlength=4).tolist() == [2, 2, 2, 2] for row in default)  # spread per row


def test_fixed_model_rejects_non_elite_members():
    model = _model(num_members=4, propagation="fixed_model")
    model.set_elites([0, 1])
    with pytest.raises(ValueError, match="elites"):
        model.predict(torch.zeros(2, OBS), torch.zeros(2, ACT), members=torch.tensor([0, 3]))


def test_random_model_reassigns_members_every_step():
    model = _member_tagged(_model(num_members=4, propagation="random_model"))
    obs, act = torch.zeros(400, OBS), torch.zeros(400, ACT)
    first = model.predict(obs, act)[:, 0]
    second = model.predict(obs, act)[:, 0]
    assert set(first.unique().tolist()) == {1.0, 2.0, 3.0, 4.0}
    assert (first != second).float().mean() > 0.5  # ~3/4 of rows change member
    model.set_elites([1, 2])
    assert set(model.predict(obs, act)[:, 0].unique().tolist()) == {2.0, 3.0}


def test_distribution_moment_matches_the_members():
    model = _member_tagged(_model(num_members=4, propagation="distribution"))
    obs = torch.zeros(20000, OBS)
    delta = model.predict(obs, torch.zeros(20000, ACT))
    # members predict 1, 2, 3, 4 (in whitened units = raw here): mean 2.5, variance 1.25
    assert abs(delta.mean().item() - 2.5) < 0.02
    assert abs(delta.var().item() - 1.25) < 0.03


def test_aleatoric_sampling_uses_the_predicted_variance():
    model = _model(num_members=1, probabilistic=True, propagation="expectation")
    obs, act = torch.zeros(20000, OBS), torch.zeros(20000, ACT)
    mean, logvar = model.member_outputs(obs[:1], act[:1])
    assert torch.equal(model.predict(obs, act), model.predict(obs, act))  # means only
    model.sample_aleatoric = True
    delta = model.predict(obs, act) - obs
    torch.testing.assert_close(delta.var(0), logvar[0, 0].exp(), rtol=0.05, atol=1e-4)


def test_mean_std_is_a_members_gaussian_in_raw_units():
    model = _model(num_members=3, probabilistic=True, propagation="fixed_model")
    g = torch.Generator().manual_seed(1)
    obs, act = torch.randn(200, OBS, generator=g), torch.randn(200, ACT, generator=g)
    model.fit_normalizers(obs, act, obs * 3.0 + 2.0)  # whitened targets: std and mean far from 0 and 1
    mean, std = model.mean_std(obs, act, member=2)
    torch.testing.assert_close(mean, model.predict(obs, act, members=torch.full((200,), 2)))
    _, logvar = model.member_outputs(obs, act)
    torch.testing.assert_close(std, (0.5 * logvar[2]).exp() * model.target_normalizer.std)
    # batch dimensions kept, and differentiable in the action (SVG's value gradient)
    act3 = act.reshape(4, 50, ACT).requires_grad_()
    mean3, _ = model.mean_std(obs.reshape(4, 50, OBS), act3, member=2)
    torch.testing.assert_close(mean3.reshape(200, OBS), mean)
    mean3.sum().backward()
    assert act3.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="pass member="):
        model.mean_std(obs, act)
    with pytest.raises(ValueError, match=r"member must be in \[0, 3\), got 3"):
        model.mean_std(obs, act, member=3)
    with pytest.raises(ValueError, match="probabilistic"):
        _model(num_members=1).mean_std(obs, act)


def test_logvar_stays_within_its_bounds():
    model = _model(probabilistic=True, min_logvar=-6.0, max_logvar=0.25)
    with torch.no_grad():
        model.net.layers[-1].weight.mul_(1e3)  # extreme raw outputs
    _, logvar = model.member_outputs(torch.randn(4, 500, OBS) * 100, torch.rand(4, 500, ACT))
    # soft bounds: min + softplus(max - min) exceeds max by softplus(-(max - min)) ~ 2e-3
    assert logvar.min() >= -6.0 and logvar.max() <= 0.25 + 0.01
    assert logvar.min() < -5.0 and logvar.max() > 0.0  # the bounds are reached, not a squashed range


def test_autocast_bfloat16_matches_float32():
    """Precision is the caller's region (ModelEnv's autocast); predictions come back in the input's dtype."""
    model = _model(hidden_sizes=(64, 64))
    obs, act = torch.randn(256, OBS), torch.rand(256, ACT)
    ref = model.predict(obs, act)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model.predict(obs, act)
    assert out.dtype == torch.float32 and not torch.equal(out, ref)
    torch.testing.assert_close(out, ref, rtol=0.05, atol=0.05)


def test_state_dict_round_trip():
    model = _model(probabilistic=True)
    model.fit_normalizers(torch.randn(50, OBS) * 3 + 1, torch.rand(50, ACT), torch.randn(50, OBS))
    model.set_elites([0, 2])
    clone = _model(probabilistic=True)
    torch.manual_seed(1)
    clone.load_state_dict(model.state_dict())
    obs, act = torch.randn(12, OBS), torch.rand(12, ACT)
    torch.testing.assert_close(clone.predict(obs, act), model.predict(obs, act))
    assert clone.elites.tolist() == [0, 2]
    torch.testing.assert_close(clone.input_normalizer.std, model.input_normalizer.std)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="unknown propagation 'ts9'"):
        _model(propagation="ts9")
    with pytest.raises(ValueError, match="unknown activation"):
        _model(activation="gelu9")
    with pytest.raises(ValueError, match="weight_decay"):
        _model(weight_decay=[0.1, 0.2])
    model = _model()
    with pytest.raises(ValueError, match=r"expected observation \(\.\.\., 5\)"):
        model.predict(torch.zeros(3, 4), torch.zeros(3, ACT))
    with pytest.raises(ValueError, match="batch"):
        model.predict(torch.zeros(3, OBS), torch.zeros(2, ACT))
    with pytest.raises(ValueError, match="elites"):
        model.set_elites([0, 9])


def test_round_robin_members_take_the_transposed_layout_and_agree_with_the_generic_grouping():
    """The planners' round-robin assignment runs without the sort / scatter; a permutation of the same rows
    (which takes the generic grouping) gives the same predictions, permuted."""
    model = _model(num_members=4, probabilistic=True, propagation="fixed_model", hidden_sizes=(32, 32))
    model.set_elites([0, 1, 3])
    obs, act = torch.randn(6, 5, OBS), torch.rand(6, 5, ACT)
    members = model.assign_members((6, 5))
    assert members.reshape(-1)[:6].tolist() == [0, 1, 3, 0, 1, 3]
    ref = model.predict(obs, act, members=members)
    perm = torch.randperm(30)
    flat = lambda t: t.reshape(30, -1)[perm]  # noqa: E731
    permuted = model.predict(flat(obs), flat(act), members=members.reshape(30)[perm])
    torch.testing.assert_close(permuted, flat(ref))
    tagged = _member_tagged(model)  # and each row really went through its own member
    delta = tagged.predict(obs, act, members=members) - obs
    torch.testing.assert_close(delta[..., 0], members.float() + 1)
