"""Policy and value networks of the model-free baselines and the Dyna recipes, as TorchRL modules."""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from tensordict.nn.distributions.continuous import AddStateIndependentNormalScale
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal

from torchrl_mbrl.modules.activations import activation_class

__all__ = ["deterministic_actor", "gaussian_actor", "gaussian_log_prob", "gaussian_network", "moment_controller_actor", "q_network",
           "reset_log_std", "value_network"]


def gaussian_actor(
    observation_dim: int,
    action_dim: int,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    squashed: bool = False,
    state_dependent_std: bool = False,
    init_log_std: float = 0.0,
    whitener: nn.Module | None = None,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> ProbabilisticActor:
    """A Gaussian policy: ``IndependentNormal`` (PPO/TRPO as MBBL ran them: unbounded, state-independent
    log-std starting at ``init_log_std``) or, with ``squashed=True``, ``TanhNormal`` within [-1, 1]
    (SAC, with a state-dependent std). Writes ``action``, ``loc``, ``scale`` and ``action_log_prob``.
    ``whitener`` (e.g. a :class:`~torchrl_mbrl.modules.RunningMoments` shared with the value network) is
    applied to the observation first.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = gaussian_actor(3, 1)
        >>> actor(TensorDict(observation=torch.zeros(5, 3), batch_size=[5]))["action"].shape
        torch.Size([5, 1])
    """
    act = activation_class(activation)
    if state_dependent_std or squashed:
        head = nn.Sequential(
            MLP(in_features=observation_dim, out_features=2 * action_dim, num_cells=list(hidden_sizes), activation_class=act),
            NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
        )
    else:
        head = nn.Sequential(
            MLP(in_features=observation_dim, out_features=action_dim, num_cells=list(hidden_sizes), activation_class=act),
            AddStateIndependentNormalScale(action_dim, scale_mapping="exp", init_value=init_log_std),
        )
    if whitener is not None:
        head = nn.Sequential(whitener, head)
    module = TensorDictModule(head, in_keys=[observation_key], out_keys=["loc", "scale"])
    if squashed:
        return ProbabilisticActor(
            module, in_keys=["loc", "scale"], out_keys=[action_key], distribution_class=TanhNormal,
            distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True,
        )
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=[action_key], distribution_class=IndependentNormal, return_log_prob=True
    )


_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def gaussian_log_prob(value: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``log N(value; loc, scale)`` summed over the last dimension: ``IndependentNormal.log_prob`` as plain tensor
    ops, for the functional and vmapped paths (MB-MPO's adaptation, tensor-level imagined rollouts)."""
    return (-0.5 * ((value - loc) / scale).square() - scale.log() - _HALF_LOG_2PI).sum(-1)


def gaussian_network(actor: ProbabilisticActor, observation_key: NestedKey = "observation") -> torch.nn.Module:
    """The network of a Gaussian ``ProbabilisticActor`` (``observation -> (loc, scale)``, ``IndependentNormal``),
    e.g. :func:`~torchrl_mbrl.modules.gaussian_actor`'s: what a functional view of the policy calls."""
    parts = list(getattr(actor, "module", ()))
    if len(parts) != 2 or getattr(parts[1], "distribution_class", None) is not IndependentNormal:
        raise TypeError("expected a ProbabilisticActor of one network writing loc and scale, with IndependentNormal "
                        "(torchrl_mbrl.modules.gaussian_actor)")
    head = parts[0]
    if list(head.in_keys) != [observation_key] or list(head.out_keys) != ["loc", "scale"]:
        raise TypeError(f"the actor's network must read {observation_key!r} and write loc, scale; it reads "
                        f"{head.in_keys} and writes {head.out_keys}")
    return head.module


@torch.no_grad()
def reset_log_std(actor: nn.Module, log_std: float = 0.0) -> None:
    """Set the state-independent log-std of a :func:`gaussian_actor` (unsquashed) back to ``log_std``, in
    place; ME-TRPO reset it to 0 before each policy phase, keeping the mean network.

    Examples:
        >>> actor = gaussian_actor(3, 2, init_log_std=-1.0)
        >>> reset_log_std(actor, 0.0)
        >>> from tensordict import TensorDict
        >>> actor(TensorDict(observation=torch.zeros(1, 3), batch_size=[1]))["scale"].tolist()
        [[1.0, 1.0]]
    """
    scales = [m for m in actor.modules() if isinstance(m, AddStateIndependentNormalScale)]
    if not scales or any(m.scale_mapping != "exp" for m in scales):
        raise ValueError("reset_log_std needs an actor with a state-independent, exp-mapped scale "
                         "(gaussian_actor(..., squashed=False, state_dependent_std=False))")
    for module in scales:
        module.state_independent_scale.fill_(log_std)


def deterministic_actor(
    observation_dim: int,
    action_dim: int,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDictModule:
    """``a = tanh(MLP(o))`` in [-1, 1] (TD3)."""
    net = nn.Sequential(
        MLP(in_features=observation_dim, out_features=action_dim, num_cells=list(hidden_sizes), activation_class=activation_class(activation)),
        nn.Tanh(),
    )
    return TensorDictModule(net, in_keys=[observation_key], out_keys=[action_key])


class _PointController(nn.Module):
    def __init__(self, controller: nn.Module):
        super().__init__()
        self.controller = controller

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        dtype = next(self.controller.parameters()).dtype
        obs = observation.to(dtype)
        zero_cov = obs.new_zeros(*obs.shape, obs.shape[-1])
        return self.controller(obs, zero_cov)[0].to(observation.dtype)


def moment_controller_actor(
    controller: nn.Module, *, observation_key: NestedKey = "observation", action_key: NestedKey = "action"
) -> TensorDictModule:
    """The deterministic policy of a moment-matching controller (``(mean, cov) -> (action mean, ...)``, e.g. TorchRL's
    ``RBFController``): its action mean at a point, ``cov = 0`` (PILCO acting in the real env).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.modules.models.rbf_controller import RBFController
        >>> actor = moment_controller_actor(RBFController(3, 1, 1.0, n_basis=5).double())
        >>> actor(TensorDict(observation=torch.zeros(4, 3), batch_size=[4]))["action"].dtype
        torch.float32
    """
    return TensorDictModule(_PointController(controller), in_keys=[observation_key], out_keys=[action_key])


class _Concat(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], -1))


def q_network(
    observation_dim: int,
    action_dim: int,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDictModule:
    """``Q(o, a)``, written to ``state_action_value`` (SAC, TD3)."""
    net = MLP(in_features=observation_dim + action_dim, out_features=1, num_cells=list(hidden_sizes), activation_class=activation_class(activation))
    return TensorDictModule(_Concat(net), in_keys=[observation_key, action_key], out_keys=["state_action_value"])


def value_network(
    observation_dim: int,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    whitener: nn.Module | None = None,
    observation_key: NestedKey = "observation",
) -> TensorDictModule:
    """``V(o)``, written to ``state_value`` (PPO, TRPO); ``whitener`` is applied to the observation first."""
    net = MLP(in_features=observation_dim, out_features=1, num_cells=list(hidden_sizes), activation_class=activation_class(activation))
    if whitener is not None:
        net = nn.Sequential(whitener, net)
    return TensorDictModule(net, in_keys=[observation_key], out_keys=["state_value"])
