"""Time-varying linear-Gaussian controllers and dynamics (guided policy search's local models).

- :class:`LinearGaussianController`: ``u_t ~ N(K_t x_t + k_t, S_t)``, the tensors alone (for the math of
  :mod:`torchrl_mbrl.planners.kl_lqr`); :class:`LinearGaussianPolicy` acts with one as a TensorDictModule.
- :class:`LinearGaussianDynamics`: ``x_{t+1} ~ N(F_t [x_t; u_t] + f_t, W_t)`` and the initial-state law.
- :func:`fit_conditional_gaussian`: the MAP joint Gaussian of a set of points under an NIW prior, conditioned
  into a linear-Gaussian map (the per-step fit of both the dynamics and the policy linearisation).
- :class:`DynamicsPrior` / :class:`PolicyPrior`: GPS's mixture priors over ``(x, u, x')`` and ``(x, pi(x))``.
- :class:`SmoothedNoise`: GPS's exploration noise, temporally smoothed per episode and indexed by step.
- :func:`init_lqr_controller`: GPS's initial controller, an LQR that holds the initial position.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_mbrl.modules.gmm import GaussianMixture, NIWPrior, checked_cholesky, require_finite_samples

__all__ = [
    "DynamicsPrior", "LinearGaussianController", "LinearGaussianDynamics", "LinearGaussianPolicy", "PolicyPrior",
    "SmoothedNoise", "fit_conditional_gaussian", "init_lqr_controller", "smooth_noise", "symmetrize",
]


def symmetrize(x: torch.Tensor) -> torch.Tensor:
    """``(x + x') / 2`` over the last two dimensions (round-off leaves products of covariances slightly asymmetric)."""
    return 0.5 * (x + x.transpose(-1, -2))


@dataclass
class LinearGaussianController:
    """``u_t ~ N(K_t x_t + k_t, covariance_t)``: ``K (T, A, D)``, ``k (T, A)``, ``covariance (T, A, A)``."""

    K: torch.Tensor
    k: torch.Tensor
    covariance: torch.Tensor

    def __post_init__(self):
        t, a, d = self.K.shape
        if self.k.shape != (t, a) or self.covariance.shape != (t, a, a):
            raise ValueError(f"K {tuple(self.K.shape)} needs k ({t}, {a}) and covariance ({t}, {a}, {a}), got "
                             f"{tuple(self.k.shape)} and {tuple(self.covariance.shape)}")

    @property
    def horizon(self) -> int:
        return self.K.shape[0]

    @property
    def chol(self) -> torch.Tensor:
        """Lower Cholesky factors of the covariances."""
        return checked_cholesky(self.covariance, "the controller's action covariance (by time step)",
                                "the local fits it came from are degenerate (check the samples and the priors)")

    @property
    def precision(self) -> torch.Tensor:
        return torch.cholesky_inverse(self.chol)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """``K_t x_t + k_t`` for states ``x (..., T, D)``."""
        return (self.K @ x.unsqueeze(-1)).squeeze(-1) + self.k

    def state_dict(self) -> dict:
        return {"K": self.K, "k": self.k, "covariance": self.covariance}

    def load_state_dict(self, state: dict) -> None:
        self.K, self.k, self.covariance = state["K"], state["k"], state["covariance"]


@dataclass
class LinearGaussianDynamics:
    """``x_{t+1} ~ N(F_t [x_t; u_t] + f_t, covariance_t)`` for ``t < T - 1`` (``F (T, D, D + A)``, ``f (T, D)``,
    ``covariance (T, D, D)``; the last step's entries are unused), from ``x_0 ~ N(x0_mean, x0_covariance)``."""

    F: torch.Tensor
    f: torch.Tensor
    covariance: torch.Tensor
    x0_mean: torch.Tensor
    x0_covariance: torch.Tensor

    def state_dict(self) -> dict:
        return dict(self.__dict__)

    def load_state_dict(self, state: dict) -> None:
        self.__dict__.update(state)


def fit_conditional_gaussian(points: torch.Tensor, prior: NIWPrior, input_dim: int, regularization: torch.Tensor | None = None
                             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The MAP Gaussian of ``points (..., N, D)`` (equal weights) under ``prior``, conditioned on its first
    ``input_dim`` coordinates: ``y ~ N(F x + f, S)``.

    ``regularization (D, D)`` is added to the joint covariance before conditioning (GPS: ``1e-6`` on the
    inputs). With a zero prior (``m = n0 = 0``, ``phi = 0``) this is the least-squares fit.

    Returns:
        ``F (..., D - input_dim, input_dim)``, ``f (..., D - input_dim)``, ``S (..., D - input_dim, D - input_dim)``.
    """
    n = points.shape[-2]
    mean = points.mean(-2)
    diff = points - mean.unsqueeze(-2)
    empirical = symmetrize(diff.transpose(-1, -2) @ diff / n)
    offset = (mean - prior.mu0).unsqueeze(-1)
    sigma = (n * empirical + prior.phi + (n * prior.m) / (n + prior.m) * (offset @ offset.transpose(-1, -2))) / (n + prior.n0)
    sigma = symmetrize(sigma)
    if regularization is not None:
        sigma = sigma + regularization
    i = input_dim
    solution, info = torch.linalg.solve_ex(sigma[..., :i, :i], sigma[..., :i, i:])
    if bool(info.any()):
        failed = info.flatten().nonzero().squeeze(-1).tolist()
        raise torch.linalg.LinAlgError(
            f"the inputs' covariance is singular at {', '.join(map(str, failed[:8]))}{', ...' if len(failed) > 8 else ''} "
            "(of the batch; time steps in GPS's fits): too few distinct points for its size; add a regularization to "
            "its diagonal (GPS: 1e-6) or a prior")
    F = solution.transpose(-1, -2)
    f = mean[..., i:] - (F @ mean[..., :i].unsqueeze(-1)).squeeze(-1)
    S = symmetrize(sigma[..., i:, i:] - F @ sigma[..., :i, :i] @ F.transpose(-1, -2))
    return F, f, S


def _num_clusters(points: int, max_clusters: int, min_samples_per_cluster: int) -> int:
    return int(max(2, min(max_clusters, math.floor(points / min_samples_per_cluster))))


class DynamicsPrior:
    """GPS's dynamics prior (``DynamicsPriorGMM``) and the per-step fit with it (``DynamicsLRPrior``).

    :meth:`update` adds trajectories ``X (N, T, D)``, ``U (N, T, A)`` to a window of the latest ones (the
    original keeps ``max_samples - 1`` of them) and refits a mixture over their ``(x_t, u_t, x_{t+1})``;
    :meth:`fit` then fits every step's linear-Gaussian dynamics from the latest trajectories with the
    mixture's prior for that step's points.

    Args:
        max_clusters / min_samples_per_cluster: the mixture has ``clamp(points // min_samples, 2, max_clusters)``
            clusters.
        max_samples: trajectories kept (``max_samples - 1``, as the original's trimming does).
        strength: the prior's pseudo-counts multiplier (0: no prior).
        regularization: added to the input block of every step's joint covariance.
        initial_state_variance: floor of the initial state's variance.
        generator: the mixture's initial assignments.
    """

    def __init__(self, *, max_clusters: int = 20, min_samples_per_cluster: int = 40, max_samples: int = 20,
                 strength: float = 1.0, regularization: float = 1e-6, initial_state_variance: float = 1e-6,
                 generator: torch.Generator | None = None):
        if max_clusters < 1 or min_samples_per_cluster < 1 or max_samples < 2 or strength < 0:
            raise ValueError(f"need max_clusters, min_samples_per_cluster >= 1, max_samples >= 2 and strength >= 0, got "
                             f"{max_clusters}, {min_samples_per_cluster}, {max_samples}, {strength}")
        self.max_clusters, self.min_samples_per_cluster, self.max_samples = max_clusters, min_samples_per_cluster, max_samples
        self.strength, self.regularization, self.initial_state_variance = strength, regularization, initial_state_variance
        self.mixture = GaussianMixture(generator=generator)
        self.X: torch.Tensor | None = None
        self.U: torch.Tensor | None = None

    def update(self, X: torch.Tensor, U: torch.Tensor) -> None:
        """Add trajectories ``X (N, T, D)``, ``U (N, T, A)`` to the window and refit the mixture; a sample with a
        NaN or an inf is refused (``ValueError`` naming it), before it enters the window."""
        require_finite_samples("DynamicsPrior.update", X=X, U=U)
        self.X = X if self.X is None else torch.cat([self.X, X])
        self.U = U if self.U is None else torch.cat([self.U, U])
        start = max(0, self.X.shape[0] - self.max_samples + 1)
        self.X, self.U = self.X[start:], self.U[start:]
        points = torch.cat([self.X[:, :-1], self.U[:, :-1], self.X[:, 1:]], -1).flatten(0, 1)
        if self.strength > 0:
            k = _num_clusters(points.shape[0], self.max_clusters, self.min_samples_per_cluster)
            self.mixture.fit(points, k)

    def _prior(self, points: torch.Tensor) -> NIWPrior:
        return NIWPrior.none(points) if self.strength == 0 else self.mixture.prior(points).scaled(self.strength)

    def fit(self, X: torch.Tensor, U: torch.Tensor) -> LinearGaussianDynamics:
        """Every step's dynamics from trajectories ``X (N, T, D)``, ``U (N, T, A)`` (N >= 2)."""
        n, t, d = X.shape
        a = U.shape[-1]
        if n < 2:
            raise ValueError(f"fitting dynamics needs at least 2 trajectories, got {n}")
        require_finite_samples("DynamicsPrior.fit", X=X, U=U)
        points = torch.cat([X[:, :-1], U[:, :-1], X[:, 1:]], -1).transpose(0, 1)  # (T - 1, N, 2D + A)
        reg = torch.zeros(2 * d + a, 2 * d + a, dtype=X.dtype, device=X.device)
        reg[: d + a, : d + a] = self.regularization
        F, f, S = fit_conditional_gaussian(points, self._prior(points), d + a, reg)
        pad = lambda x: torch.cat([x, x.new_zeros((1,) + x.shape[1:])])  # noqa: E731 (the unused last step)
        x0 = X[:, 0]
        x0_mean = x0.mean(0)
        x0_cov = torch.diag(x0.var(0, unbiased=False).clamp_min(self.initial_state_variance))
        if self.strength > 0:  # the original adds the prior's initial-state scatter
            window = self.X[:, 0]
            m = n0 = d * self.strength
            mu0, phi = window.mean(0), torch.diag(window.var(0, unbiased=False)) * m
            offset = (x0_mean - mu0).unsqueeze(-1)
            x0_cov = x0_cov + phi + (n * m) / (n + m) * (offset @ offset.T) / (n + n0)
        return LinearGaussianDynamics(pad(F), pad(f), pad(S), x0_mean, x0_cov)

    def state_dict(self) -> dict:
        return {"mixture": self.mixture.state_dict(), "X": self.X, "U": self.U}

    def load_state_dict(self, state: dict) -> None:
        self.mixture.load_state_dict(state["mixture"])
        self.X, self.U = state["X"], state["U"]


class PolicyPrior:
    """GPS's policy prior (``PolicyPriorGMM``, sample mode ``replace``) and the policy linearisation with it.

    :meth:`fit` refits the mixture over ``(x_t, pi(x_t))`` of the given trajectories and returns the
    time-varying linear-Gaussian fit of the policy's mean around them, plus the policy's own covariance.

    Args: as :class:`DynamicsPrior` (no sample window: the current trajectories replace the old ones).
    """

    def __init__(self, *, max_clusters: int = 20, min_samples_per_cluster: int = 40, strength: float = 1.0,
                 generator: torch.Generator | None = None):
        if max_clusters < 1 or min_samples_per_cluster < 1 or strength < 0:
            raise ValueError(f"need max_clusters, min_samples_per_cluster >= 1 and strength >= 0, got {max_clusters}, "
                             f"{min_samples_per_cluster}, {strength}")
        self.max_clusters, self.min_samples_per_cluster, self.strength = max_clusters, min_samples_per_cluster, strength
        self.mixture = GaussianMixture(generator=generator)

    def fit(self, X: torch.Tensor, policy_mean: torch.Tensor, policy_covariance: torch.Tensor) -> LinearGaussianController:
        """The policy's linearisation around ``X (N, T, D)``, where its mean is ``policy_mean (N, T, A)`` and its
        covariance ``policy_covariance (A, A)`` (state-independent)."""
        n, t, d = X.shape
        a = policy_mean.shape[-1]
        if n < 2:
            raise ValueError(f"fitting the policy linearisation needs at least 2 trajectories, got {n}")
        require_finite_samples("PolicyPrior.fit", X=X, policy_mean=policy_mean)
        joint = torch.cat([X, policy_mean], -1)  # (N, T, D + A)
        per_step = joint.transpose(0, 1)
        if self.strength > 0:
            self.mixture.fit(joint.flatten(0, 1), _num_clusters(n * t, self.max_clusters, self.min_samples_per_cluster))
            prior = self.mixture.prior(per_step).scaled(self.strength)
        else:
            prior = NIWPrior.none(per_step)
        reg = X.new_zeros(t, d + a, d + a)
        reg[0, :d, :d] = 1e-8  # the original regularises the first step slightly
        K, k, S = fit_conditional_gaussian(per_step, prior, d, reg)
        return LinearGaussianController(K, k, S + policy_covariance)

    def state_dict(self) -> dict:
        return {"mixture": self.mixture.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.mixture.load_state_dict(state["mixture"])


class LinearGaussianPolicy(TensorDictModuleBase):
    """Acts with a :class:`LinearGaussianController`: ``action = K_t o + k_t + L_t noise`` at ``t = step_count``
    (``L_t`` the covariance's lower Cholesky factor; GPS's ``chol_pol_covar.T``), the mean alone without a
    ``noise`` entry or under ``ExplorationType.DETERMINISTIC``.

    The controller's tensors are buffers (in ``state_dict()``); :meth:`load` replaces them in place, so a
    collector built on the module acts with the new controller.

    Args:
        controller: the initial controller.
        observation_key / step_key / noise_key / action_key: the keys read and written.
        clamp_steps: a ``step_count`` past the horizon uses the last step's controller (instead of an error).

    Examples:
        >>> from tensordict import TensorDict
        >>> T, A, D = 5, 1, 3
        >>> ctrl = LinearGaussianController(torch.ones(T, A, D), torch.zeros(T, A), torch.eye(A).expand(T, A, A))
        >>> policy = LinearGaussianPolicy(ctrl)
        >>> td = TensorDict(observation=torch.ones(D), step_count=torch.tensor([2]), noise=torch.zeros(A))
        >>> policy(td)["action"]
        tensor([3.])
    """

    def __init__(self, controller: LinearGaussianController, *, observation_key="observation", step_key="step_count",
                 noise_key="noise", action_key="action", clamp_steps: bool = False):
        super().__init__()
        self.observation_key, self.step_key, self.noise_key, self.action_key = observation_key, step_key, noise_key, action_key
        self.in_keys, self.out_keys = [observation_key, step_key, noise_key], [action_key]
        self.clamp_steps = clamp_steps
        self.register_buffer("K", controller.K.clone())
        self.register_buffer("k", controller.k.clone())
        self.register_buffer("covariance", controller.covariance.clone())
        self.register_buffer("chol", controller.chol)

    @property
    def controller(self) -> LinearGaussianController:
        return LinearGaussianController(self.K.clone(), self.k.clone(), self.covariance.clone())

    def load(self, controller: LinearGaussianController) -> None:
        if controller.K.shape != self.K.shape:
            raise ValueError(f"controller K {tuple(controller.K.shape)} does not match this policy's {tuple(self.K.shape)}")
        for name, value in (("K", controller.K), ("k", controller.k), ("covariance", controller.covariance), ("chol", controller.chol)):
            getattr(self, name).copy_(value)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        t = tensordict.get(self.step_key).squeeze(-1).long()
        horizon = self.K.shape[0]
        if self.clamp_steps:
            t = t.clamp(max=horizon - 1)
        elif bool((t >= horizon).any()):
            raise IndexError(f"{self.step_key}={int(t.max())} is past the controller's horizon {horizon}")
        x = obs.to(self.K.dtype).unsqueeze(-1)
        action = (self.K[t] @ x).squeeze(-1) + self.k[t]
        noise = tensordict.get(self.noise_key, None)
        if noise is not None and exploration_type() != ExplorationType.DETERMINISTIC:
            action = action + (self.chol[t] @ noise.to(self.K.dtype).unsqueeze(-1)).squeeze(-1)
        tensordict.set(self.action_key, action.to(obs.dtype))
        return tensordict


def _gaussian_kernel(sigma: float, dtype, device) -> torch.Tensor:
    radius = int(4.0 * sigma + 0.5)  # scipy.ndimage's default truncation (4 standard deviations)
    x = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    kernel = torch.exp(-0.5 * (x / sigma) ** 2)
    return kernel / kernel.sum()


def smooth_noise(noise: torch.Tensor, sigma: float, renormalize: bool = True) -> torch.Tensor:
    """Gaussian-filter ``noise (..., T, A)`` along time (edges reflected, the edge sample included, as
    ``scipy.ndimage.gaussian_filter`` does) and, with ``renormalize``, rescale every action dimension of
    every sequence to unit variance (GPS's ``generate_noise``)."""
    if sigma <= 0:
        return noise
    horizon = noise.shape[-2]
    kernel = _gaussian_kernel(sigma, noise.dtype, noise.device)
    radius = (kernel.numel() - 1) // 2
    index = torch.arange(-radius, horizon + radius, device=noise.device)
    period = 2 * horizon  # reflection with the edge sample: ... b a | a b ... y z | z y ...
    index = index % period
    index = torch.where(index >= horizon, period - 1 - index, index)
    padded = noise[..., index, :]  # (..., T + 2r, A)
    smoothed = padded.unfold(-2, kernel.numel(), 1) @ kernel  # (..., T, A)
    if renormalize:
        smoothed = smoothed / smoothed.var(-2, unbiased=False, keepdim=True).sqrt()
    return smoothed


class SmoothedNoise(TensorDictModuleBase):
    """Writes GPS's exploration noise: at an episode start (``is_init``) a fresh ``(horizon, A)`` standard-normal
    sequence, smoothed along time by a Gaussian filter of standard deviation ``sigma`` steps and renormalised
    to unit variance; at step ``t`` (``step_count``) its row ``t``. Policies read it from ``noise``.

    Args:
        horizon / action_dim: the sequence's shape.
        sigma: the filter's standard deviation in steps (GPS: 2; 0: white noise).
        renormalize: rescale each sequence to unit variance after smoothing (GPS: yes).
        generator: the noise's RNG (its state is in ``state_dict()``).
    """

    def __init__(self, horizon: int, action_dim: int, *, sigma: float = 2.0, renormalize: bool = True,
                 generator: torch.Generator | None = None, step_key="step_count", init_key="is_init", noise_key="noise"):
        super().__init__()
        if horizon < 1 or action_dim < 1 or sigma < 0:
            raise ValueError(f"need horizon, action_dim >= 1 and sigma >= 0, got {horizon}, {action_dim}, {sigma}")
        self.horizon, self.action_dim, self.sigma, self.renormalize = horizon, action_dim, sigma, renormalize
        self.generator = generator
        self.step_key, self.init_key, self.noise_key = step_key, init_key, noise_key
        self.in_keys, self.out_keys = [step_key, init_key], [noise_key]
        self.register_buffer("sequence", torch.zeros(0))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        t = tensordict.get(self.step_key).reshape(batch).long().clamp(max=self.horizon - 1)
        is_init = tensordict.get(self.init_key).reshape(batch)
        if self.sequence.shape != (*batch, self.horizon, self.action_dim):
            self.sequence = torch.zeros(*batch, self.horizon, self.action_dim)
            is_init = torch.ones_like(is_init)
        if bool(is_init.any()):
            device = self.generator.device if self.generator is not None else self.sequence.device
            fresh = torch.randn(*batch, self.horizon, self.action_dim, generator=self.generator, device=device)
            fresh = smooth_noise(fresh.to(self.sequence.device), self.sigma, self.renormalize)
            self.sequence = torch.where(is_init[..., None, None], fresh, self.sequence)
        index = t[..., None, None].expand(*batch, 1, self.action_dim)
        noise = self.sequence.gather(-2, index).squeeze(-2)
        tensordict.set(self.noise_key, noise.to(tensordict.device or noise.device))
        return tensordict

    def state_dict(self, *args, **kwargs):
        state = super().state_dict(*args, **kwargs)
        if self.generator is not None:
            state["generator_state"] = self.generator.get_state()
        return state

    def load_state_dict(self, state, strict: bool = True, assign: bool = False):
        state = dict(state)
        generator_state = state.pop("generator_state", None)
        self.sequence = state.pop("sequence").clone()
        if generator_state is not None and self.generator is not None:
            self.generator.set_state(generator_state)
        return super().load_state_dict(state, strict=False, assign=assign)


def init_lqr_controller(x0: torch.Tensor, action_dim: int, horizon: int, *, dt: float = 0.05, init_var: float = 1.0,
                        stiffness: float = 1.0, stiffness_vel: float = 0.5, final_weight: float = 50.0,
                        init_gains: torch.Tensor | None = None, init_acc: torch.Tensor | None = None) -> LinearGaussianController:
    """GPS's ``init_lqr``: the LQR controller that holds ``x0`` under a guessed double-integrator model.

    The guess treats the first ``A`` state coordinates as positions, the next ``A`` as their velocities,
    driven by the actions with gains ``init_gains`` over a step ``dt``; the cost weighs the positions by
    ``stiffness``, the velocities by ``stiffness * stiffness_vel`` and the actions by 1, all over
    ``init_var`` (the last step by ``final_weight`` more). The controller's covariance is the inverse of its
    Q-function's action block (``init_var`` on a state-free action).

    Raises:
        ValueError: a state with fewer than ``2 A`` coordinates (the model needs a position and a velocity
            per action).
    """
    d, a = x0.shape[-1], action_dim
    if d < 2 * a:
        raise ValueError(f"init_lqr_controller needs a state of at least 2 * action_dim = {2 * a} coordinates "
                         f"(a position and a velocity per action), got {d}")
    like = dict(dtype=x0.dtype, device=x0.device)
    gains = torch.ones(a, **like) if init_gains is None else torch.as_tensor(init_gains, **like)
    acc = torch.zeros(a, **like) if init_acc is None else torch.as_tensor(init_acc, **like)
    eye = torch.eye(a, **like)
    F = torch.zeros(d, d + a, **like)
    F[:a, :a], F[:a, a:2 * a], F[:a, d:] = eye, dt * eye, dt ** 2 * torch.diag(gains)
    F[a:2 * a, a:2 * a], F[a:2 * a, d:] = eye, dt * torch.diag(gains)
    f = torch.zeros(d, **like)
    f[:a], f[a:2 * a] = acc * dt ** 2, acc * dt
    weights = torch.cat([stiffness * torch.ones(a, **like), stiffness * stiffness_vel * torch.ones(a, **like),
                         torch.zeros(d - 2 * a, **like), torch.ones(a, **like)]) / init_var
    Ltt = torch.diag(weights)
    lt = -Ltt @ torch.cat([x0, torch.zeros(a, **like)])
    K, k, cov = torch.zeros(horizon, a, d, **like), torch.zeros(horizon, a, **like), torch.zeros(horizon, a, a, **like)
    Vxx, vx = torch.zeros(d, d, **like), torch.zeros(d, **like)
    for t in range(horizon - 1, -1, -1):
        scale = final_weight if t == horizon - 1 else 1.0
        Qtt = scale * Ltt + F.T @ Vxx @ F
        qt = scale * lt + F.T @ (vx + Vxx @ f)
        Quu, Qux = Qtt[d:, d:], Qtt[d:, :d]
        K[t] = -torch.linalg.solve(Quu, Qux)
        k[t] = -torch.linalg.solve(Quu, qt[d:])
        cov[t] = torch.linalg.inv(Quu)
        Vxx = symmetrize(Qtt[:d, :d] + Qtt[:d, d:] @ K[t])
        vx = qt[:d] + Qtt[:d, d:] @ k[t]
    return LinearGaussianController(K, k, symmetrize(cov))
