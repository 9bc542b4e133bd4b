"""TRPO: a TorchRL loss module with the natural-gradient update (conjugate gradient + line search)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator

from torchrl_mbrl.objectives.natural_gradient import (
    check_step_settings, conjugate_gradient, fisher_vector_product, natural_gradient_step,
)

__all__ = ["TRPOLoss", "conjugate_gradient"]


class TRPOLoss(LossModule):
    """Trust Region Policy Optimization (Schulman et al. 2015, https://arxiv.org/abs/1502.05477).

    :meth:`update_actor` performs one natural-gradient step on the actor: the gradient ``g`` of the
    surrogate ``mean(ratio * A) + entropy_coeff * entropy`` (``ratio = pi(a|s) / pi_old(a|s)``, ``pi_old``
    the policy at the call), the direction ``s = F^-1 g`` by ``cg_iters`` conjugate-gradient iterations
    with Fisher-vector products through the Hessian of the mean KL (plus ``damping``), the step
    ``sqrt(2 max_kl / s^T F s) s``, and a backtracking line search that accepts the first fraction whose
    surrogate improves and whose mean ``KL(pi_old || pi)`` is at most ``max_kl`` (else the actor is left
    unchanged). :meth:`forward` returns ``loss_critic`` (value regression, to be minimised by any
    optimiser) and ``loss_objective`` (the negative surrogate, for logging), so one module serves real
    collector batches and imagined trajectories alike. Advantages come from the value estimator
    (:meth:`make_value_estimator`, GAE by default) when the batch has none.

    The actor must be a probabilistic TorchRL actor (``get_dist``) whose distributions have a registered
    ``torch.distributions.kl_divergence`` (e.g. ``IndependentNormal``).

    Args:
        actor_network: the policy.
        critic_network: the state-value function (writes ``state_value``).
        max_kl: trust-region radius on the mean KL.
        damping: added to the Fisher-vector products.
        cg_iters: conjugate-gradient iterations.
        max_backtracks / backtrack_ratio: the line search (fractions ``ratio^0 .. ratio^(max_backtracks-1)``).
        kl_tolerance / accept_ratio: the line search's acceptance rule (see
            :func:`~torchrl_mbrl.objectives.natural_gradient_step`).
        entropy_coeff: entropy bonus in the surrogate (SLBO: 0.005).
        critic_coeff: weight of ``loss_critic``.
        normalize_advantage: standardise advantages per batch.

    Examples:
        >>> from tensordict.nn import NormalParamExtractor
        >>> from torchrl.modules import IndependentNormal, ProbabilisticActor
        >>> net = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(3, 2), NormalParamExtractor()),
        ...                        in_keys=["observation"], out_keys=["loc", "scale"])
        >>> actor = ProbabilisticActor(net, in_keys=["loc", "scale"], distribution_class=IndependentNormal, return_log_prob=True)
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["state_value"])
        >>> loss = TRPOLoss(actor, critic)
        >>> batch = actor(TensorDict(observation=torch.randn(64, 3), batch_size=[64]))
        >>> batch["advantage"] = batch["action"].squeeze(-1)  # reward larger actions
        >>> batch["value_target"] = torch.zeros(64, 1)
        >>> stats = loss.update_actor(batch)
        >>> bool(stats["kl"] <= 0.01) and bool(stats["improvement"] > 0)
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read. ``advantage`` / ``value_target``: written by the value estimator; ``value``: the
        critic's output; ``action``; ``reward``, ``done``, ``terminated``: for the value estimator."""

        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda, ValueEstimators.GAE)

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        *,
        max_kl: float = 0.01,
        damping: float = 0.1,
        cg_iters: int = 10,
        max_backtracks: int = 10,
        backtrack_ratio: float = 0.5,
        kl_tolerance: float = 1.0,
        accept_ratio: float = 0.0,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 1.0,
        normalize_advantage: bool = True,
    ):
        super().__init__()
        check_step_settings(max_kl, damping, cg_iters, max_backtracks, backtrack_ratio, kl_tolerance, accept_ratio)
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.max_kl, self.damping, self.cg_iters = max_kl, damping, cg_iters
        self.max_backtracks, self.backtrack_ratio = max_backtracks, backtrack_ratio
        self.kl_tolerance, self.accept_ratio = kl_tolerance, accept_ratio
        self.entropy_coeff, self.critic_coeff = entropy_coeff, critic_coeff
        self.normalize_advantage = normalize_advantage

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                advantage=self.tensor_keys.advantage,
                value_target=self.tensor_keys.value_target,
                value=self.tensor_keys.value,
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                terminated=self.tensor_keys.terminated,
            )

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys={
                "advantage": self.tensor_keys.advantage,
                "value": self.tensor_keys.value,
                "value_target": self.tensor_keys.value_target,
                "reward": self.tensor_keys.reward,
                "done": self.tensor_keys.done,
                "terminated": self.tensor_keys.terminated,
            },
            **hp,
        )
        return self

    # ---- pieces -------------------------------------------------------------------------------------------
    def _advantage(self, tensordict: TensorDictBase) -> torch.Tensor:
        adv = tensordict.get(self.tensor_keys.advantage, None)
        if adv is None:
            with torch.no_grad():
                self.value_estimator(tensordict, params=None, target_params=None)
            adv = tensordict.get(self.tensor_keys.advantage)
        adv = adv.reshape(tensordict.batch_size).detach()
        if self.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / adv.std().clamp_min(1e-8)
        return adv

    def _dist(self, tensordict: TensorDictBase):
        return self.actor_network.get_dist(tensordict.copy())

    def surrogate(self, tensordict: TensorDictBase, old_log_prob: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
        """``mean(exp(log pi - log pi_old) * A) + entropy_coeff * mean entropy`` at the current actor."""
        dist = self._dist(tensordict)
        log_prob = dist.log_prob(tensordict.get(self.tensor_keys.action))
        value = (torch.exp(log_prob - old_log_prob) * advantage).mean()
        if self.entropy_coeff:
            value = value + self.entropy_coeff * dist.entropy().mean()
        return value

    def mean_kl(self, tensordict: TensorDictBase, old_dist) -> torch.Tensor:
        """Mean ``KL(pi_old || pi)`` over the batch at the current actor."""
        return torch.distributions.kl_divergence(old_dist, self._dist(tensordict)).mean()

    def fisher_vector_product(self, tensordict: TensorDictBase, old_dist, vector: torch.Tensor) -> torch.Tensor:
        """``(F + damping I) v`` with ``F`` the Hessian of the mean KL at ``pi = pi_old`` (the Fisher)."""
        params = [p for p in self.actor_network.parameters() if p.requires_grad]
        return fisher_vector_product(params, lambda: self.mean_kl(tensordict, old_dist), vector, damping=self.damping)

    # ---- the update ---------------------------------------------------------------------------------------
    def update_actor(self, tensordict: TensorDictBase) -> TensorDict:
        """One TRPO step on the actor, in place (:func:`~torchrl_mbrl.objectives.natural_gradient_step`).
        Returns detached diagnostics: ``surrogate`` before the step, ``improvement``, ``kl`` after it,
        ``step_fraction`` (0: rejected) and ``expected_improvement``."""
        advantage = self._advantage(tensordict).reshape(-1)  # GAE runs along the time (last) dimension first
        tensordict = tensordict.reshape(-1)
        with torch.no_grad():
            old_dist = self._dist(tensordict)
            old_log_prob = old_dist.log_prob(tensordict.get(self.tensor_keys.action))
        stats = natural_gradient_step(
            list(self.actor_network.parameters()),
            lambda: self.surrogate(tensordict, old_log_prob, advantage),
            lambda: self.mean_kl(tensordict, old_dist),
            max_kl=self.max_kl, damping=self.damping, cg_iters=self.cg_iters,
            max_backtracks=self.max_backtracks, backtrack_ratio=self.backtrack_ratio,
            kl_tolerance=self.kl_tolerance, accept_ratio=self.accept_ratio,
        )
        return TensorDict(stats, batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """``loss_critic`` (0.5 * critic_coeff * MSE to the value target) and the detached
        ``loss_objective`` (negative surrogate at ratio 1 plus entropy bonus) for logging."""
        advantage = self._advantage(tensordict).reshape(-1)
        flat = tensordict.reshape(-1)
        target = flat.get(self.tensor_keys.value_target).detach()
        value = self.critic_network(flat.copy()).get(self.tensor_keys.value)
        out = {"loss_critic": 0.5 * self.critic_coeff * (value - target).pow(2).mean()}
        with torch.no_grad():
            dist = self._dist(flat)
            log_prob = dist.log_prob(flat.get(self.tensor_keys.action))
            out["loss_objective"] = -self.surrogate(flat, log_prob, advantage)
            out["entropy"] = dist.entropy().mean()
        return TensorDict(out, batch_size=[])
