"""GPS's neural policy: an MLP mean over fixed input whitening, a state-independent diagonal covariance."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

__all__ = ["GuidedPolicyActor", "GuidedPolicyNetwork"]


class GuidedPolicyNetwork(nn.Module):
    """``mean(o) = MLP((o - shift) * scale)`` with ReLU hidden layers (GPS's ``tf_network``: one of 40, weights
    drawn ``N(0, init_std^2)``, biases zero), and a diagonal action variance ``variance`` set by the S-step.

    The whitening (``scale``, ``shift``) is fixed from the first training set it sees
    (:meth:`set_whitening`), as the original computed it once.

    Args:
        observation_dim / action_dim: the sizes.
        hidden_sizes: the ReLU layers' widths.
        init_std: the initial weights' standard deviation.
        init_variance: the action variance before the first S-step (GPS's ``init_var``: 0.1).
    """

    def __init__(self, observation_dim: int, action_dim: int, *, hidden_sizes: tuple[int, ...] = (40,),
                 init_std: float = 0.01, init_variance: float = 0.1):
        super().__init__()
        sizes = (observation_dim, *hidden_sizes, action_dim)
        layers: list[nn.Module] = []
        for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            linear = nn.Linear(n_in, n_out)
            nn.init.normal_(linear.weight, std=init_std)
            nn.init.zeros_(linear.bias)
            layers += [linear] if i == len(sizes) - 2 else [linear, nn.ReLU()]
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("scale", torch.ones(observation_dim))
        self.register_buffer("shift", torch.zeros(observation_dim))
        self.register_buffer("whitened", torch.tensor(False))
        self.register_buffer("variance", torch.full((action_dim,), float(init_variance)))

    def set_whitening(self, observations: torch.Tensor) -> None:
        """Whiten by these observations' mean and standard deviation (floored at 1e-3), once."""
        if bool(self.whitened):
            return
        flat = observations.reshape(-1, observations.shape[-1]).to(self.scale.dtype)
        self.scale.copy_(1.0 / flat.std(0, unbiased=False).clamp_min(1e-3))
        self.shift.copy_(flat.mean(0))
        self.whitened.fill_(True)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """The action mean."""
        dtype = self.scale.dtype
        return self.mlp((observation.to(dtype) - self.shift) * self.scale)

    @property
    def covariance(self) -> torch.Tensor:
        return torch.diag(self.variance)


class GuidedPolicyActor(TensorDictModuleBase):
    """Acts with a :class:`GuidedPolicyNetwork`: ``action = mean(o) + sqrt(variance) * noise`` (GPS's
    ``TfPolicy.act``), the mean alone without a ``noise`` entry or under ``ExplorationType.DETERMINISTIC``."""

    def __init__(self, network: GuidedPolicyNetwork, *, observation_key="observation", noise_key="noise", action_key="action"):
        super().__init__()
        self.network = network
        self.observation_key, self.noise_key, self.action_key = observation_key, noise_key, action_key
        self.in_keys, self.out_keys = [observation_key, noise_key], [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        action = self.network(obs)
        noise = tensordict.get(self.noise_key, None)
        if noise is not None and exploration_type() != ExplorationType.DETERMINISTIC:
            action = action + self.network.variance.sqrt() * noise.to(action.dtype)
        tensordict.set(self.action_key, action.to(obs.dtype))
        return tensordict
