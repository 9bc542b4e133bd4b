"""The suite's environments as TorchRL environments."""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_mbrl.envs.registry import env_spec

__all__ = ["MBBLEnv"]


class MBBLEnv(EnvBase):
    """One environment of the MBBL suite, stepping its simulator directly (no Gymnasium in between).

    The reward of a transition is ``r(o_t, a_t)``, computed from the observation the step starts from (the
    ``"observation"`` entry of the input tensordict, i.e. what the agent saw) and the action, with the same
    function as :func:`~torchrl_mbrl.envs.reward_module`; it is stored at ``("next", "reward")``. Only the
    -ET variants terminate (rule checked on the new observation); every episode is truncated at the horizon.

    Args:
        name: an environment of :data:`~torchrl_mbrl.envs.ENV_NAMES`.
        seed: seeds the initial-state distribution; ``None`` draws fresh entropy.
        device: where the returned tensors live (the simulation runs on the CPU).
        horizon: transitions per episode, default the environment's.
        num_threads: threads of the MuJoCo ground-truth model built from this env's simulator.
        termination_grace: steps an -ET episode goes on after its termination rule first fires (the
            paper's scheme E, which lets the agent see the dynamics past the boundary); 0 ends it there.

    Examples:
        >>> env = MBBLEnv("CartPole", seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        name: str,
        *,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        horizon: int | None = None,
        num_threads: int | None = None,
        termination_grace: int = 0,
    ):
        definition = env_spec(name)
        if horizon is not None and (not isinstance(horizon, (int, np.integer)) or horizon < 1):
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if not isinstance(termination_grace, (int, np.integer)) or termination_grace < 0:
            raise ValueError(f"termination_grace must be an integer >= 0, got {termination_grace!r}")
        if termination_grace and definition.termination is None:
            raise ValueError(f"termination_grace needs an early-terminating env (an -ET variant); {name} never terminates")
        super().__init__(device=device, batch_size=torch.Size([]))
        self.definition = definition
        self.termination_grace = int(termination_grace)
        self._terminated_at: int | None = None  # the step at which the termination rule first fired
        self.horizon = int(horizon or definition.horizon)
        self.simulator = definition.make_simulator(num_threads=num_threads)
        self._obs_dim, self._act_dim = definition.observation_dim, definition.action_dim
        self.observation_spec = Composite(
            observation=Unbounded((self._obs_dim,), dtype=torch.float32, device=self.device), device=self.device
        )
        self.action_spec = Bounded(-1.0, 1.0, (self._act_dim,), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, (1,), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), device=self.device)
        self._rng = np.random.default_rng(seed)
        self._t = 0

    def _flags(self, terminated: bool, truncated: bool) -> dict[str, torch.Tensor]:
        flags = torch.tensor([terminated or truncated, terminated, truncated], device=self.device)
        return {"done": flags[0:1], "terminated": flags[1:2], "truncated": flags[2:3]}

    def _output(self, entries: dict[str, torch.Tensor]) -> TensorDictBase:
        # the entries are built here with the specs' shapes and device: skip TensorDict's validation
        return TensorDict._new_unsafe(entries, batch_size=torch.Size([]), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._rng_before_reset = self._rng.bit_generator.state
        obs = self.simulator.reset(self._rng)
        self._t = 0
        self._terminated_at = None
        observation = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return self._output({"observation": observation, **self._flags(False, False)})

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        d = self.definition
        action = tensordict.get("action")
        if action.shape != (self._act_dim,):
            raise ValueError(f"{d.name}: expected an action of shape ({self._act_dim},), got {tuple(action.shape)}")
        act = action.detach().cpu().numpy().astype(np.float64)
        start = tensordict.get("observation").detach().cpu().numpy().astype(np.float64)
        reward = d.reward(start, act, np)
        obs = self.simulator.step(act).astype(np.float32)
        # judged on the float32 observation the agent (and the termination module) sees
        self._t += 1
        if self._terminated_at is None and d.termination is not None and bool(d.termination(obs, np)):
            self._terminated_at = self._t
        terminated = self._terminated_at is not None and self._t - self._terminated_at >= self.termination_grace
        return self._output(
            {
                "observation": torch.as_tensor(obs, device=self.device),
                "reward": torch.tensor([float(reward)], dtype=torch.float32, device=self.device),
                **self._flags(terminated, self._t >= self.horizon),
            }
        )

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    # The reset RNG travels with state_dict(), so a checkpointed run resets to the same states on resume.
    # Saved right after a reset (no step since), it is the RNG as it was before that reset: loading it and
    # resetting reproduces the episode that was about to start.
    def get_extra_state(self) -> dict:
        at_episode_start = self._t == 0 and getattr(self, "_rng_before_reset", None) is not None
        return {"rng": self._rng_before_reset if at_episode_start else self._rng.bit_generator.state}

    def set_extra_state(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.simulator.close()
        super().close(raise_if_closed=raise_if_closed)
