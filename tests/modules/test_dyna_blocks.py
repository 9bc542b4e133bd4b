"""The Dyna recipes' small modules: rllab's linear feature baseline, persistent OU noise, the log-std reset."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_mbrl.finite import NonFiniteError
from torchrl_mbrl.modules import LinearFeatureBaseline, OrnsteinUhlenbeckNoise, gaussian_actor, reset_log_std


def _paths(n=6, horizon=40, obs_dim=3, seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, horizon, obs_dim, generator=g) * 4  # some entries beyond the clip at 10
    td = TensorDict(observation=obs, step_count=torch.arange(horizon).expand(n, horizon).unsqueeze(-1), batch_size=[n, horizon])
    td["value_target"] = torch.randn(n, horizon, 1, generator=g) + obs[..., :1]
    return td


def rllab_fit(observations: np.ndarray, returns: np.ndarray, reg: float = 1e-5) -> np.ndarray:
    """rllab's LinearFeatureBaseline.fit, path by path, in numpy (the reference)."""
    feats = []
    for o in observations:
        o = np.clip(o, -10, 10)
        al = np.arange(len(o)).reshape(-1, 1) / 100.0
        feats.append(np.concatenate([o, o**2, al, al**2, al**3, np.ones((len(o), 1))], axis=1))
    phi = np.concatenate(feats)
    return np.linalg.lstsq(phi.T @ phi + reg * np.identity(phi.shape[1]), phi.T @ returns.reshape(-1), rcond=None)[0], phi


def test_the_baseline_equals_rllabs_ridge_fit():
    td = _paths()
    baseline = LinearFeatureBaseline(3)
    assert torch.equal(baseline(td.clone())["state_value"], torch.zeros(6, 40, 1))  # unfitted: zero
    baseline.fit(td)
    coefficients, phi = rllab_fit(td["observation"].double().numpy(), td["value_target"].double().numpy())
    np.testing.assert_allclose(baseline.coefficients.numpy(), coefficients, rtol=1e-4, atol=1e-5)
    predicted = baseline(td.clone())["state_value"].reshape(-1).double().numpy()
    np.testing.assert_allclose(predicted, phi @ coefficients, rtol=1e-4, atol=1e-4)


def test_the_baseline_regularises_more_when_the_solve_is_not_finite(monkeypatch):
    td = _paths()
    baseline = LinearFeatureBaseline(3, reg_coeff=1e-5)
    systems, solve = [], torch.linalg.lstsq

    class Failed:  # the first two solves come out NaN, as an ill-conditioned system might
        def __init__(self, solution):
            self.solution = solution

    def flaky(a, b):
        systems.append(a.clone())
        out = solve(a, b).solution
        return Failed(out * float("nan") if len(systems) <= 2 else out)

    monkeypatch.setattr(torch.linalg, "lstsq", flaky)
    baseline.fit(td)
    assert len(systems) == 3 and torch.isfinite(baseline.coefficients).all()
    added = [torch.diagonal(m - systems[0]).mean().item() for m in systems[1:]]  # the ridge grew 10x, then 100x
    assert added == pytest.approx([9e-5, 99e-5], rel=1e-3)
    with pytest.raises(ValueError, match="observations"):
        baseline(TensorDict(observation=torch.zeros(2, 4), step_count=torch.zeros(2, 1), batch_size=[2]))


def test_the_baseline_refuses_nonfinite_rows_before_the_solver_sees_them(monkeypatch):
    solves = []
    monkeypatch.setattr(torch.linalg, "lstsq", lambda *args: solves.append(args))  # MKL asserts on NaN: never called
    baseline = LinearFeatureBaseline(3)
    td = _paths()
    td["observation"][2, 5, 1] = float("nan")  # one imagined step
    with pytest.raises(NonFiniteError, match=r"^LinearFeatureBaseline fit: 1 of 240 rows hold a NaN or inf .* drop the "
                                             r"non-finite rollouts before the fit$"):
        baseline.fit(td)
    td = _paths()
    td["value_target"][0, :3] = float("inf")
    with pytest.raises(NonFiniteError, match="3 of 240 rows"):
        baseline.fit(td)
    phi = baseline.features(td["observation"], td["step_count"]).reshape(2, -1, 10)  # per task, as MB-MPO solves
    with pytest.raises(NonFiniteError, match="3 of 240 rows"):
        LinearFeatureBaseline.solve(phi, td["value_target"].reshape(2, -1, 1))
    assert solves == [] and torch.equal(baseline.coefficients, torch.zeros(10))  # the coefficients stay


def test_ou_noise_persists_across_episodes_unless_reset_on_init():
    torch.manual_seed(0)
    noise = OrnsteinUhlenbeckNoise(2, theta=0.15, sigma=0.3, seed=0)
    step = lambda n, is_init=False: n(TensorDict(action=torch.zeros(2), is_init=torch.tensor([is_init]), batch_size=[]))["action"]  # noqa: E731
    first = [step(noise) for _ in range(30)]
    after_reset = step(noise, is_init=True)  # SLBO's process ignores episode starts
    assert not torch.allclose(after_reset, torch.zeros(2)) and float(after_reset.abs().max()) > 0.3 * 0.5
    # the process: x <- x + theta (mu - x) + sigma N(0, 1), from the module's own stream
    g = torch.Generator().manual_seed(0)
    x = torch.zeros(2)
    for _ in range(30):
        x = x + 0.15 * (0 - x) + 0.3 * torch.randn(2, generator=g)
    torch.testing.assert_close(first[-1], x)
    resetting = OrnsteinUhlenbeckNoise(2, seed=0, reset_on_init=True)
    for _ in range(30):
        step(resetting)
    restarted = step(resetting, is_init=True)
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        torch.randn(2, generator=g)
    torch.testing.assert_close(restarted, 0.3 * torch.randn(2, generator=g))  # from mu = 0 again
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # evaluation: no noise
        assert torch.equal(step(noise), torch.zeros(2))


def test_ou_noise_resumes_its_state_and_stream():
    noise = OrnsteinUhlenbeckNoise(3, seed=1)
    td = lambda: TensorDict(action=torch.zeros(4, 3), batch_size=[4])  # noqa: E731
    for _ in range(5):
        noise(td())
    saved = noise.state_dict()
    expected = noise(td())["action"]
    again = OrnsteinUhlenbeckNoise(3, seed=99)
    again.load_state_dict(saved)
    torch.testing.assert_close(again(td())["action"], expected)


def test_reset_log_std_keeps_the_mean_network():
    actor = gaussian_actor(3, 2, hidden_sizes=(8,), init_log_std=0.0)
    td = TensorDict(observation=torch.randn(5, 3), batch_size=[5])
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.3)
        loc = actor(td.clone())["loc"]
    reset_log_std(actor, -0.5)
    out = actor(td.clone())
    torch.testing.assert_close(out["loc"], loc)
    torch.testing.assert_close(out["scale"], torch.full((5, 2), float(np.exp(-0.5))))
    with pytest.raises(ValueError, match="state-independent"):
        reset_log_std(gaussian_actor(3, 2, squashed=True))
