"""MB-MPO's meta-objective: MAML with a TRPO outer step, over tasks that are ensemble members.

Model-Based Meta-Policy-Optimization, Clavera et al. 2018, https://arxiv.org/abs/1809.05214. Each task k
adapts the meta-policy theta by one policy-gradient step on its pre-update rollouts,
``theta'_k = theta + alpha grad_theta mean(log pi_theta(a|s) A)``, and the outer step maximises the mean over
tasks of the post-update rollouts' surrogate ``mean(pi_theta'_k(a|s) / pi_old'_k(a|s) A)`` within a mean KL
between the adapted policies before and after the step. The outer gradient flows through the inner step
(second order) unless ``first_order=True``.

Tasks are vectorised: the policy network runs as a function of its parameters (``torch.func.functional_call``)
under ``vmap`` over a leading task dimension, so the K adaptations and K post-update evaluations are one call
each, not a loop over tasks.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch.func import functional_call, grad, vmap
from torchrl.objectives import LossModule

from torchrl_mbrl.modules.actors import gaussian_log_prob, gaussian_network
from torchrl_mbrl.objectives.natural_gradient import check_step_settings, natural_gradient_step

__all__ = ["MAMLTRPOLoss"]

class MAMLTRPOLoss(LossModule):
    """The MAML-TRPO meta-objective over tasks, as a TorchRL loss module.

    Batches carry a leading task dimension K: ``pre`` (rollouts of the meta-policy, one slice per task) and
    ``post`` (rollouts of each task's adapted policy, recorded with their ``loc`` and ``scale``), both with
    ``observation``, ``action`` and ``advantage``. Advantages are standardised per task, as the original
    sampler did.

    * :meth:`adapt` returns the adapted parameters of every task, a TensorDict of batch ``[K]`` keyed by the
      network's parameter names; :class:`~torchrl_mbrl.collectors.ImaginedCollector` and
      :class:`~torchrl_mbrl.modules.TaskCyclingPolicy` act with them.
    * :meth:`update` takes one outer natural-gradient step on the meta-policy, in place, through
      :func:`~torchrl_mbrl.objectives.natural_gradient_step` with closures that redo the adaptation at every
      evaluation (so the line search and the Fisher-vector products see the adapted policies move).
    * :meth:`forward` returns the detached ``loss_objective`` (the negative outer surrogate) and ``kl``.

    Args:
        actor: the meta-policy (:func:`~torchrl_mbrl.modules.gaussian_network` must accept it). Every parameter is adapted,
            the log-std included.
        inner_lr: alpha (MBBL: 5e-4; the original code: 1e-3).
        max_kl / damping / cg_iters / max_backtracks / backtrack_ratio / kl_tolerance: the outer step
            (the original: 0.01, 1e-5, 10, 15, 0.8, 1).
        first_order: drop the second-order term (the gradient of the inner gradient).

    The entries read are the loss's keys (``set_keys``; see ``_AcceptedKeys``).

    Examples:
        >>> from torchrl_mbrl.modules import gaussian_actor
        >>> actor = gaussian_actor(3, 1, hidden_sizes=(8,))
        >>> loss = MAMLTRPOLoss(actor, inner_lr=0.1)
        >>> pre = TensorDict(observation=torch.randn(4, 30, 3), action=torch.randn(4, 30, 1),
        ...                  advantage=torch.randn(4, 30), batch_size=[4, 30])
        >>> adapted = loss.adapt(pre)
        >>> adapted.batch_size, sorted(adapted.keys())[0]
        (torch.Size([4]), '0.0.bias')
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read: ``pre`` and ``post``, the pre- and post-update batches :meth:`forward` reads; in each,
        ``observation``, ``action``, ``advantage``; and, in post-update batches, the collecting policy's ``loc``
        and ``scale``."""

        pre: NestedKey = "pre"
        post: NestedKey = "post"
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        advantage: NestedKey = "advantage"
        loc: NestedKey = "loc"
        scale: NestedKey = "scale"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor: ProbabilisticTensorDictSequential,
        *,
        inner_lr: float = 5e-4,
        max_kl: float = 0.01,
        damping: float = 1e-5,
        cg_iters: int = 10,
        max_backtracks: int = 15,
        backtrack_ratio: float = 0.8,
        kl_tolerance: float = 1.0,
        first_order: bool = False,
    ):
        super().__init__()
        if inner_lr < 0:
            raise ValueError(f"inner_lr must be >= 0, got {inner_lr}")
        check_step_settings(max_kl, damping, cg_iters, max_backtracks, backtrack_ratio, kl_tolerance)
        self.actor_network = actor
        self.network = gaussian_network(actor)
        self.inner_lr, self.first_order = inner_lr, first_order
        self.step_settings = {"max_kl": max_kl, "damping": damping, "cg_iters": cg_iters,
                              "max_backtracks": max_backtracks, "backtrack_ratio": backtrack_ratio,
                              "kl_tolerance": kl_tolerance}

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    # ---- the policy as a function of its parameters -------------------------------------------------------
    def meta_parameters(self) -> dict[str, torch.nn.Parameter]:
        """theta: the network's trainable parameters, by name."""
        return {name: p for name, p in self.network.named_parameters() if p.requires_grad}

    def distribution(self, params: dict[str, torch.Tensor], observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loc, scale)`` of the policy with ``params`` (one task's) at ``observation``."""
        return functional_call(self.network, params, (observation,))

    def log_prob(self, params: dict[str, torch.Tensor], observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        loc, scale = self.distribution(params, observation)
        return gaussian_log_prob(action, loc, scale)

    def _task_tensors(self, batch: TensorDictBase, *keys) -> list[torch.Tensor]:
        """The entries of a ``[K, ...]`` batch flattened to ``(K, M, ...)``, advantages standardised per task."""
        k = batch.batch_size[0]
        out = []
        for key in keys:
            value = batch.get(key)
            if key == self.tensor_keys.advantage:
                value = value.reshape(k, -1)
                value = (value - value.mean(1, keepdim=True)) / (value.std(1, keepdim=True) + 1e-8)
            else:
                value = value.reshape(k, -1, value.shape[-1])
            out.append(value)
        return out

    # ---- the inner step -----------------------------------------------------------------------------------
    def _adapted(self, params: dict[str, torch.Tensor], pre: TensorDictBase) -> dict[str, torch.Tensor]:
        keys = self.tensor_keys
        obs, act, adv = self._task_tensors(pre, keys.observation, keys.action, keys.advantage)

        def objective(p, o, a, advantage):
            return (self.log_prob(p, o, a) * advantage).mean()

        grads = vmap(grad(objective), in_dims=(None, 0, 0, 0))(params, obs, act, adv)
        if self.first_order:
            grads = {name: g.detach() for name, g in grads.items()}
        return {name: params[name] + self.inner_lr * grads[name] for name in params}

    def adapt(self, pre: TensorDictBase) -> TensorDict:
        """Each task's adapted parameters (detached), a TensorDict of batch ``[K]`` keyed by parameter name."""
        with torch.enable_grad():
            adapted = self._adapted(self.meta_parameters(), pre)
        return TensorDict({name: p.detach() for name, p in adapted.items()}, batch_size=[pre.batch_size[0]])

    # ---- the outer step -----------------------------------------------------------------------------------
    def _outer(self, pre: TensorDictBase, post: TensorDictBase):
        """Closures of the outer surrogate and the mean KL, functions of the meta-parameters' current values."""
        keys = self.tensor_keys
        obs, act, old_loc, old_scale, adv = self._task_tensors(
            post, keys.observation, keys.action, keys.loc, keys.scale, keys.advantage)
        old_log_prob = gaussian_log_prob(act, old_loc, old_scale)

        def post_distribution():
            adapted = self._adapted(self.meta_parameters(), pre)
            return vmap(self.distribution)(adapted, obs)

        def surrogate():
            loc, scale = post_distribution()
            return (torch.exp(gaussian_log_prob(act, loc, scale) - old_log_prob) * adv).mean()

        def kl():  # KL(old adapted || new adapted), diagonal Gaussians, mean over every sample of every task
            loc, scale = post_distribution()
            per_dim = (scale / old_scale).log() + (old_scale.square() + (old_loc - loc).square()) / (2 * scale.square()) - 0.5
            return per_dim.sum(-1).mean()

        return surrogate, kl

    def update(self, pre: TensorDictBase, post: TensorDictBase) -> TensorDict:
        """One outer TRPO step on the meta-policy, in place. ``pre`` / ``post``: ``[K, ...]`` batches (see the
        class doc). Returns detached ``surrogate``, ``improvement``, ``kl``, ``step_fraction``,
        ``expected_improvement``."""
        if pre.batch_size[0] != post.batch_size[0]:
            raise ValueError(f"pre and post batches need the same tasks, got {pre.batch_size[0]} and {post.batch_size[0]}")
        surrogate, kl = self._outer(pre, post)
        with torch.enable_grad():
            stats = natural_gradient_step(list(self.meta_parameters().values()), surrogate, kl, **self.step_settings)
        return TensorDict(stats, batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """``tensordict`` holds the ``pre`` and ``post`` ``[K, ...]`` batches; the detached negative outer
        surrogate and KL at the current meta-parameters."""
        surrogate, kl = self._outer(tensordict.get(self.tensor_keys.pre), tensordict.get(self.tensor_keys.post))
        with torch.enable_grad():
            value, divergence = surrogate(), kl()
        return TensorDict({"loss_objective": -value.detach(), "kl": divergence.detach()}, batch_size=[])
