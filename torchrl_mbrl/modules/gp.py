"""A sparse Gaussian-process regression (Titsias's variational bound) with a shared squared-exponential ARD kernel,
and the exact moments of its prediction at a Gaussian input (PILCO, Deisenroth and Rasmussen 2011)."""
from __future__ import annotations

import logging
import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_mbrl.progress import report

__all__ = ["SparseGP", "SparseGPWorldModel", "kmeans", "minimize_keep_best", "nonfinite_rows"]

log = logging.getLogger(__name__)


def _cholesky(matrix: torch.Tensor, what: str, remedy: Callable[[], str]) -> torch.Tensor:
    """``torch.linalg.cholesky`` whose failure (``torch.linalg.LinAlgError``, so an L-BFGS step there still ends
    the search) names the matrix and, from ``remedy()``, the setting or data to change."""
    chol, info = torch.linalg.cholesky_ex(matrix)
    if bool(info.any()):
        if not bool(torch.isfinite(matrix).all()):
            raise torch.linalg.LinAlgError(f"{what} holds NaN or inf: the data or the hyperparameters went non-finite")
        raise torch.linalg.LinAlgError(f"{what} is not positive definite (Cholesky failed): {remedy()}")
    return chol


def kmeans(x: torch.Tensor, k: int, *, iterations: int = 20, generator: torch.Generator | None = None) -> torch.Tensor:
    """``k`` centres of the rows of ``x`` by Lloyd's algorithm from a random subset (clusters that empty keep
    their centre), as MBBL's PILCO placed its inducing inputs (``scipy.cluster.vq.kmeans``)."""
    if not 1 <= k <= x.shape[0]:
        raise ValueError(f"need 1 <= k <= {x.shape[0]} rows, got k={k}")
    centres = x[torch.randperm(x.shape[0], generator=generator)[:k].to(x.device)].clone()
    for _ in range(iterations):
        assign = torch.cdist(x, centres).argmin(1)
        counts = torch.bincount(assign, minlength=k).to(x.dtype)
        sums = torch.zeros_like(centres).index_add_(0, assign, x)
        moved = torch.where(counts.unsqueeze(-1) > 0, sums / counts.clamp_min(1).unsqueeze(-1), centres)
        if torch.equal(moved, centres):
            break
        centres = moved
    return centres


def minimize_keep_best(params: list[torch.Tensor], loss: Callable[[], torch.Tensor], *, max_iter: int,
                       **lbfgs_options) -> tuple[float, int]:
    """Minimise ``loss()`` over ``params`` with L-BFGS (strong Wolfe line search, at most ``max_iter`` iterations) and
    leave ``params`` at the best point evaluated. A non-finite loss or a failed factorisation
    (``torch.linalg.LinAlgError``: a singular kernel matrix, a covariance no longer positive semi-definite) in a
    line-search step ends the search there, with a warning. Returns the best loss and the number of evaluations."""
    optimizer = torch.optim.LBFGS(params, lr=1.0, max_iter=max_iter, line_search_fn="strong_wolfe", **lbfgs_options)
    best = {"loss": math.inf, "params": [p.detach().clone() for p in params], "evaluations": 0}

    def closure():
        optimizer.zero_grad()
        value = loss()
        best["evaluations"] += 1
        if not torch.isfinite(value):
            raise FloatingPointError(f"non-finite loss at evaluation {best['evaluations']}")
        if float(value.detach()) < best["loss"]:
            best["loss"], best["params"] = float(value.detach()), [p.detach().clone() for p in params]
        value.backward()
        return value

    try:
        optimizer.step(closure)
    except (FloatingPointError, torch.linalg.LinAlgError) as exc:
        log.warning("L-BFGS stopped after %d evaluations at the best point so far: %s", best["evaluations"], exc)
    with torch.no_grad():
        for p, b in zip(params, best["params"]):
            p.copy_(b)
    return best["loss"], best["evaluations"]


def nonfinite_rows(*tensors: torch.Tensor) -> torch.Tensor:
    """The indices of the rows (first dimension) where any of ``tensors`` holds a NaN or an inf."""
    finite = torch.stack([torch.isfinite(t.reshape(t.shape[0], -1)).all(-1) for t in tensors]).all(0)
    return (~finite).nonzero().squeeze(-1)


class SparseGP(nn.Module):
    """``E`` independent GP regressions of the columns of ``y`` on ``x`` that share one SE-ARD kernel
    ``k(x, x') = sf2 exp(-(x - x')' diag(l)^-2 (x - x') / 2)`` and one noise variance, approximated by ``M`` inducing
    inputs ``Z`` (SGPR: Titsias 2009, https://proceedings.mlr.press/v5/titsias09a.html), as GPflow's ``SGPR`` does for
    a multi-column ``Y``. Everything is float64 (PILCO's moment matching loses the small covariances otherwise).

    :meth:`fit` maximises the collapsed variational bound :meth:`elbo` over the kernel, the noise and ``Z`` with
    L-BFGS; :meth:`predict` gives the posterior at points; :meth:`moment_match` the mean, covariance and
    input-output covariance of the prediction at a Gaussian input, exactly (the sparse posterior is a finite
    kernel expansion on ``Z``, so Deisenroth's formulas apply with ``Z`` as the training inputs).

    Args:
        input_dim / output_dim: sizes of ``x`` and ``y``.
        num_inducing: ``M`` (:meth:`initialize` pads fewer training points with standard-normal rows).
        min_noise: floor of the noise variance.
        jitter: added to the diagonal of ``K(Z, Z)`` (GPflow's default).

    Examples:
        >>> x = torch.linspace(-3, 3, 40, dtype=torch.float64).unsqueeze(-1)
        >>> gp = SparseGP(1, 1, num_inducing=10)
        >>> _ = gp.fit(x, torch.sin(x), iterations=100)
        >>> mean, var = gp.predict(torch.zeros(1, 1, dtype=torch.float64))
        >>> abs(float(mean)) < 0.05
        True
    """

    def __init__(self, input_dim: int, output_dim: int, *, num_inducing: int = 200, min_noise: float = 1e-8,
                 jitter: float = 1e-6):
        super().__init__()
        if num_inducing < 1 or min_noise < 0:
            raise ValueError(f"need num_inducing >= 1 and min_noise >= 0, got {num_inducing}, {min_noise}")
        self.input_dim, self.output_dim, self.num_inducing = input_dim, output_dim, num_inducing
        self.min_noise, self.jitter = min_noise, jitter
        f64 = dict(dtype=torch.float64)
        self.log_lengthscale = nn.Parameter(torch.zeros(input_dim, **f64))
        self.log_signal_variance = nn.Parameter(torch.zeros((), **f64))
        self.log_noise = nn.Parameter(torch.tensor(math.log(0.01), **f64))  # noise = min_noise + exp(log_noise)
        self.inducing = nn.Parameter(torch.zeros(num_inducing, input_dim, **f64))
        # the posterior as a kernel expansion on Z, cached by fit(): mean = k(x, Z) beta, and the matrix of the
        # variance term, var = sf2 - k(x, Z) (Kzz^-1 - (Kzz + Kzx Kxz / noise)^-1) k(Z, x) (+ noise)
        self.register_buffer("beta", torch.zeros(num_inducing, output_dim, **f64))
        self.register_buffer("variance_matrix", torch.zeros(num_inducing, num_inducing, **f64))
        self.register_buffer("kzz_inverse", torch.zeros(num_inducing, num_inducing, **f64))

    # ---- kernel ---------------------------------------------------------------------------------------------
    @property
    def lengthscale(self) -> torch.Tensor:
        return self.log_lengthscale.exp()

    @property
    def signal_variance(self) -> torch.Tensor:
        return self.log_signal_variance.exp()

    @property
    def noise(self) -> torch.Tensor:
        return self.min_noise + self.log_noise.exp()

    def kernel(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``K(a, b)``: ``(..., N, D), (..., M, D) -> (..., N, M)``."""
        a, b = a / self.lengthscale, b / self.lengthscale
        sq = (a.square().sum(-1, keepdim=True) + b.square().sum(-1).unsqueeze(-2) - 2 * a @ b.mT).clamp_min(0)
        return self.signal_variance * torch.exp(-0.5 * sq)

    # ---- fitting --------------------------------------------------------------------------------------------
    def _factors(self, x: torch.Tensor):
        """Cholesky factors of SGPR: ``L L' = Kzz``, ``A = L^-1 Kzx / sigma``, ``LB LB' = I + A A'``."""
        m = self.inducing.shape[0]
        kzz = self.kernel(self.inducing, self.inducing) + self.jitter * torch.eye(m, dtype=x.dtype, device=x.device)
        chol = _cholesky(kzz, "K(Z, Z), the inducing inputs' kernel matrix", lambda: (
            f"jitter={self.jitter:g} is too small for inducing inputs this close (at these lengthscales); raise it "
            "(GPflow's default: 1e-6)"))
        a = torch.linalg.solve_triangular(chol, self.kernel(self.inducing, x), upper=False) / self.noise.sqrt()
        chol_b = _cholesky(torch.eye(m, dtype=x.dtype, device=x.device) + a @ a.mT, "I + A A' of the SGPR bound", lambda: (
            f"the noise variance {float(self.noise.detach()):.3g} is too small for these data; raise min_noise "
            f"(now {self.min_noise:g})"))
        return chol, a, chol_b

    def elbo(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Titsias's collapsed bound on ``sum_e log p(y_e | x)``, a lower bound of :meth:`log_marginal_likelihood`,
        equal to it when ``Z`` is ``x`` (up to the jitter)."""
        x, y = self._check(x, y)
        n, e = y.shape
        noise = self.noise
        chol, a, chol_b = self._factors(x)
        c = torch.linalg.solve_triangular(chol_b, a @ y, upper=False) / noise.sqrt()
        trace = self.signal_variance * n / noise - a.square().sum()  # tr(Kxx - Qxx) / noise
        return (-0.5 * n * e * math.log(2 * math.pi) - e * chol_b.diagonal().log().sum() - 0.5 * n * e * noise.log()
                - 0.5 * y.square().sum() / noise + 0.5 * c.square().sum() - 0.5 * e * trace)

    def log_marginal_likelihood(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The exact GP's ``sum_e log N(y_e; 0, Kxx + noise I)`` (``O(N^3)``: for checks on small data)."""
        x, y = self._check(x, y)
        n = x.shape[0]
        cov = self.kernel(x, x) + self.noise * torch.eye(n, dtype=x.dtype, device=x.device)
        chol = _cholesky(cov, "K(x, x) + noise I", lambda: f"raise min_noise (now {self.min_noise:g})")
        alpha = torch.cholesky_solve(y, chol)
        return (-0.5 * (y * alpha).sum() - y.shape[1] * chol.diagonal().log().sum()
                - 0.5 * n * y.shape[1] * math.log(2 * math.pi))

    def initialize(self, x: torch.Tensor, y: torch.Tensor, *, generator: torch.Generator | None = None) -> None:
        """Hyperparameters from the data's scale (lengthscales the inputs' std, 1 for a constant input; signal the
        targets' variance, noise a hundredth of it) and ``Z`` a random subset of ``x``; with fewer points than
        inducing inputs, all of them and standard-normal rows (``num_inducing`` stays)."""
        x, y = self._check(x, y)
        with torch.no_grad():
            std = x.std(0) if x.shape[0] > 1 else torch.ones(self.input_dim, dtype=torch.float64, device=x.device)
            self.log_lengthscale.copy_(torch.where(std > 1e-8, std, torch.ones_like(std)).log())
            var = y.var(0).mean().clamp_min(1e-6) if y.shape[0] > 1 else torch.tensor(1.0, dtype=torch.float64)
            self.log_signal_variance.copy_(var.log())
            self.log_noise.copy_((0.01 * var).log())
            z = x[torch.randperm(x.shape[0], generator=generator)[: self.num_inducing].to(x.device)]
            if z.shape[0] < self.num_inducing:
                pad = torch.randn(self.num_inducing - z.shape[0], self.input_dim, generator=generator, dtype=torch.float64)
                z = torch.cat([z, pad.to(x.device)])
            self.set_inducing(z)

    def set_inducing(self, z: torch.Tensor) -> None:
        """Replace ``Z`` (``(M', D)``; the module then has ``M'`` inducing inputs)."""
        with torch.no_grad():
            self.inducing = nn.Parameter(z.detach().to(torch.float64).clone())
            m = self.inducing.shape[0]
            self.beta = torch.zeros(m, self.output_dim, dtype=torch.float64, device=z.device)
            self.variance_matrix = torch.zeros(m, m, dtype=torch.float64, device=z.device)
            self.kzz_inverse = torch.zeros(m, m, dtype=torch.float64, device=z.device)

    def curb_penalty(self, input_std: torch.Tensor, *, max_lengthscale: float = 100.0, max_snr: float = 500.0,
                     power: int = 30) -> torch.Tensor:
        """PILCO's hyperparameter curb (Deisenroth's ``hypCurb``): a steep wall where a lengthscale leaves
        ``input_std * [1 / max_lengthscale, max_lengthscale]`` or the signal-to-noise ratio ``sf / sigma`` exceeds
        ``max_snr``. Nearly noiseless data (a deterministic simulator) otherwise drive the fit to huge signal
        variances and lengthscales, where the moment matching loses positive definiteness to round-off. Inputs
        that are constant in the data are not curbed."""
        varies = input_std > 1e-8  # an input constant in the data has no scale to curb its lengthscale against
        log_ls = self.log_lengthscale - torch.where(varies, input_std, torch.ones_like(input_std)).log()
        penalty = ((log_ls / math.log(max_lengthscale)) ** power * varies).sum()
        log_snr = 0.5 * (self.log_signal_variance - self.noise.log())
        return penalty + (log_snr / math.log(max_snr)) ** power

    def fit(self, x: torch.Tensor, y: torch.Tensor, *, iterations: int = 1000, initialize: bool = True,
            curb: bool = False, generator: torch.Generator | None = None) -> list[float]:
        """Maximise :meth:`elbo` with L-BFGS (strong Wolfe line search) for at most ``iterations`` iterations, from
        :meth:`initialize` (or from the current values, ``initialize=False``), then cache the posterior. The best
        point evaluated is kept; a line-search step to where ``K(Z, Z)`` cannot be factorised ends the fit there.
        ``curb``: minus :meth:`curb_penalty` (on the inputs' std) is added to the bound. Returns the objective
        at each evaluation."""
        x, y = self._check(x, y)
        bad = nonfinite_rows(x, y)
        if len(bad):
            raise ValueError(f"SparseGP.fit: {len(bad)} of {len(x)} rows hold NaN or inf (rows "
                             f"{', '.join(map(str, bad[:10].tolist()))}{', ...' if len(bad) > 10 else ''}): drop them first")
        if initialize:
            self.initialize(x, y, generator=generator)
        params = [self.log_lengthscale, self.log_signal_variance, self.log_noise, self.inducing]
        trace: list[float] = []
        input_std = x.std(0) if x.shape[0] > 1 else torch.ones(self.input_dim, dtype=torch.float64, device=x.device)

        def loss():
            objective = self.elbo(x, y)
            if curb:
                objective = objective - self.curb_penalty(input_std)
            if torch.isfinite(objective):
                trace.append(float(objective.detach()))
                report("model_fit", evaluation=len(trace), objective=trace[-1])  # a run's progress bar shows it
            return -objective / y.numel()

        # a line-search step to hyperparameters where K(Z, Z) is numerically singular stops at the best point
        minimize_keep_best(params, loss, max_iter=iterations, tolerance_grad=1e-7, tolerance_change=1e-12, history_size=50)
        self.update_posterior(x, y)
        return trace

    @torch.no_grad()
    def update_posterior(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Cache ``beta`` and the variance matrix for the current hyperparameters and data."""
        x, y = self._check(x, y)
        chol, a, chol_b = self._factors(x)
        noise = self.noise
        c = torch.linalg.solve_triangular(chol_b, a @ y, upper=False) / noise.sqrt()
        # beta = L^-T LB^-T c; the variance matrix = Kzz^-1 - (Kzz + Kzx Kxz / noise)^-1 = L^-T (I - B^-1) L^-1
        beta = torch.linalg.solve_triangular(chol.mT, torch.linalg.solve_triangular(chol_b.mT, c, upper=True), upper=True)
        l_inv = torch.linalg.solve_triangular(chol, torch.eye(chol.shape[0], dtype=x.dtype, device=x.device), upper=False)
        lb_inv_l_inv = torch.linalg.solve_triangular(chol_b, l_inv, upper=False)
        self.beta = beta
        self.kzz_inverse = l_inv.mT @ l_inv
        self.variance_matrix = self.kzz_inverse - lb_inv_l_inv.mT @ lb_inv_l_inv

    # ---- prediction -----------------------------------------------------------------------------------------
    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean ``(..., E)`` and latent variance ``(..., 1)`` (shared by the outputs; add
        :attr:`noise` for a new observation) at points ``x`` ``(..., D)``."""
        k = self.kernel(x.to(torch.float64), self.inducing)
        var = self.signal_variance - ((k @ self.variance_matrix) * k).sum(-1, keepdim=True)
        return k @ self.beta, var

    def moment_match(self, mean: torch.Tensor, cov: torch.Tensor, *, variance: str = "posterior"
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The prediction's moments at a Gaussian input ``x ~ N(mean, cov)`` (``(D,)``, ``(D, D)``): the mean
        ``(E,)``, the covariance ``(E, E)`` of the latent function and ``cov(x, f)`` ``(D, E)``. Exact for the SE
        kernel (Deisenroth and Rasmussen 2011, Eqs. 14-23, on the inducing inputs), with ``variance="posterior"``:
        the diagonal then holds the expected posterior variance ``E[var f(x)]`` (add :attr:`noise` for an
        observation). ``variance="conditional"`` puts ``max(sf2 - tr(Kzz^-1 Q), 0)`` there instead, the variance of
        ``f`` given the inducing outputs only, which leaves out their own uncertainty: what MBBL's PILCO computed
        (its moment map was never given the posterior's correction)."""
        if variance not in ("posterior", "conditional"):
            raise ValueError(f"unknown variance {variance!r}; valid: posterior, conditional")
        d = self.input_dim
        eye = torch.eye(d, dtype=torch.float64, device=mean.device)
        lengthscale2 = self.lengthscale.square()
        sf2 = self.signal_variance
        nu = self.inducing - mean  # (M, D)
        # mean: q_i = sf2 |cov diag(l)^-2 + I|^-1/2 exp(-nu_i' (cov + diag(l^2))^-1 nu_i / 2)
        cov_plus = cov + torch.diag(lengthscale2)
        t = torch.linalg.solve(cov_plus, nu.mT).mT  # (M, D): (cov + L)^-1 nu_i
        log_det = torch.linalg.slogdet(cov / lengthscale2 + eye)[1]
        q = sf2 * torch.exp(-0.5 * (nu * t).sum(-1) - 0.5 * log_det)
        out_mean = q @ self.beta
        cross = cov @ t.mT @ (q.unsqueeze(-1) * self.beta)  # cov(x, f) = cov (cov + L)^-1 sum_i beta_i q_i nu_i
        # second moments: Q_ij = k(z_i, m) k(z_j, m) |R|^-1/2 exp(z_ij' R^-1 cov z_ij / 2), R = 2 cov L^-1 + I
        zeta = nu / lengthscale2  # L^-1 nu_i
        log_k = sf2.log() - 0.5 * (nu * zeta).sum(-1)
        r = 2 * cov / lengthscale2 + eye
        r_inv_cov = torch.linalg.solve(r, cov)
        r_inv_cov = 0.5 * (r_inv_cov + r_inv_cov.mT)  # symmetric in exact arithmetic: (2 L^-1 + cov^-1)^-1
        a = zeta @ r_inv_cov
        quad = (a * zeta).sum(-1)
        exponent = (log_k + 0.5 * quad).unsqueeze(-1) + (log_k + 0.5 * quad).unsqueeze(-2) + a @ zeta.mT
        big_q = torch.exp(exponent - 0.5 * torch.linalg.slogdet(r)[1])
        out_cov = self.beta.mT @ big_q @ self.beta - out_mean.unsqueeze(-1) * out_mean.unsqueeze(-2)
        if variance == "posterior":
            model_variance = sf2 - (self.variance_matrix * big_q).sum()
        else:
            model_variance = (sf2 - (self.kzz_inverse * big_q).sum()).clamp_min(0)
        out_cov = out_cov + model_variance * torch.eye(self.output_dim, dtype=torch.float64, device=mean.device)
        return out_mean, 0.5 * (out_cov + out_cov.mT), cross

    def _check(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.ndim != 2 or x.shape[1] != self.input_dim or y.ndim != 2 or y.shape[1] != self.output_dim or len(x) != len(y):
            raise ValueError(f"expected x (N, {self.input_dim}) and y (N, {self.output_dim}), got {tuple(x.shape)} and "
                             f"{tuple(y.shape)}")
        return x.to(torch.float64), y.to(torch.float64)


class SparseGPWorldModel(TensorDictModuleBase):
    """PILCO's dynamics model: a :class:`SparseGP` of the deltas ``o_{t+1} - o_t`` on ``[o_t, a_t]`` (raw units,
    float64), one SE-ARD kernel and one noise shared by the output dimensions, as MBBL's PILCO fitted it.

    The first :meth:`fit` starts from GPflow's defaults (unit lengthscales, signal and noise variance) with the
    inducing inputs at the data (padded with standard-normal rows when there are fewer points than inducing
    inputs) or at their k-means centres; later fits warm-start from the last one. :meth:`forward` writes the mean
    next observation (an ``ModelEnv`` can step on it); :meth:`moment_match` gives the delta's moments at a
    Gaussian ``[o, a]``.

    Args:
        observation_dim / action_dim: sizes of ``o`` and ``a``.
        num_inducing / min_noise / jitter: see :class:`SparseGP` (MBBL: 200, 1e-8, GPflow's 1e-6).
        variance: the model-uncertainty term of :meth:`moment_match` (see :meth:`SparseGP.moment_match`).
        curb: fit with PILCO's hyperparameter curb (:meth:`SparseGP.curb_penalty`); MBBL's fit had none.
        observation_key / action_key / next_observation_key: the entries read and written.

    Examples:
        >>> from tensordict import TensorDict
        >>> data = TensorDict(observation=torch.randn(50, 2), action=torch.randn(50, 1), batch_size=[50])
        >>> data["next", "observation"] = data["observation"] + 0.1 * data["action"]
        >>> model = SparseGPWorldModel(2, 1, num_inducing=20)
        >>> _ = model.fit(data, iterations=50)
        >>> model(data[:3])["next", "observation"].shape
        torch.Size([3, 2])
    """

    def __init__(self, observation_dim: int, action_dim: int, *, num_inducing: int = 200, min_noise: float = 1e-8,
                 jitter: float = 1e-6, variance: str = "posterior", curb: bool = False, observation_key: NestedKey = "observation",
                 action_key: NestedKey = "action", next_observation_key: NestedKey = ("next", "observation")):
        super().__init__()
        if variance not in ("posterior", "conditional"):
            raise ValueError(f"unknown variance {variance!r}; valid: posterior, conditional")
        self.observation_dim, self.action_dim, self.variance, self.curb = observation_dim, action_dim, variance, curb
        self.gp = SparseGP(observation_dim + action_dim, observation_dim, num_inducing=num_inducing,
                           min_noise=min_noise, jitter=jitter)
        self.register_buffer("fitted", torch.tensor(False))
        self.dropped_rows = 0  # transitions with NaN or inf that the last fit left out
        self.in_keys, self.out_keys = [observation_key, action_key], [next_observation_key]

    def _inputs(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if observation.shape[-1] != self.observation_dim or action.shape[-1] != self.action_dim:
            raise ValueError(f"expected observation (..., {self.observation_dim}) and action (..., {self.action_dim}), "
                             f"got {tuple(observation.shape)} and {tuple(action.shape)}")
        return torch.cat([observation, action.to(observation.dtype)], -1).to(torch.float64)

    def fit(self, data: TensorDictBase, *, iterations: int = 1000, generator: torch.Generator | None = None) -> list[float]:
        """Fit on the transitions of ``data`` (a flat TensorDict); returns the objective at each L-BFGS evaluation
        (the bound, minus the curb's penalty with ``curb``). Transitions holding a NaN or an inf are left out
        (counted in :attr:`dropped_rows`, with a warning)."""
        obs_key, act_key = self.in_keys
        obs = data.get(obs_key).reshape(-1, self.observation_dim).to(torch.float64)
        x = self._inputs(obs, data.get(act_key).reshape(-1, self.action_dim))
        y = data.get(self.out_keys[0]).reshape(-1, self.observation_dim).to(torch.float64) - obs
        bad = nonfinite_rows(x, y)
        self.dropped_rows = len(bad)
        if len(bad):  # one such row would make every prediction NaN (or the kernel matrix unfactorable)
            log.warning("SparseGPWorldModel.fit: dropped %d of %d transitions holding NaN or inf (rows %s)", len(bad),
                        len(x), ", ".join(map(str, bad[:10].tolist())) + (", ..." if len(bad) > 10 else ""))
            keep = torch.ones(len(x), dtype=torch.bool, device=x.device)
            keep[bad] = False
            x, y = x[keep], y[keep]
            if len(x) < 2:
                raise ValueError(f"SparseGPWorldModel.fit: {len(x)} finite transitions left of {len(keep)}: need at least 2")
        gp = self.gp
        if not bool(self.fitted):
            with torch.no_grad():  # GPflow's defaults
                gp.log_lengthscale.zero_()
                gp.log_signal_variance.zero_()
                gp.log_noise.copy_(torch.tensor(1.0 - gp.min_noise, dtype=torch.float64).log())
            m = gp.num_inducing
            if x.shape[0] <= m:
                pad = torch.randn(m - x.shape[0], x.shape[1], generator=generator, dtype=torch.float64).to(x.device)
                gp.set_inducing(torch.cat([x, pad]))
            else:
                gp.set_inducing(kmeans(x, m, generator=generator))
        trace = gp.fit(x, y, iterations=iterations, initialize=False, curb=self.curb)
        self.fitted.fill_(True)
        return trace

    def predict(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The mean next observation, in the observation's dtype."""
        delta, _ = self.gp.predict(self._inputs(observation, action))
        return observation + delta.to(observation.dtype)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs_key, act_key = self.in_keys
        tensordict.set(self.out_keys[0], self.predict(tensordict.get(obs_key), tensordict.get(act_key)))
        return tensordict

    def moment_match(self, mean: torch.Tensor, cov: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The delta's mean ``(D,)``, covariance ``(D, D)`` and ``cov([o, a], delta)`` ``(D + A, D)`` at
        ``[o, a] ~ N(mean, cov)``."""
        return self.gp.moment_match(mean, cov, variance=self.variance)
