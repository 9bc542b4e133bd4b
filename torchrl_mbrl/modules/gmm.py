"""A Gaussian mixture fitted by EM, used as a normal-inverse-Wishart prior for local linear-Gaussian fits
(GPS's dynamics and policy priors: Levine, Finn et al. 2016, appendix A.3).

The mixture is fitted to the points of many time steps; :meth:`GaussianMixture.prior` then turns it into a
prior for the points of one time step: the mixture's moments under the clusters' average responsibility
for those points. Everything is batched over a leading dimension of query sets (every time step at once).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["GaussianMixture", "NIWPrior", "checked_cholesky", "require_finite_samples"]


def checked_cholesky(matrix: torch.Tensor, what: str, remedy: str) -> torch.Tensor:
    """The lower Cholesky factor of ``matrix (..., D, D)``; where it fails, ``torch.linalg.LinAlgError`` names the
    matrix (``what``), the batch entries that failed, and what to change (``remedy``).

    Examples:
        >>> checked_cholesky(torch.eye(2).expand(3, 2, 2), "the covariance", "raise the regularisation").shape
        torch.Size([3, 2, 2])
    """
    chol, info = torch.linalg.cholesky_ex(matrix)
    if bool(info.any()):
        failed = info.flatten().nonzero().squeeze(-1).tolist()
        where = f" at {', '.join(map(str, failed[:8]))}{', ...' if len(failed) > 8 else ''}" if info.ndim else ""
        kind = "holds NaN or inf" if not bool(torch.isfinite(matrix).all()) else "is not positive definite"
        raise torch.linalg.LinAlgError(f"{what} {kind}{where} (Cholesky failed): {remedy}")
    return chol


def require_finite_samples(where: str, **samples: torch.Tensor) -> None:
    """Raise ``ValueError`` naming the samples (first dimension) and their first steps that hold a NaN or an inf,
    for trajectories ``name=(N, T, ...)`` (or points ``(N, ...)``): one such entry makes every fit on them fail."""
    for name, value in samples.items():
        bad = ~torch.isfinite(value)
        if bool(bad.any()):
            entry = bad.nonzero()[0].tolist()
            rows = bad.reshape(bad.shape[0], -1).any(-1).nonzero().squeeze(-1).tolist()
            listed = ", ".join(map(str, rows[:8])) + (", ..." if len(rows) > 8 else "")
            raise ValueError(f"{where}: {len(rows)} of {value.shape[0]} samples hold NaN or inf (samples {listed}; first "
                             f"{name}{entry} = {value[tuple(entry)].item()}): the fits need finite samples; leave those out")


@dataclass
class NIWPrior:
    """A normal-inverse-Wishart prior: mean ``mu0 (..., D)``, scatter ``phi (..., D, D)``, and the pseudo-counts
    ``m`` (of the mean) and ``n0`` (of the covariance)."""

    mu0: torch.Tensor
    phi: torch.Tensor
    m: float
    n0: float

    @classmethod
    def none(cls, like: torch.Tensor) -> NIWPrior:
        """No prior (zero pseudo-counts) for points shaped as ``like`` ``(..., N, D)``: the fit is the data's own."""
        zero = like.new_zeros(like.shape[:-2] + like.shape[-1:])
        return cls(zero, zero.unsqueeze(-1) * zero.unsqueeze(-2), 0.0, 0.0)

    def scaled(self, strength: float) -> NIWPrior:
        """The prior with both pseudo-counts times ``strength`` (``phi`` is a covariance times ``m``)."""
        return NIWPrior(self.mu0, self.phi * strength, self.m * strength, self.n0 * strength)


class GaussianMixture:
    """A full-covariance Gaussian mixture fitted by EM.

    Follows the mixture of GPS's priors: a random initial assignment of the points to the clusters,
    warm-started from the previous fit while the number of clusters stays, at most ``max_iterations`` EM
    iterations, stopping when the log-likelihood falls, clusters of vanishing mass rebooted, covariances
    regularised by ``regularization * I``. The prior's pseudo-counts are fixed by the number of points of the
    fit that initialised the mixture (``m = 1``, ``n0 = (N - 2 - D) / N``), as in the original.

    Args:
        warm_start: start EM from the previous clusters when the cluster count is unchanged.
        max_iterations: EM iterations per :meth:`fit`.
        regularization: added to every covariance's diagonal after each M-step.
        generator: draws the initial assignment (seeded runs are reproducible).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> points = torch.cat([torch.randn(200, 2, generator=g) - 3, torch.randn(200, 2, generator=g) + 3]).double()
        >>> gmm = GaussianMixture(generator=g).fit(points, 2)
        >>> sorted(round(float(x)) for x in gmm.mu[:, 0])
        [-3, 3]
        >>> prior = gmm.prior(points[:200].unsqueeze(0))     # a prior for the points of the first cluster
        >>> prior.mu0.round().tolist()
        [[-3.0, -3.0]]
    """

    def __init__(self, *, warm_start: bool = True, max_iterations: int = 100, regularization: float = 1e-6,
                 generator: torch.Generator | None = None):
        if max_iterations < 1 or regularization < 0:
            raise ValueError(f"need max_iterations >= 1 and regularization >= 0, got {max_iterations}, {regularization}")
        self.warm_start, self.max_iterations, self.regularization = warm_start, max_iterations, regularization
        self.generator = generator
        self.mu: torch.Tensor | None = None  # (K, D)
        self.sigma: torch.Tensor | None = None  # (K, D, D)
        self.log_mass: torch.Tensor | None = None  # (K,)
        self.num_points = 0  # points of the initialising fit: the prior's pseudo-counts
        self.iterations = 0  # EM iterations of the last fit

    @property
    def num_clusters(self) -> int:
        return 0 if self.mu is None else self.mu.shape[0]

    def _log_densities(self, points: torch.Tensor) -> torch.Tensor:
        """``log pi_k + log N(x | mu_k, sigma_k)``, ``(..., N, K)``."""
        chol = checked_cholesky(self.sigma, "the mixture's cluster covariance",  # (K, D, D)
                                f"a cluster this degenerate needs more regularization (now {self.regularization:g}) "
                                "or fewer clusters (more points per cluster)")
        d = points.shape[-1]
        flat = points.reshape(-1, d)
        # every point against each cluster's factor as one (K, D, M) solve: no per-point copy of the factors
        diff = (flat.unsqueeze(0) - self.mu.unsqueeze(1)).transpose(-1, -2)
        mahalanobis = torch.linalg.solve_triangular(chol, diff, upper=False).pow(2).sum(-2)  # (K, M)
        log_det = chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        log_obs = -0.5 * d * math.log(2 * math.pi) - log_det[:, None] - 0.5 * mahalanobis + self.log_mass[:, None]
        return log_obs.T.reshape(*points.shape[:-1], -1)

    def _initialise(self, data: torch.Tensor, k: int) -> None:
        n, d = data.shape
        assignment = torch.randint(0, k, (n,), generator=self.generator, device=data.device if self.generator is None
                                   else self.generator.device).to(data.device)
        one_hot = torch.nn.functional.one_hot(assignment, k).to(data.dtype)  # (N, K)
        counts = one_hot.sum(0)
        # an empty cluster (rare: N >> K) starts at the data's mean
        mu = torch.where(counts[:, None] > 0, one_hot.T @ data / counts.clamp_min(1)[:, None], data.mean(0))
        diff = (data.unsqueeze(1) - mu) * one_hot.unsqueeze(-1)  # (N, K, D), zero outside each cluster
        # the original scales the initial scatter by 1/K, not by the cluster's count
        self.sigma = torch.einsum("nki,nkj->kij", diff, diff) / k + 2e-6 * torch.eye(d, dtype=data.dtype, device=data.device)
        self.mu = mu
        self.log_mass = torch.full((k,), -math.log(k), dtype=data.dtype, device=data.device)
        self.num_points = n

    def fit(self, data: torch.Tensor, num_clusters: int) -> GaussianMixture:
        """Run EM on ``data (N, D)`` with ``num_clusters`` clusters; returns ``self``."""
        if data.ndim != 2 or data.shape[0] < 2:
            raise ValueError(f"data must be (N >= 2, D), got shape {tuple(data.shape)}")
        if num_clusters < 1:
            raise ValueError(f"num_clusters must be >= 1, got {num_clusters}")
        require_finite_samples("GaussianMixture.fit", data=data)
        n, d = data.shape
        if not self.warm_start or self.mu is None or num_clusters != self.num_clusters or self.mu.shape[1] != d:
            self._initialise(data, num_clusters)
        k = num_clusters
        eye = torch.eye(d, dtype=data.dtype, device=data.device)
        previous = -math.inf
        for self.iterations in range(1, self.max_iterations + 1):
            log_obs = self._log_densities(data)  # (N, K)
            log_norm = torch.logsumexp(log_obs, dim=1, keepdim=True)
            ll = float(log_norm.sum())
            # the original's tests, kept as written: stop when the likelihood falls; its relative test
            # can only fire for a positive log-likelihood
            if ll < previous or abs(ll - previous) < 1e-5 * previous:
                break
            previous = ll
            log_w = log_obs - log_norm  # responsibilities (N, K)
            w = (log_w - torch.logsumexp(log_w, dim=0, keepdim=True)).exp()  # normalised per cluster
            log_mass = torch.logsumexp(log_w, dim=0)
            self.log_mass = log_mass - torch.logsumexp(log_mass, dim=0)
            small = self.log_mass.exp() < 1e-4 / k  # reboot clusters that lost their mass
            w = torch.where(small, torch.full_like(w, 1.0 / n), w)
            self.mu = w.T @ data  # (K, D)
            scatter = torch.einsum("nk,ni,nj->kij", w, data, data) - self.mu.unsqueeze(-1) * self.mu.unsqueeze(-2)
            self.sigma = 0.5 * (scatter + scatter.transpose(-1, -2)) + self.regularization * eye
        return self

    def prior(self, points: torch.Tensor) -> NIWPrior:
        """The NIW prior for each query set ``points (..., N, D)``: the mixture's mean and covariance under the
        clusters' responsibilities averaged over the set."""
        if self.mu is None:
            raise RuntimeError("the mixture has not been fitted")
        log_obs = self._log_densities(points)
        log_w = log_obs - torch.logsumexp(log_obs, dim=-1, keepdim=True)
        weights = (torch.logsumexp(log_w, dim=-2) - math.log(points.shape[-2])).exp()  # (..., K)
        mu = weights @ self.mu  # (..., D)
        # sum_k w_k (sigma_k + mu_k (mu_k - mu)'): the mixture's covariance, as two matrix products (a
        # (..., K, D, D) intermediate is K times the result: 94 GB for Humanoid's 999 steps of 769 coordinates)
        spread = (weights.unsqueeze(-1) * self.mu).mT @ (self.mu - mu.unsqueeze(-2))  # (..., D, D)
        phi = (weights @ self.sigma.flatten(-2)).unflatten(-1, self.sigma.shape[-2:]) + spread
        d = self.mu.shape[1]
        return NIWPrior(mu, phi, m=1.0, n0=(self.num_points - 2 - d) / self.num_points)

    def state_dict(self) -> dict:
        return {"mu": self.mu, "sigma": self.sigma, "log_mass": self.log_mass, "num_points": self.num_points,
                "generator": None if self.generator is None else self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.mu, self.sigma, self.log_mass = state["mu"], state["sigma"], state["log_mass"]
        self.num_points = state["num_points"]
        if self.generator is not None and state["generator"] is not None:
            self.generator.set_state(state["generator"])
