"""GPS's local models: the mixture prior, the linear-Gaussian fits, the controller module, the noise."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_mbrl.modules import (
    DynamicsPrior, GaussianMixture, LinearGaussianController, LinearGaussianPolicy, NIWPrior, PolicyPrior, SmoothedNoise,
    fit_conditional_gaussian, init_lqr_controller, smooth_noise,
)

DT = torch.float64


def linear_system(generator, n=40, t=6, d=3, a=2, noise=0.0):
    """Trajectories of ``x' = A x + B u + c (+ noise)`` from random states, random actions."""
    A = 0.3 * torch.randn(d, d, generator=generator, dtype=DT) + torch.eye(d, dtype=DT) * 0.5
    B = torch.randn(d, a, generator=generator, dtype=DT)
    c = torch.randn(d, generator=generator, dtype=DT)
    X = torch.zeros(n, t, d, dtype=DT)
    X[:, 0] = torch.randn(n, d, generator=generator, dtype=DT)
    U = torch.randn(n, t, a, generator=generator, dtype=DT)
    for s in range(t - 1):
        X[:, s + 1] = X[:, s] @ A.T + U[:, s] @ B.T + c + noise * torch.randn(n, d, generator=generator, dtype=DT)
    return X, U, torch.cat([A, B], 1), c


def test_the_dynamics_fit_is_exact_on_a_linear_system_without_prior():
    g = torch.Generator().manual_seed(0)
    X, U, F_true, f_true = linear_system(g)
    dyn = DynamicsPrior(strength=0.0, regularization=0.0).fit(X, U)
    for t in range(X.shape[1] - 1):
        assert torch.allclose(dyn.F[t], F_true, atol=1e-8)
        assert torch.allclose(dyn.f[t], f_true, atol=1e-8)
        assert dyn.covariance[t].abs().max() < 1e-8
    assert torch.allclose(dyn.x0_mean, X[:, 0].mean(0))


def test_at_prior_weight_zero_the_fit_is_least_squares_and_its_residual_covariance():
    g = torch.Generator().manual_seed(1)
    X, U, _, _ = linear_system(g, n=200, noise=0.1)
    prior = DynamicsPrior(strength=0.0, regularization=0.0)
    prior.update(X, U)
    dyn = prior.fit(X, U)
    t = 2
    inputs = torch.cat([X[:, t], U[:, t], torch.ones(X.shape[0], 1, dtype=DT)], -1)
    solution = torch.linalg.lstsq(inputs, X[:, t + 1]).solution  # (D + A + 1, D)
    assert torch.allclose(dyn.F[t], solution[:-1].T, atol=1e-9)
    assert torch.allclose(dyn.f[t], solution[-1], atol=1e-9)
    residual = X[:, t + 1] - inputs @ solution
    assert torch.allclose(dyn.covariance[t], residual.T @ residual / X.shape[0], atol=1e-9)


def test_a_strong_prior_pulls_the_fit_to_the_prior_model():
    g = torch.Generator().manual_seed(2)
    X, U, _, _ = linear_system(g, n=30, noise=0.05)
    d, a = 3, 2
    F_prior = torch.randn(d, d + a, generator=g, dtype=DT)
    # the joint Gaussian of (x, u, x') under x' = F_prior [x; u]: unit inputs
    J = torch.cat([torch.eye(d + a, dtype=DT), F_prior], 0)
    joint_cov = J @ J.T + 1e-6 * torch.eye(2 * d + a, dtype=DT)
    points = torch.cat([X[:, 1], U[:, 1], X[:, 2]], -1)
    for strength, close in ((1e-9, False), (1e9, True)):
        prior = NIWPrior(torch.zeros(2 * d + a, dtype=DT), joint_cov * strength, strength, strength)
        F, _, _ = fit_conditional_gaussian(points, prior, d + a)
        assert torch.allclose(F, F_prior, atol=1e-4) == close


def test_the_mixture_recovers_separated_clusters_and_the_prior_reads_their_moments():
    g = torch.Generator().manual_seed(3)
    cov_a = torch.tensor([[1.0, 0.5], [0.5, 1.0]], dtype=DT)
    a = torch.randn(600, 2, generator=g, dtype=DT) @ torch.linalg.cholesky(cov_a).T + torch.tensor([8.0, 0.0], dtype=DT)
    b = 0.5 * torch.randn(300, 2, generator=g, dtype=DT) - torch.tensor([8.0, 0.0], dtype=DT)
    gmm = GaussianMixture(generator=g).fit(torch.cat([a, b]), 2)
    first = int(gmm.mu[:, 0].argmax())
    assert torch.allclose(gmm.mu[first], a.mean(0), atol=1e-6)
    assert torch.allclose(gmm.log_mass.exp()[first], torch.tensor(2 / 3, dtype=DT), atol=1e-6)
    assert torch.allclose(gmm.sigma[first], torch.cov(a.T, correction=0) + 1e-6 * torch.eye(2, dtype=DT), atol=1e-6)
    prior = gmm.prior(a[:50].unsqueeze(0))  # points of one cluster: that cluster's moments, unit pseudo-count
    assert torch.allclose(prior.mu0[0], gmm.mu[first], atol=1e-6)
    assert torch.allclose(prior.phi[0], gmm.sigma[first], atol=1e-5)
    assert prior.m == 1.0 and prior.n0 == pytest.approx((900 - 2 - 2) / 900)
    # an even split of points: the mixture's mean and total covariance
    both = gmm.prior(torch.cat([a[:40], b[:40]]).unsqueeze(0))
    assert torch.allclose(both.mu0[0], gmm.mu.mean(0), atol=1e-4)


def test_em_warm_starts_from_the_previous_clusters():
    g = torch.Generator().manual_seed(4)
    # unequal clusters: from the original's initialisation (a random split, scatter over K) EM separates them
    data = torch.cat([torch.randn(600, 2, generator=g, dtype=DT) + 8, 0.5 * torch.randn(300, 2, generator=g, dtype=DT) - 8])
    warm = GaussianMixture(generator=g).fit(data, 2)
    fitted = warm.mu.clone()
    assert fitted[:, 0].abs().min() > 7
    warm.max_iterations = cold_iterations = 1
    assert torch.allclose(warm.fit(data, 2).mu, fitted, atol=1e-6)  # one EM step from converged clusters
    cold = GaussianMixture(warm_start=False, max_iterations=cold_iterations, generator=g).fit(data, 2)
    assert not torch.allclose(cold.mu.sort(0).values, fitted.sort(0).values, atol=1e-3)  # a random start is not there yet
    assert warm.fit(data, 3).num_clusters == 3  # a new cluster count starts afresh
    with pytest.raises(ValueError, match="data must be"):
        warm.fit(data[0], 2)


def test_the_dynamics_prior_keeps_one_fewer_trajectory_than_max_samples_and_checkpoints():
    g = torch.Generator().manual_seed(5)
    prior = DynamicsPrior(max_samples=4, min_samples_per_cluster=5, generator=g)
    for _ in range(3):
        X, U, _, _ = linear_system(g, n=2)
        prior.update(X, U)
    assert prior.X.shape[0] == 3  # the original's window: max_samples - 1
    restored = DynamicsPrior(max_samples=4, min_samples_per_cluster=5)
    restored.load_state_dict(prior.state_dict())
    a, b = prior.fit(X, U), restored.fit(X, U)
    assert torch.equal(a.F, b.F) and torch.equal(a.x0_covariance, b.x0_covariance)


def test_the_policy_linearisation_recovers_a_linear_policy():
    g = torch.Generator().manual_seed(6)
    X = torch.randn(20, 5, 3, generator=g, dtype=DT)
    K, k = torch.randn(2, 3, generator=g, dtype=DT), torch.randn(2, generator=g, dtype=DT)
    mean = X @ K.T + k
    cov = torch.diag(torch.tensor([0.3, 0.2], dtype=DT))
    lin = PolicyPrior(strength=0.0).fit(X, mean, cov)
    assert torch.allclose(lin.K, K.expand(5, 2, 3), atol=1e-6)
    assert torch.allclose(lin.k, k.expand(5, 2), atol=1e-6)
    assert torch.allclose(lin.covariance, cov.expand(5, 2, 2), atol=1e-6)  # a deterministic fit: the policy's own noise
    lin_prior = PolicyPrior(min_samples_per_cluster=20, generator=g).fit(X, mean, cov)
    assert torch.allclose(lin_prior.K, K.expand(5, 2, 3), atol=1e-3)  # the prior holds the same linear law


def test_the_controller_acts_with_its_mean_plus_chol_noise_and_reloads_in_place():
    g = torch.Generator().manual_seed(7)
    T, A, D = 4, 2, 3
    cov = torch.tensor([[2.0, 0.3], [0.3, 1.0]], dtype=DT).expand(T, A, A)
    ctrl = LinearGaussianController(torch.randn(T, A, D, generator=g, dtype=DT), torch.randn(T, A, generator=g, dtype=DT), cov)
    policy = LinearGaussianPolicy(ctrl)
    obs, noise = torch.randn(5, D, generator=g), torch.randn(5, A, generator=g)
    td = TensorDict(observation=obs, step_count=torch.tensor([[0], [1], [2], [3], [3]]), noise=noise, batch_size=[5])
    action = policy(td.clone())["action"]
    t = td["step_count"].squeeze(-1)
    expected = (ctrl.K[t] @ obs.double().unsqueeze(-1)).squeeze(-1) + ctrl.k[t] + (ctrl.chol[t] @ noise.double().unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(action.double(), expected, atol=1e-6)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.allclose(policy(td.clone())["action"].double(), ctrl.mean(obs.double().unsqueeze(-2).expand(5, T, D))[torch.arange(5), t], atol=1e-6)
    policy.load(LinearGaussianController(ctrl.K * 0, ctrl.k * 0, cov))
    assert torch.allclose(policy(td.clone())["action"].double(), (ctrl.chol[t] @ noise.double().unsqueeze(-1)).squeeze(-1), atol=1e-6)
    with pytest.raises(IndexError, match="past the controller's horizon"):
        policy(td.clone().set("step_count", torch.full((5, 1), T)))


def test_smoothed_noise_matches_scipys_filter_and_has_unit_variance():
    ndimage = pytest.importorskip("scipy.ndimage")
    g = torch.Generator().manual_seed(8)
    raw = torch.randn(30, 2, generator=g, dtype=DT)
    ours = smooth_noise(raw, 2.0, renormalize=False)
    theirs = torch.from_numpy(ndimage.gaussian_filter1d(raw.numpy(), 2.0, axis=0))
    assert torch.allclose(ours, theirs, atol=1e-12)
    assert torch.allclose(smooth_noise(raw, 2.0).var(0, unbiased=False), torch.ones(2, dtype=DT))


def test_the_noise_module_draws_one_sequence_per_episode_and_replays_from_its_state():
    module = SmoothedNoise(10, 2, generator=torch.Generator().manual_seed(0))

    def step(t, init):
        return module(TensorDict(step_count=torch.tensor([t]), is_init=torch.tensor([init])))["noise"]

    first = torch.stack([step(t, t == 0) for t in range(10)])
    state = module.state_dict()
    second = torch.stack([step(t, t == 0) for t in range(10)])
    assert not torch.allclose(first, second)  # a new episode, a new sequence
    assert torch.allclose(first.var(0, unbiased=False), torch.ones(2), atol=1e-5)
    module.load_state_dict(state)
    replay = torch.stack([step(t, t == 0) for t in range(10)])
    assert torch.equal(replay, second)


def test_the_initial_lqr_controller_holds_the_initial_state_on_its_guessed_model():
    x0 = torch.tensor([1.0, 0.0, 0.0], dtype=DT)  # Pendulum: cos, sin, velocity
    T, dt = 100, 0.05
    ctrl = init_lqr_controller(x0, 1, T, dt=dt)
    assert torch.allclose(ctrl.covariance[-1], torch.tensor([[1.0 / 50.0]], dtype=DT))  # init_var / final_weight
    assert torch.allclose(ctrl.covariance[0], ctrl.covariance[1], rtol=1e-3)  # stationary far from the end
    x = torch.tensor([0.5, 0.3, 0.0], dtype=DT)  # displaced: on the guessed double integrator it returns to x0
    for t in range(T - 1):
        u = ctrl.K[t] @ x + ctrl.k[t]
        x = torch.stack([x[0] + dt * x[1] + dt ** 2 * u[0], x[1] + dt * u[0], torch.zeros((), dtype=DT)])
    assert abs(float(x[0]) - 1.0) < abs(0.5 - 1.0) / 2
    with pytest.raises(ValueError, match="at least 2"):
        init_lqr_controller(torch.zeros(3, dtype=DT), 2, T)
    assert math.isfinite(float(ctrl.K.abs().max()))


def _pendulum_samples(n=4, horizon=50, seed=0):
    """``n`` Pendulum trajectories of random actions (reliability probe 34's data)."""
    from torchrl_mbrl.suite import ground_truth_dynamics

    g = torch.Generator().manual_seed(seed)
    model = ground_truth_dynamics("Pendulum")
    angle = 6 * torch.rand(n, generator=g, dtype=DT) - 3
    x = torch.stack([angle.cos(), angle.sin(), torch.zeros(n, dtype=DT)], -1)
    U = 2 * torch.rand(n, horizon, 1, generator=g, dtype=DT) - 1
    states = [x]
    for t in range(horizon - 1):
        states.append(model.predict(states[-1], U[:, t]).to(DT))
    return torch.stack(states, 1), U


@pytest.mark.parametrize("which, value", [("X", float("nan")), ("U", float("inf"))])
def test_the_dynamics_prior_refuses_a_non_finite_sample_naming_it(which, value):
    X, U = _pendulum_samples()
    (X if which == "X" else U)[2, 17, 0] = value
    prior = DynamicsPrior(min_samples_per_cluster=20, generator=torch.Generator().manual_seed(0))
    message = rf"DynamicsPrior.update: 1 of 4 samples hold NaN or inf \(samples 2; first {which}\[2, 17, 0\] = {value}\)"
    with pytest.raises(ValueError, match=message):
        prior.update(X, U)
    assert prior.X is None  # the window is left as it was
    with pytest.raises(ValueError, match=r"DynamicsPrior.fit: 1 of 4 samples"):
        prior.fit(X, U)
    with pytest.raises(ValueError, match=r"GaussianMixture.fit: 1 of 200 samples"):
        GaussianMixture().fit(torch.cat([X, U], -1).flatten(0, 1), 2)


def test_the_policy_prior_refuses_a_non_finite_policy_mean():
    X, U = _pendulum_samples()
    U[1, 3, 0] = float("nan")
    with pytest.raises(ValueError, match=r"PolicyPrior.fit: 1 of 4 samples hold NaN or inf \(samples 1; first policy_mean"):
        PolicyPrior(min_samples_per_cluster=20).fit(X, U, torch.eye(1, dtype=DT))


def test_a_degenerate_fit_names_what_to_change():
    X, U = _pendulum_samples()
    gmm = GaussianMixture(regularization=0.0, generator=torch.Generator().manual_seed(0))
    points = torch.cat([X, X], -1).flatten(0, 1)  # a repeated coordinate: every covariance is singular
    with pytest.raises(torch.linalg.LinAlgError, match=r"cluster covariance is not positive definite at .*regularization \(now 0\)"):
        gmm.fit(points, 2)
    held = torch.zeros_like(U)  # an action that never varies: no regression on it without a regularization
    steps = torch.cat([X[:, :-1], held[:, :-1], X[:, 1:]], -1).transpose(0, 1)
    with pytest.raises(torch.linalg.LinAlgError, match="the inputs' covariance is singular at 0, 1, 2, .*add a regularization"):
        fit_conditional_gaussian(steps, NIWPrior.none(steps), 4)
    bad = LinearGaussianController(torch.zeros(3, 1, 2, dtype=DT), torch.zeros(3, 1, dtype=DT),
                                   torch.tensor([1.0, -1.0, 1.0], dtype=DT).reshape(3, 1, 1))
    with pytest.raises(torch.linalg.LinAlgError, match=r"action covariance \(by time step\) is not positive definite at 1"):
        bad.chol


def test_the_prior_is_the_mixtures_moments_without_a_per_cluster_outer_product():
    # the mixture's covariance sum_k w_k (sigma_k + mu_k (mu_k - mu)') for each step's points, and no
    # intermediate of (steps, clusters, D, D): 94 GB at Humanoid-ET's sizes (reliability probe: GPS on Humanoid-ET)
    g = torch.Generator().manual_seed(0)
    gmm = GaussianMixture(generator=g).fit(torch.randn(400, 30, generator=g, dtype=DT) * torch.arange(1, 31, dtype=DT), 4)
    points = torch.randn(6, 8, 30, generator=g, dtype=DT) + torch.arange(6, dtype=DT)[:, None, None]

    class Largest(torch.overrides.TorchFunctionMode):
        numel = 0

        def __torch_function__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            if torch.is_tensor(out):
                Largest.numel = max(Largest.numel, out.numel())
            return out

    with Largest():
        prior = gmm.prior(points)
    steps, n, d = points.shape
    assert Largest.numel < steps * gmm.num_clusters * d * d  # at most (steps, N, K) and (K, D, steps * N)
    log_obs = gmm._log_densities(points)
    weights = (log_obs - torch.logsumexp(log_obs, -1, keepdim=True)).exp().mean(-2)  # (steps, K)
    mu = weights @ gmm.mu
    spread = gmm.mu.unsqueeze(-1) * (gmm.mu - mu.unsqueeze(-2)).unsqueeze(-2)
    expected = ((gmm.sigma + spread) * weights[..., None, None]).sum(-3)
    torch.testing.assert_close(prior.mu0, mu)
    torch.testing.assert_close(prior.phi, expected)
