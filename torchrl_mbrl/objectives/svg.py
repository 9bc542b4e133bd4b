"""SVG(1) with experience replay: the policy's one-step value gradient through a learned Gaussian model, on
replayed real transitions whose noise is inferred (Heess et al. 2015, Algorithm 4)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import LossModule

from torchrl_mbrl.modules.actors import gaussian_log_prob, gaussian_network
from torchrl_mbrl.modules.world_model import EnsembleWorldModel

__all__ = ["SVG1Loss", "gaussian_kl"]


def gaussian_kl(loc_p: torch.Tensor, scale_p: torch.Tensor, loc_q: torch.Tensor, scale_q: torch.Tensor) -> torch.Tensor:
    """``KL(N(loc_p, scale_p^2) || N(loc_q, scale_q^2))`` of diagonal Gaussians, summed over the last dimension."""
    ratio = (scale_p / scale_q).square()
    return 0.5 * (ratio + ((loc_p - loc_q) / scale_q).square() - 1 - ratio.log()).sum(-1)


class SVG1Loss(LossModule):
    """SVG(1)-ER on a batch of replayed transitions ``(s, a, r, s', log pi_b(a|s))``.

    The policy is a Gaussian ``a = mu(s) + sigma(s) eta`` and the model a Gaussian ``s' = f(s, a) + sigma_f(s, a) xi``
    (a one-member probabilistic :class:`~torchrl_mbrl.modules.EnsembleWorldModel`). The noise that produced each
    stored transition is inferred, ``eta = (a - mu(s)) / sigma(s)`` and ``xi = (s' - f(s, a)) / sigma_f(s, a)``,
    and held fixed, so the re-parameterised action and next state equal the stored ones while their gradients
    flow to the policy (:meth:`replay`). With ``w = min(pi(a|s) / pi_b(a|s), max_importance_weight)``:

    - ``loss_actor = -mean(w [r(s, a) + gamma (1 - done) V(s')]) + kl_coeff mean(KL(pi_b(.|s) || pi(.|s)))``,
      differentiated through ``a`` and ``s'`` only: the value network's and the model's parameters are held
      fixed in this term, and ``r`` is the suite's analytic reward;
    - ``loss_value = mean(w (V(s) - r - gamma (1 - done) V_target(s'))^2) / 2``, importance-weighted TD(0)
      against the target network (``target_value_network_params``, moved by ``torchrl.objectives.SoftUpdate``).

    The weights are computed without gradient. The KL penalty keeps the policy near the behaviour policies of
    the batch (their ``loc`` / ``scale`` are stored with each transition).

    Args:
        actor_network: an unsquashed Gaussian actor writing ``loc`` and ``scale``
            (:func:`~torchrl_mbrl.modules.gaussian_actor`).
        value_network: ``V(s)``, a TensorDictModule reading the observation and writing ``state_value``.
        model: the one-step Gaussian model (``model.mean_std``), fitted elsewhere.
        reward: ``r(o, a) -> (..., 1)``, differentiable in ``a`` (:class:`~torchrl_mbrl.envs.RewardFunction`).
        gamma: discount.
        max_importance_weight: the clip of ``w`` (Heess et al.: 5).
        kl_coeff: weight of the KL penalty (MBBL: 0.001).
        model_member: the member of ``model`` to use (default: its only one).

    Examples:
        >>> from torchrl_mbrl.envs import RewardFunction
        >>> from torchrl_mbrl.modules import EnsembleWorldModel, gaussian_actor, value_network
        >>> from torchrl_mbrl.suite import env_spec
        >>> actor = gaussian_actor(3, 1, state_dependent_std=True)
        >>> model = EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(16,), probabilistic=True)
        >>> loss = SVG1Loss(actor, value_network(3), model, RewardFunction(env_spec("Pendulum")))
        >>> batch = actor(TensorDict(observation=torch.randn(8, 3), batch_size=[8]))
        >>> batch["next"] = TensorDict(observation=torch.randn(8, 3), reward=torch.randn(8, 1),
        ...                            terminated=torch.zeros(8, 1, dtype=torch.bool), batch_size=[8])
        >>> sorted(k for k in loss(batch).keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_kl', 'loss_value']
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read from each replayed transition: the start observation, the action taken, the behaviour
        policy's log-probability of it and its ``loc`` / ``scale``, and what the env returned; ``value`` is the
        entry the value network writes."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        sample_log_prob: NestedKey = "action_log_prob"
        behavior_loc: NestedKey = "loc"
        behavior_scale: NestedKey = "scale"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")
        terminated: NestedKey = ("next", "terminated")
        value: NestedKey = "state_value"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticActor,
        value_network: TensorDictModule,
        model: EnsembleWorldModel,
        reward: torch.nn.Module,
        *,
        gamma: float = 0.99,
        max_importance_weight: float = 5.0,
        kl_coeff: float = 1e-3,
        model_member: int | None = None,
    ):
        super().__init__()
        if not 0 <= gamma <= 1 or max_importance_weight <= 0 or kl_coeff < 0:
            raise ValueError(f"need gamma in [0, 1], max_importance_weight > 0 and kl_coeff >= 0; got {gamma}, "
                             f"{max_importance_weight}, {kl_coeff}")
        self.policy = gaussian_network(actor_network, self.tensor_keys.observation)  # observation -> (loc, scale)
        self.convert_to_functional(actor_network, "actor_network")
        self.convert_to_functional(value_network, "value_network", create_target_params=True)
        self.model, self.reward = model, reward
        self.model_member = model_member
        self.gamma, self.max_importance_weight, self.kl_coeff = gamma, max_importance_weight, kl_coeff

    def _value(self, observation: torch.Tensor, params: TensorDictBase) -> torch.Tensor:
        """``V(observation)`` with ``params`` swapped in (``value_network_params``, their detached view, or the target's)."""
        # the value network reads its own in-key: the loss's observation key names the batch's entry only
        td = TensorDict({self.value_network.in_keys[0]: observation}, batch_size=observation.shape[:-1])
        with params.to_module(self.value_network):
            return self.value_network(td).get(self.tensor_keys.value)

    def replay(self, tensordict: TensorDictBase) -> TensorDict:
        """The stored transitions re-parameterised at the current policy: ``action = mu(s) + sigma(s) eta`` and
        ``next_observation = f(s, action) + sigma_f(s, action) xi`` with the inferred ``eta`` and ``xi``
        (written as ``action_noise`` and ``model_noise``). At the behaviour policy both equal the stored
        values; their gradients reach the policy's parameters (and not the model's)."""
        keys = self.tensor_keys
        obs, action = tensordict.get(keys.observation), tensordict.get(keys.action)
        next_obs = tensordict.get(keys.next_observation)
        loc, scale = self.policy(obs)
        eta = ((action - loc) / scale).detach()
        with torch.no_grad():
            mean, std = self.model.mean_std(obs, action, member=self.model_member)
            xi = (next_obs - mean) / std
        replayed = loc + scale * eta
        with TensorDict.from_module(self.model).detach().to_module(self.model):
            mean, std = self.model.mean_std(obs, replayed, member=self.model_member)
        return TensorDict(action=replayed, next_observation=mean + std * xi, loc=loc, scale=scale,
                          action_noise=eta, model_noise=xi, batch_size=obs.shape[:-1])

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        behaviour_log_prob = tensordict.get(keys.sample_log_prob)
        reward, next_obs = tensordict.get(keys.reward), tensordict.get(keys.next_observation)
        continues = 1.0 - tensordict.get(keys.terminated).to(obs.dtype)
        if reward.shape != continues.shape:
            raise ValueError(f"reward {tuple(reward.shape)} and terminated {tuple(continues.shape)} must have the same shape")

        replayed = self.replay(tensordict)
        loc, scale = replayed["loc"], replayed["scale"]
        with torch.no_grad():  # w = min(pi / pi_b, c), a constant of both losses
            log_ratio = gaussian_log_prob(tensordict.get(keys.action), loc, scale) - behaviour_log_prob.reshape(loc.shape[:-1])
            raw_weight = log_ratio.exp()
            weight = raw_weight.clamp(max=self.max_importance_weight).unsqueeze(-1)

        # the policy: the one-step value of the replayed action, through the fixed value network and model
        one_step = self.reward(obs, replayed["action"]) + self.gamma * continues * self._value(
            replayed["next_observation"], self.value_network_params.detach())
        kl = gaussian_kl(tensordict.get(keys.behavior_loc).detach(), tensordict.get(keys.behavior_scale).detach(), loc, scale)
        loss_actor = -(weight * one_step).mean()
        loss_kl = self.kl_coeff * kl.mean()

        # the value: importance-weighted TD(0) against the target network
        with torch.no_grad():
            target = reward + self.gamma * continues * self._value(next_obs, self.target_value_network_params)
        td_error = self._value(obs, self.value_network_params) - target
        loss_value = 0.5 * (weight * td_error.square()).mean()
        return TensorDict(
            loss_actor=loss_actor, loss_kl=loss_kl, loss_value=loss_value,
            importance_weight=weight.mean(), clip_fraction=(raw_weight > self.max_importance_weight).float().mean(),
            kl=kl.mean().detach(), td_error=td_error.abs().mean().detach(),
        )
