"""A policy that plays one task's adapted parameters per episode (MB-MPO's real-data collection)."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch.func import functional_call
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import ProbabilisticActor

from torchrl_mbrl.modules.actors import gaussian_log_prob, gaussian_network

__all__ = ["TaskCyclingPolicy"]

class TaskCyclingPolicy(TensorDictModuleBase):
    """Acts with task k's parameters for a whole episode and moves to task k+1 at the next episode start, so
    one TorchRL ``Collector`` of ``K x horizon`` steps collects one path per adapted policy (MB-MPO).

    The parameters are a TensorDict of batch ``[K]`` keyed by the Gaussian actor's network parameter names
    (:meth:`~torchrl_mbrl.objectives.MAMLTRPOLoss.adapt`); :meth:`set_task_params` replaces them. Until
    parameters are set it acts with the actor's own. Episode starts come from ``is_init`` (append TorchRL's
    ``InitTracker`` to the env); the first episode after :meth:`set_task_params` plays task 0 (TorchRL's
    ``Collector`` calls its policy once when it is built: set the parameters after building it). The action is sampled while exploring
    (inside a collector) and the mean otherwise; ``loc``, ``scale`` and ``action_log_prob`` are written too.
    The task position and parameters are part of ``state_dict()``, so a resumed run plays the same tasks.

    Examples:
        >>> from torchrl_mbrl.modules import gaussian_actor
        >>> actor = gaussian_actor(3, 1, hidden_sizes=(8,))
        >>> policy = TaskCyclingPolicy(actor)
        >>> td = TensorDict(observation=torch.zeros(3), is_init=torch.ones(1, dtype=torch.bool), batch_size=[])
        >>> policy(td)["action"].shape, policy.task
        (torch.Size([1]), 0)
    """

    def __init__(self, actor: ProbabilisticActor, *, observation_key: NestedKey = "observation",
                 action_key: NestedKey = "action", is_init_key: NestedKey = "is_init"):
        super().__init__()
        self.actor = actor
        self.network = gaussian_network(actor, observation_key)
        self.in_keys = [observation_key, is_init_key]
        self.out_keys = [action_key, "loc", "scale", "action_log_prob"]
        self.task_params: TensorDictBase | None = None
        self.task = -1  # advanced to 0 by the first episode start

    def set_task_params(self, task_params: TensorDictBase) -> None:
        """Play these K tasks from the next episode start on (detached copies), starting again at task 0."""
        self.task_params = task_params.detach().clone()
        self.task = -1

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs_key, init_key = self.in_keys
        is_init = tensordict.get(init_key, None)
        if is_init is None:
            raise KeyError(f"TaskCyclingPolicy needs {init_key!r} to see episode starts: append InitTracker to the env")
        if bool(is_init.any()):
            self.task += 1
        with torch.no_grad():
            obs = tensordict.get(obs_key)
            if self.task_params is None:
                loc, scale = self.network(obs)
            else:
                params = dict(self.task_params[self.task % self.task_params.batch_size[0]].items())
                loc, scale = functional_call(self.network, params, (obs,))
            explore = exploration_type() in (ExplorationType.RANDOM, None)
            action = loc + scale * torch.randn_like(loc) if explore else loc
            log_prob = gaussian_log_prob(action, loc, scale)
        tensordict.update({self.out_keys[0]: action, "loc": loc, "scale": scale, "action_log_prob": log_prob})
        return tensordict

    def get_extra_state(self) -> dict:
        return {"task": self.task, "task_params": None if self.task_params is None else self.task_params.to_dict()}

    def set_extra_state(self, state: dict) -> None:
        self.task = state["task"]
        params = state["task_params"]
        if params is not None:
            self.task_params = TensorDict(params, batch_size=[next(iter(params.values())).shape[0]])
        else:
            self.task_params = None
