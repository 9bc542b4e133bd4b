"""A policy that hands control from one named policy to another mid-run (MB-MF: planner, then a neural policy)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["SwitchPolicy"]


class SwitchPolicy(TensorDictModuleBase):
    """Calls the active one of several named policies, so one TorchRL ``Collector`` (one env, one RNG stream, one
    episode in progress) runs through every phase of a run: :meth:`switch` hands control over between batches.

    Its ``out_keys`` are the union of the policies' (in the order given). A TorchRL collector lays out its
    batches from the keys its policy writes when it is built, so every call writes all of them: an entry the
    active policy does not write is filled with zeros of the shape its writer gives it (e.g. an MPC planner
    writes no ``action_log_prob``, so a batch it acted in carries zeros there). The shape is learned from the
    writer's first output, or from one deterministic call of the writer (``ExplorationType.DETERMINISTIC``,
    so a stochastic actor draws nothing) when the first call is another policy's. The active name is part of
    ``state_dict()``, so a resumed run continues with the policy that was acting.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_mbrl.modules import gaussian_actor
        >>> actor = gaussian_actor(3, 1, hidden_sizes=(8,))
        >>> from tensordict.nn import TensorDictModule
        >>> expert = TensorDictModule(lambda o: o[..., :1] * 0, in_keys=["observation"], out_keys=["action"])
        >>> policy = SwitchPolicy({"expert": expert, "actor": actor}, active="expert")
        >>> td = policy(TensorDict(observation=torch.ones(2, 3), batch_size=[2]))
        >>> sorted(td.keys()), float(td["action_log_prob"].abs().sum())
        (['action', 'action_log_prob', 'loc', 'observation', 'scale'], 0.0)
        >>> policy.switch("actor"); policy.active
        'actor'
    """

    def __init__(self, policies: dict[str, nn.Module], *, active: str | None = None):
        super().__init__()
        if not policies:
            raise ValueError("SwitchPolicy needs at least one policy")
        self.policies = nn.ModuleDict(policies)
        self.active = next(iter(policies)) if active is None else active
        self._check(self.active)
        in_keys, optional_in_keys, out_keys = [], [], []
        for policy in policies.values():
            in_keys += [k for k in policy.in_keys if k not in in_keys]
            optional_in_keys += [k for k in getattr(policy, "optional_in_keys", []) if k not in optional_in_keys]
            out_keys += [k for k in policy.out_keys if k not in out_keys]
        self.in_keys, self.out_keys = in_keys, out_keys
        self.optional_in_keys = [k for k in optional_in_keys if k not in in_keys]  # read when present
        self._templates: dict = {}  # per out key: the trailing shape and dtype of a policy's first write

    def _check(self, name: str) -> None:
        if name not in self.policies:
            raise KeyError(f"unknown policy {name!r}; valid: {', '.join(self.policies)}")

    def switch(self, name: str) -> None:
        """Act with ``name`` from the next call on."""
        self._check(name)
        self.active = name

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        policy = self.policies[self.active]
        tensordict = policy(tensordict)
        batch = tensordict.batch_size
        for key in self.out_keys:
            value = tensordict.get(key, None)
            if value is not None:
                self._templates.setdefault(key, (value.shape[len(batch):], value.dtype, value.device))
            elif key in self._templates:
                shape, dtype, device = self._templates[key]
                tensordict.set(key, torch.zeros((*batch, *shape), dtype=dtype, device=device))
            else:  # never written yet: ask the policy that writes it for its shape once
                self._fill_from_writer(tensordict, key)
        return tensordict

    def _fill_from_writer(self, tensordict: TensorDictBase, key) -> None:
        writer = next(p for p in self.policies.values() if key in p.out_keys)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            keys = [*writer.in_keys, *getattr(writer, "optional_in_keys", [])]
            probe = writer(tensordict.select(*keys, strict=False).clone())
        value = probe.get(key)
        batch = tensordict.batch_size
        self._templates[key] = (value.shape[len(batch):], value.dtype, value.device)
        tensordict.set(key, torch.zeros_like(value))

    def get_extra_state(self) -> dict:
        return {"active": self.active}

    def set_extra_state(self, state: dict) -> None:
        self.switch(state["active"])
