"""Exploration noise whose state lives in the module, so it can outlast an episode (SLBO's)."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_mbrl.seeding import generator

__all__ = ["OrnsteinUhlenbeckNoise"]


class OrnsteinUhlenbeckNoise(TensorDictModuleBase):
    """Adds an Ornstein-Uhlenbeck process ``x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, I)`` to the
    action, one step of the process per call.

    TorchRL's ``OrnsteinUhlenbeckProcessModule`` keeps the process in the collector's TensorDict and
    restarts it at every episode start (``is_init``). SLBO's code ran one process for the whole run, never
    reset; that is ``reset_on_init=False`` here, where the state is a buffer of the module (so checkpoints
    carry it). With ``reset_on_init=True`` rows whose ``is_init`` is set restart from ``mu``. Noise is added
    only while exploring (exploration type RANDOM, as inside a collector).

    Args:
        action_dim: size of the action.
        theta / sigma / mu / dt: the process (SLBO: 0.15, 0.3, 0, 1).
        reset_on_init: restart the process at episode starts (needs ``InitTracker``).
        seed: the module's own noise stream.
        action_key / is_init_key: the entries read and written; ``is_init`` is optional (``optional_in_keys``,
            read with ``reset_on_init`` only): rows without it keep their process.

    Examples:
        >>> from tensordict import TensorDict
        >>> noise = OrnsteinUhlenbeckNoise(2, seed=0)
        >>> td = noise(TensorDict(action=torch.zeros(2), batch_size=[]))
        >>> td["action"].shape, bool(td["action"].abs().sum() > 0)
        (torch.Size([2]), True)
    """

    def __init__(
        self,
        action_dim: int,
        *,
        theta: float = 0.15,
        sigma: float = 0.3,
        mu: float = 0.0,
        dt: float = 1.0,
        reset_on_init: bool = False,
        seed: int | None = None,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
    ):
        super().__init__()
        if theta < 0 or sigma < 0 or dt <= 0:
            raise ValueError(f"need theta >= 0, sigma >= 0, dt > 0; got {theta}, {sigma}, {dt}")
        self.theta, self.sigma, self.mu, self.dt = theta, sigma, mu, dt
        self.reset_on_init = reset_on_init
        self.in_keys = [action_key]
        self.optional_in_keys = [is_init_key] if reset_on_init else []  # read when present
        self.out_keys = [action_key]
        self.register_buffer("state", torch.full((action_dim,), float(mu)))
        self.generator = generator(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.out_keys[0])
        state = self.state
        if state.shape != action.shape:  # the first call fixes the process's shape to the action's batch
            state = state.expand(action.shape).clone()
        if self.reset_on_init:
            is_init = tensordict.get(self.optional_in_keys[0], None)
            if is_init is not None:
                state = torch.where(is_init.reshape(*action.shape[:-1], 1), torch.full_like(state, self.mu), state)
        noise = torch.randn(action.shape, generator=self.generator).to(state)
        state = state + self.theta * (self.mu - state) * self.dt + self.sigma * math.sqrt(self.dt) * noise
        self.state = state
        tensordict.set(self.out_keys[0], action + state.to(action.dtype))
        return tensordict

    def get_extra_state(self) -> dict:
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self.generator.set_state(state["generator"])

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        saved = state_dict.get(prefix + "state")
        if saved is not None:  # the process's shape is part of the saved state
            self.state = torch.empty_like(saved, device=self.state.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
