"""A TorchRL env that steps an :class:`~torchrl_mbrl.envs.EnvDefinition`'s simulator directly."""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_mbrl.envs.definition import EnvDefinition
from torchrl_mbrl.envs.episode import Episode

__all__ = ["DefinitionEnv"]


class DefinitionEnv(EnvBase):
    """One environment definition as a TorchRL env (no Gymnasium in between).

    The reward of a transition is ``r(o_t, a_t)``, computed from the observation the step starts from (the
    ``"observation"`` entry of the input tensordict, i.e. what the agent saw) and the action, with the same
    function as :class:`~torchrl_mbrl.envs.RewardFunction`; it is stored at ``("next", "reward")``. Only
    definitions with a termination rule terminate (checked on the new observation); every episode is
    truncated at the horizon. The step rule is :class:`~torchrl_mbrl.envs.Episode`'s, shared with
    :class:`~torchrl_mbrl.envs.DefinitionGymnasiumEnv`.

    Args:
        definition: the environment (the MBBL suite's: ``torchrl_mbrl.suite.env_spec(name)``).
        seed: seeds the initial-state distribution; ``None`` draws fresh entropy.
        device: where the returned tensors live (the simulation runs on the CPU).
        horizon / termination_grace / grace_rule / num_threads: see :class:`~torchrl_mbrl.envs.Episode`.

    Examples:
        >>> from torchrl_mbrl.suite import env_spec
        >>> env = DefinitionEnv(env_spec("CartPole"), seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        definition: EnvDefinition,
        *,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        horizon: int | None = None,
        num_threads: int | None = None,
        termination_grace: int = 0,
        grace_rule: str = "first",
    ):
        episode = Episode(definition, horizon=horizon, termination_grace=termination_grace, grace_rule=grace_rule,
                          num_threads=num_threads)
        super().__init__(device=device, batch_size=torch.Size([]))
        self.definition = definition
        self.episode = episode
        self._obs_dim, self._act_dim = definition.observation_dim, definition.action_dim
        self.observation_spec = Composite(
            observation=Unbounded((self._obs_dim,), dtype=torch.float32, device=self.device), device=self.device
        )
        self.action_spec = Bounded(-1.0, 1.0, (self._act_dim,), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, (1,), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), device=self.device)
        self._rng = np.random.default_rng(seed)

    @property
    def horizon(self) -> int:
        return self.episode.horizon

    @property
    def termination_grace(self) -> int:
        return self.episode.termination_grace

    @property
    def simulator(self):
        return self.episode.simulator

    def _flags(self, terminated: bool, truncated: bool) -> dict[str, torch.Tensor]:
        flags = torch.tensor([terminated or truncated, terminated, truncated], device=self.device)
        return {"done": flags[0:1], "terminated": flags[1:2], "truncated": flags[2:3]}

    def _output(self, entries: dict[str, torch.Tensor]) -> TensorDictBase:
        # the entries are built here with the specs' shapes and device: skip TensorDict's validation
        return TensorDict._new_unsafe(entries, batch_size=torch.Size([]), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._rng_before_reset = self._rng.bit_generator.state
        obs = self.episode.reset(self._rng)
        observation = torch.as_tensor(obs.copy(), device=self.device)
        return self._output({"observation": observation, **self._flags(False, False)})

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape != (self._act_dim,):
            raise ValueError(f"{self.definition.name}: expected an action of shape ({self._act_dim},), got {tuple(action.shape)}")
        seen = tensordict.get("observation").detach().cpu().numpy()
        obs, reward, terminated, truncated = self.episode.step(action.detach().cpu().numpy(), observation=seen)
        return self._output(
            {
                "observation": torch.as_tensor(obs.copy(), device=self.device),
                "reward": torch.tensor([reward], dtype=torch.float32, device=self.device),
                **self._flags(terminated, truncated),
            }
        )

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    # The reset RNG travels with state_dict(), so a checkpointed run resets to the same states on resume.
    # Saved right after a reset (no step since), it is the RNG as it was before that reset: loading it and
    # resetting reproduces the episode that was about to start.
    def get_extra_state(self) -> dict:
        at_episode_start = self.episode.t == 0 and getattr(self, "_rng_before_reset", None) is not None
        return {"rng": self._rng_before_reset if at_episode_start else self._rng.bit_generator.state}

    def set_extra_state(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]
        self._rng_before_reset = None  # this env's own reset is not the one a state saved now should replay

    # The episode in progress, apart from the RNG (see env_state_dict): only mid-episode, because a state
    # saved at an episode start (or end) restarts with a reset, which the RNG rule above replays.
    @property
    def episode_in_progress(self) -> bool:
        """Whether an episode is in progress (stepped, not done) that a state saved now continues: never for a
        simulator that cannot save its state (no ``state_dict``/``load_state_dict``)."""
        sim = self.simulator
        return self.episode.in_progress and hasattr(sim, "state_dict") and hasattr(sim, "load_state_dict")

    def episode_state_dict(self) -> dict | None:
        """The live episode (:meth:`Episode.state_dict`) if :attr:`episode_in_progress`, else ``None``."""
        return self.episode.state_dict() if self.episode_in_progress else None

    def load_episode_state_dict(self, state: dict) -> None:
        """Continue the episode :meth:`episode_state_dict` saved: the next step (from the observation the agent
        saw then, see :func:`~torchrl_mbrl.envs.transforms.episode_tensordict`) equals the original's."""
        self.episode.load_state_dict(state)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.episode.close()
        super().close(raise_if_closed=raise_if_closed)
