"""rllab's linear feature baseline as a TorchRL value module (ME-TRPO and MB-MPO used it)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_mbrl.finite import NonFiniteError

__all__ = ["LinearFeatureBaseline"]


class LinearFeatureBaseline(TensorDictModuleBase):
    """``V(o_t, t) = phi(o_t, t) . w``, a ridge regression on rllab's time-varying features
    ``phi = [clip(o, -c, c), clip(o, -c, c)^2, s, s^2, s^3, 1]`` with ``s = t / time_scale`` (``t`` the step
    within the episode), refitted in closed form on each batch by :meth:`fit`.

    It writes ``state_value`` like a value network, so TorchRL's ``GAE`` takes it as its ``value_network``
    (it reads ``observation`` and ``step_count`` of the root and of ``"next"``). :meth:`fit` solves
    ``(Phi^T Phi + reg I) w = Phi^T y`` for the targets ``y`` (by default ``value_target``: GAE's
    advantages plus the baseline, which is what ME-TRPO's sampler fitted); if the solution is not finite the
    regulariser is multiplied by 10, up to 5 times, as rllab did. Before the first fit it predicts 0. Features
    or targets with a NaN or inf are refused (:class:`~torchrl_mbrl.finite.NonFiniteError`): no regulariser
    makes such a system solvable, and the solver's own errors name nothing.

    Args:
        observation_dim: size of the observation.
        reg_coeff: the ridge coefficient (rllab: 1e-5).
        clip: observations are clipped to ``[-clip, clip]`` (rllab: 10).
        time_scale: steps per unit of the time features (rllab: 100).
        observation_key / step_count_key: the entries read.
        value_key: the entry written.
        target_key: the entry :meth:`fit` regresses on.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict(observation=torch.randn(4, 50, 3), step_count=torch.arange(50).expand(4, 50)[..., None],
        ...                 batch_size=[4, 50])
        >>> td["value_target"] = td["observation"][..., :1] ** 2 + 0.5
        >>> baseline = LinearFeatureBaseline(3)
        >>> baseline.fit(td)
        >>> torch.allclose(baseline(td)["state_value"], td["value_target"], atol=1e-3)
        True
    """

    def __init__(
        self,
        observation_dim: int,
        *,
        reg_coeff: float = 1e-5,
        clip: float = 10.0,
        time_scale: float = 100.0,
        observation_key: NestedKey = "observation",
        step_count_key: NestedKey = "step_count",
        value_key: NestedKey = "state_value",
        target_key: NestedKey = "value_target",
    ):
        super().__init__()
        if reg_coeff < 0 or clip <= 0 or time_scale <= 0:
            raise ValueError(f"need reg_coeff >= 0, clip > 0, time_scale > 0; got {reg_coeff}, {clip}, {time_scale}")
        self.observation_dim = observation_dim
        self.reg_coeff, self.clip, self.time_scale = reg_coeff, clip, time_scale
        self.in_keys = [observation_key, step_count_key]
        self.out_keys = [value_key]
        self.target_key = target_key
        self.register_buffer("coefficients", torch.zeros(2 * observation_dim + 4))

    def features(self, observation: torch.Tensor, step_count: torch.Tensor) -> torch.Tensor:
        """``(..., obs_dim), (..., 1) -> (..., 2 obs_dim + 4)``."""
        if observation.shape[-1] != self.observation_dim:
            raise ValueError(f"expected observations (..., {self.observation_dim}), got {tuple(observation.shape)}")
        o = observation.clamp(-self.clip, self.clip)
        s = step_count.to(o.dtype).reshape(*o.shape[:-1], 1) / self.time_scale
        return torch.cat([o, o * o, s, s * s, s * s * s, torch.ones_like(s)], -1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs_key, step_key = self.in_keys
        phi = self.features(tensordict.get(obs_key), tensordict.get(step_key))
        tensordict.set(self.out_keys[0], phi @ self.coefficients.to(phi.dtype).unsqueeze(-1))
        return tensordict

    @torch.no_grad()
    def fit(self, tensordict: TensorDictBase, targets: torch.Tensor | None = None) -> None:
        """Refit the coefficients on a batch (any batch shape): ``targets`` (default ``target_key``)."""
        obs_key, step_key = self.in_keys
        phi = self.features(tensordict.get(obs_key), tensordict.get(step_key)).reshape(-1, self.coefficients.numel())
        y = (tensordict.get(self.target_key) if targets is None else targets).reshape(-1, 1)
        if y.shape[0] != phi.shape[0]:
            raise ValueError(f"{y.shape[0]} targets for {phi.shape[0]} rows")
        solution = self.solve(phi, y, self.reg_coeff).squeeze(-1)
        if torch.isfinite(solution).all():  # else the last coefficients stay
            self.coefficients.copy_(solution.to(self.coefficients.dtype))

    @staticmethod
    def solve(phi: torch.Tensor, y: torch.Tensor, reg_coeff: float = 1e-5) -> torch.Tensor:
        """Ridge coefficients ``(..., F, 1)`` for features ``(..., M, F)`` and targets ``(..., M, 1)``, any
        leading (e.g. task) dimensions solved at once, in float64; the regulariser grows 10x, up to 5 times,
        while a solution is not finite (rllab's rule).

        Raises:
            NonFiniteError: a row of ``phi`` or ``y`` holds a NaN or inf (drop such rollouts before the fit:
                :func:`~torchrl_mbrl.collectors.imagined.drop_nonfinite_rollouts`).
        """
        bad = ~(torch.isfinite(phi).all(-1) & torch.isfinite(y).all(-1))
        if bool(bad.any()):  # MKL's lstsq fails on them with an internal assert that names nothing
            raise NonFiniteError(
                f"LinearFeatureBaseline fit: {int(bad.sum())} of {bad.numel()} rows hold a NaN or inf in their "
                "features (the observations) or targets (the returns); drop the non-finite rollouts before the fit"
            )
        phi, y = phi.double(), y.double()  # the normal equations are ill-conditioned in float32
        gram, moment = phi.transpose(-1, -2) @ phi, phi.transpose(-1, -2) @ y
        eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
        reg = reg_coeff
        for _ in range(5):
            solution = torch.linalg.lstsq(gram + reg * eye, moment).solution
            if torch.isfinite(solution).all():
                break
            reg *= 10
        return solution
