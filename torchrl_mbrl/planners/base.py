"""The planner contract: a module that reads observations, plans an action sequence and acts with its first step."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec

from torchrl_mbrl.seeding import generator as seeded_generator

__all__ = ["PlannerBase"]


def same_device(a: torch.device | str, b: torch.device | str) -> bool:
    """Whether two devices are one (``"cuda"`` is ``"cuda:0"``)."""
    a, b = torch.device(a), torch.device(b)
    return a.type == b.type and (a.index or 0) == (b.index or 0)


class PlannerBase(TensorDictModuleBase):
    """A model-predictive controller: reads ``observation_key`` (and, if present, ``is_init_key``), writes the
    first action of its plan to ``action_key``, clipped to the action bounds, in the observation's dtype.

    What the base owns:

    * the action bounds, as buffers ``low`` / ``high`` (``(A,)``, in ``dtype``; they move with ``.to()``), and
      ``action_dim``;
    * the keys: ``in_keys`` are the entries a call requires (the observation), ``optional_in_keys`` those it
      reads when present (``is_init``, as TorchRL's ``InitTracker`` writes it: the rows that start an episode);
      ``out_keys`` the action;
    * the planner's ``generator`` (``seed=None``: none, the global RNG), moved to the device a plan runs on by
      :meth:`generator_on`, and its state in ``state_dict()`` (with what :meth:`plan_state` adds), so a
      resumed planner continues the saved stream exactly;
    * :meth:`forward`, the acting contract above.

    A subclass implements :meth:`plan` (observations ``(*B, D)`` -> a sequence ``(*B, H, A)``; it may keep a
    warm start, dropped for the rows ``new_episode`` marks), :meth:`reset` (forget every warm start), and,
    if it keeps a warm start, :meth:`plan_state` / :meth:`load_plan_state`. Every random draw of a plan
    should come from ``self.generator_on(device)`` so that ``seed`` fixes planning.

    Args:
        action_spec: a ``Bounded`` leaf spec of one action, or a ``Composite`` holding one (its first leaf).
        dtype: the bounds' dtype (the planning precision).
        seed: seeds the planner's generator (``None``: draws come from the global RNG).
        observation_key / action_key / is_init_key: the entries read and written (``is_init`` optional).

    Examples:
        A planner that draws one uniform sequence per row, with no warm start:

        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> class UniformPlanner(PlannerBase):
        ...     def __init__(self, action_spec, horizon, seed=None):
        ...         super().__init__(action_spec, seed=seed)
        ...         self.horizon = horizon
        ...     def plan(self, observation, *, new_episode=None):
        ...         shape = (*observation.shape[:-1], self.horizon, self.action_dim)
        ...         noise = torch.rand(shape, generator=self.generator_on(observation.device), device=observation.device)
        ...         return self.low + (self.high - self.low) * noise
        ...     def reset(self):
        ...         pass
        >>> planner = UniformPlanner(Bounded(-2.0, 2.0, (1,)), horizon=5, seed=0)
        >>> planner.in_keys, planner.optional_in_keys, planner.out_keys
        (['observation'], ['is_init'], ['action'])
        >>> td = planner(TensorDict(observation=torch.zeros(4, 3), batch_size=[4]))
        >>> td["action"].shape, bool((td["action"].abs() <= 2).all())
        (torch.Size([4, 1]), True)
    """

    #: entries read when present; a call without them works (``in_keys`` lists only the required ones)
    optional_in_keys: list[NestedKey]

    def __init__(
        self,
        action_spec: TensorSpec,
        *,
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
    ):
        super().__init__()
        spec = action_spec[next(iter(action_spec.keys(True, True)))] if hasattr(action_spec, "keys") else action_spec
        if not hasattr(spec, "space") or not hasattr(spec.space, "low"):
            raise ValueError(f"the planner acts within the action bounds: the action spec must be Bounded, got {type(spec).__name__}")
        self.register_buffer("low", spec.space.low.clone().to(dtype))
        self.register_buffer("high", spec.space.high.clone().to(dtype))
        self.action_dim = self.low.shape[-1]
        self.generator = None if seed is None else seeded_generator(seed, self.low.device)
        self.in_keys = [observation_key]
        self.optional_in_keys = [is_init_key]
        self.out_keys = [action_key]

    # ---- what a subclass implements -----------------------------------------------------------------------
    def plan(self, observation: torch.Tensor, *, new_episode: torch.Tensor | None = None) -> torch.Tensor:
        """The planned sequence ``(*B, H, A)`` for observations ``(*B, D)``; ``new_episode`` (bool, ``(*B,)``)
        marks the rows that start an episode (their warm start, if any, is dropped)."""
        raise NotImplementedError(f"{type(self).__name__} must implement plan(observation, *, new_episode=None)")

    def reset(self) -> None:
        """Forget the warm start of every row (a new episode)."""
        raise NotImplementedError(f"{type(self).__name__} must implement reset()")

    def plan_state(self) -> dict:
        """What the planner keeps between calls (its warm start), saved with ``state_dict()``."""
        return {}

    def load_plan_state(self, state: dict) -> None:
        """Restore what :meth:`plan_state` returned."""

    # ---- the generator ------------------------------------------------------------------------------------
    def generator_on(self, device: torch.device | str) -> torch.Generator | None:
        """The planner's generator on ``device``: itself, or, when the planner plans on another device than its
        generator lives on, a new one there seeded from its own stream (so still reproducible), which it keeps."""
        current = self.generator
        if current is not None and not same_device(current.device, device):
            seed = int(torch.randint(2**62, (), generator=current, device=current.device))
            self.generator = seeded_generator(seed, device)
        return self.generator

    def get_extra_state(self) -> dict:  # the sampling stream and the warm start travel with state_dict()
        current = self.generator
        return {"generator": None if current is None else current.get_state(),
                "device": None if current is None else str(current.device), **self.plan_state()}

    def set_extra_state(self, state: dict) -> None:
        if state["generator"] is not None:  # a seeded checkpoint makes the planner seeded: it goes on with that stream
            saved = torch.device(state.get("device") or "cpu")
            if self.generator is None or not same_device(self.generator.device, saved):
                self.generator = torch.Generator(device=saved)  # generator states are device-specific
            self.generator.set_state(state["generator"])
        self.load_plan_state(state)

    # ---- acting -------------------------------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.in_keys[0])
        is_init = tensordict.get(self.optional_in_keys[0], None)
        new_episode = None if is_init is None else is_init.reshape(observation.shape[:-1])
        action = self.plan(observation, new_episode=new_episode)[..., 0, :]
        action = torch.maximum(torch.minimum(action, self.high), self.low)
        tensordict.set(self.out_keys[0], action.to(observation.dtype))
        return tensordict
