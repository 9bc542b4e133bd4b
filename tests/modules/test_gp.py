"""SparseGP and SparseGPWorldModel: the variational bound, the posterior, moment matching against Monte Carlo, the
hyperparameter curb, the world model's fitting protocol."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.modules import SparseGP, SparseGPWorldModel, kmeans

F64 = torch.float64


def _data(n=120, d=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g, dtype=F64)
    y = torch.stack([torch.sin(x[:, 0]) + 0.3 * x[:, 1] * x[:, 2], torch.cos(x[:, 1]) * x[:, 0]], -1)
    return x, y + 0.05 * torch.randn(n, 2, generator=g, dtype=F64)


@pytest.fixture(scope="module")
def fitted():
    x, y = _data()
    gp = SparseGP(3, 2, num_inducing=30)
    gp.fit(x, y, iterations=150, generator=torch.Generator().manual_seed(0))
    return gp


def test_the_bound_is_below_the_exact_marginal_likelihood_and_equal_with_the_data_as_inducing_inputs():
    x, y = _data(n=80)
    gp = SparseGP(3, 2, num_inducing=20, jitter=1e-10)
    gp.initialize(x, y, generator=torch.Generator().manual_seed(0))
    for scale in (1.0, 0.3, 3.0):  # whatever the hyperparameters
        with torch.no_grad():
            gp.log_lengthscale.add_(torch.tensor(scale).log())
        assert gp.elbo(x, y) < gp.log_marginal_likelihood(x, y)
    gp.set_inducing(x)
    torch.testing.assert_close(gp.elbo(x, y), gp.log_marginal_likelihood(x, y), rtol=1e-7, atol=1e-5)


def test_with_the_data_as_inducing_inputs_the_posterior_is_the_exact_gps():
    x, y = _data(n=60)
    gp = SparseGP(3, 2, num_inducing=60, jitter=1e-10)
    gp.initialize(x, y, generator=torch.Generator().manual_seed(0))
    gp.set_inducing(x)
    gp.update_posterior(x, y)
    test = torch.randn(7, 3, generator=torch.Generator().manual_seed(5), dtype=F64)
    kxx = gp.kernel(x, x) + gp.noise * torch.eye(60, dtype=F64)
    ks = gp.kernel(test, x)
    mean, var = gp.predict(test)
    torch.testing.assert_close(mean, ks @ torch.linalg.solve(kxx, y), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(var[:, 0], gp.signal_variance - (ks @ torch.linalg.solve(kxx, ks.T)).diagonal(),
                               rtol=1e-5, atol=1e-7)


def _gaussian(scale, seed=3):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(3, 3, generator=g, dtype=F64)
    return torch.tensor([0.3, -0.2, 0.5], dtype=F64), scale * (a @ a.T / 3 + 0.1 * torch.eye(3, dtype=F64))


@pytest.mark.parametrize("scale", [0.01, 0.5])
def test_moment_matching_matches_monte_carlo(fitted, scale):
    """The exact moments of the GP's prediction at a Gaussian input against 1e5 samples of x and of f(x)."""
    mean, cov = _gaussian(scale)
    with torch.no_grad():
        m, s, cross = fitted.moment_match(mean, cov)
        g = torch.Generator().manual_seed(1)
        x = mean + torch.randn(100_000, 3, generator=g, dtype=F64) @ torch.linalg.cholesky(cov).T
        f_mean, f_var = fitted.predict(x)
        f = f_mean + f_var.sqrt() * torch.randn(f_mean.shape, generator=g, dtype=F64)
    mc_cov = torch.cov(f.T)
    mc_cross = (x - x.mean(0)).T @ (f - f.mean(0)) / (len(f) - 1)
    stderr = f.std(0) / len(f) ** 0.5
    assert ((m - f.mean(0)).abs() <= 4 * stderr).all(), (m, f.mean(0))
    assert (s - mc_cov).abs().max() <= 0.05 * mc_cov.abs().max(), (s, mc_cov)
    assert (cross - mc_cross).abs().max() <= 0.05 * mc_cross.abs().max(), (cross, mc_cross)


def test_the_conditional_variance_leaves_out_the_inducing_outputs_uncertainty(fitted):
    mean, cov = _gaussian(0.5)
    _, posterior, _ = fitted.moment_match(mean, cov)
    _, conditional, _ = fitted.moment_match(mean, cov, variance="conditional")
    off = ~torch.eye(2, dtype=torch.bool)
    torch.testing.assert_close(conditional[off], posterior[off])
    assert (conditional.diagonal() < posterior.diagonal()).all()
    with pytest.raises(ValueError, match="unknown variance 'exact'; valid: posterior, conditional"):
        fitted.moment_match(mean, cov, variance="exact")


def test_the_curb_bounds_the_signal_to_noise_ratio_on_noiseless_data():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(150, 2, generator=g, dtype=F64) * 2 - 1
    y = (x[:, :1] * 0.5 + 0.1 * x[:, 1:] ** 2)  # smooth and noiseless, as a simulator's deltas
    snr = {}
    for curb in (False, True):
        gp = SparseGP(2, 1, num_inducing=30, min_noise=1e-10)
        gp.fit(x, y, iterations=300, curb=curb, generator=torch.Generator().manual_seed(0))
        snr[curb] = float((gp.signal_variance / gp.noise).sqrt().detach())
    assert snr[False] > 1e5 and snr[True] < 2000, snr  # a soft wall: the 30th power passes 500 a little


def test_the_curb_leaves_an_input_that_never_varies_alone():
    """A column constant in the data (Reacher's fingertip z, the target within an episode) keeps its lengthscale:
    curbed against a zero std it would be driven to nothing, and every prediction with it."""
    g = torch.Generator().manual_seed(0)
    x = torch.cat([torch.rand(100, 2, generator=g, dtype=F64) * 2 - 1, torch.zeros(100, 1, dtype=F64)], -1)
    y = torch.sin(x[:, :1]) + 0.01 * torch.randn(100, 1, generator=g, dtype=F64)
    gp = SparseGP(3, 1, num_inducing=20)
    gp.fit(x, y, iterations=100, curb=True, generator=torch.Generator().manual_seed(0))
    assert gp.lengthscale[2].item() == pytest.approx(1.0)  # no gradient reaches it, and no penalty
    mean, _ = gp.predict(torch.tensor([[0.5, 0.0, 0.3]], dtype=F64))  # off the constant value: still a prediction
    assert mean.item() == pytest.approx(float(torch.sin(torch.tensor(0.5))), abs=0.1)


def test_kmeans_finds_separated_clusters():
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]], dtype=F64)
    x = (centres.repeat_interleave(50, 0) + 0.1 * torch.randn(150, 2, generator=g, dtype=F64))
    found = kmeans(x, 3, generator=torch.Generator().manual_seed(1))
    assert torch.cdist(found, centres).min(1).values.max() < 0.1
    with pytest.raises(ValueError, match="need 1 <= k <= 150 rows, got k=151"):
        kmeans(x, 151)


def test_the_world_model_pads_its_first_inducing_inputs_then_warm_starts():
    g = torch.Generator().manual_seed(0)
    data = TensorDict(observation=torch.randn(40, 2, generator=g), action=torch.rand(40, 1, generator=g) * 2 - 1,
                      batch_size=[40])
    data["next", "observation"] = data["observation"] + 0.1 * data["action"] + 0.05 * data["observation"].sin()
    model = SparseGPWorldModel(2, 1, num_inducing=50)
    model.fit(data, iterations=1)
    inducing = model.gp.inducing.detach()
    assert inducing.shape == (50, 3)  # fewer points than inducing inputs: the data, then N(0, 1) rows
    torch.testing.assert_close(inducing[:40].float(), torch.cat([data["observation"], data["action"]], -1), rtol=0, atol=0.5)
    model.fit(data, iterations=100)
    hyper = model.gp.log_lengthscale.detach().clone()
    model.fit(data, iterations=1)  # warm: from the last fit's values, not GPflow's defaults again
    assert (model.gp.log_lengthscale.detach() - hyper).abs().max() < 0.5 and hyper.abs().max() > 0.1
    out = model(data[:5].exclude("next"))
    assert out["next", "observation"].dtype == torch.float32
    torch.testing.assert_close(out["next", "observation"], data["next", "observation"][:5], rtol=0, atol=0.02)
    with pytest.raises(ValueError, match=r"expected observation \(\.\.\., 2\) and action \(\.\.\., 1\)"):
        model.predict(torch.zeros(3, 3), torch.zeros(3, 1))


def _pendulum_transitions(n=200, seed=0) -> TensorDict:
    """``n`` transitions of Pendulum's true dynamics from random states and actions (reliability probe 33's data)."""
    from torchrl_mbrl.suite import ground_truth_dynamics

    g = torch.Generator().manual_seed(seed)
    angle, speed = 6 * torch.rand(n, generator=g) - 3, 4 * torch.rand(n, generator=g) - 2
    obs = torch.stack([angle.cos(), angle.sin(), speed], -1).to(F64)
    act = (2 * torch.rand(n, 1, generator=g) - 1).to(F64)
    data = TensorDict(observation=obs, action=act, batch_size=[n])
    data["next", "observation"] = ground_truth_dynamics("Pendulum").predict(obs, act).to(F64)
    return data


@pytest.mark.parametrize("key, value", [(("next", "observation"), float("nan")), ("observation", float("inf")),
                                        ("action", float("-inf"))])
def test_the_world_model_leaves_out_a_non_finite_transition(key, value, caplog):
    data = _pendulum_transitions()
    clean = SparseGPWorldModel(3, 1, num_inducing=20, curb=True)
    clean.fit(data.clone()[torch.arange(200) != 57], iterations=30, generator=torch.Generator().manual_seed(0))
    data[key][57, 0] = value
    model = SparseGPWorldModel(3, 1, num_inducing=20, curb=True)
    model.fit(data, iterations=30, generator=torch.Generator().manual_seed(0))
    prediction = model(data[:5].clone())["next", "observation"]
    assert torch.isfinite(prediction).all()
    assert model.dropped_rows == 1 and "dropped 1 of 200 transitions holding NaN or inf (rows 57)" in caplog.text
    # the same fit as without the row
    torch.testing.assert_close(prediction, clean(data[:5].clone())["next", "observation"])


def test_the_gp_refuses_non_finite_rows_naming_them():
    x, y = _data()
    y[3, 1], x[10, 0] = float("nan"), float("inf")
    with pytest.raises(ValueError, match=r"2 of 120 rows hold NaN or inf \(rows 3, 10\)"):
        SparseGP(3, 2, num_inducing=10).fit(x, y, iterations=5)


def test_a_kernel_matrix_without_jitter_fails_naming_jitter():
    # duplicate inducing inputs make K(Z, Z) singular: only the jitter keeps it factorable
    x, y = _data(n=40)
    gp = SparseGP(3, 2, num_inducing=10, jitter=0.0)
    gp.initialize(x, y, generator=torch.Generator().manual_seed(0))
    gp.set_inducing(torch.cat([x[:5], x[:5]]))
    with pytest.raises(torch.linalg.LinAlgError, match=r"K\(Z, Z\).*not positive definite.*jitter=0 is too small"):
        gp.fit(x, y, iterations=5, initialize=False)
    gp.jitter = 1e-6
    gp.fit(x, y, iterations=5, initialize=False)  # the same inducing inputs with the default jitter
    assert torch.isfinite(gp.predict(x[:3])[0]).all()
