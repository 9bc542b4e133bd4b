"""Ensemble dynamics models with named particle-propagation modes (PETS), as TensorDictModules."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, get_args

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_mbrl.modules.ensemble import EnsembleMLP
from torchrl_mbrl.modules.normalizer import Normalizer

__all__ = ["PROPAGATIONS", "EnsembleWorldModel", "Propagation"]

Propagation = Literal["expectation", "fixed_model", "random_model", "distribution"]
PROPAGATIONS: tuple[str, ...] = get_args(Propagation)


class EnsembleWorldModel(TensorDictModuleBase):
    """A K-member dynamics ensemble predicting ``o_{t+1} = o_t + delta(o_t, a_t)`` (and, optionally, ``r_t``).

    Members are vectorised over a leading dimension (:class:`EnsembleMLP`); inputs ``[o_t, a_t]`` are
    whitened with statistics fitted from data and the targets ``delta = o_{t+1} - o_t`` are predicted in
    whitened units (:meth:`fit_normalizers`), or raw with ``whiten_targets=False`` (PETS's ``BNN``: only the
    inputs are whitened, so the log-variance bounds are in raw units). Only the elite members (all, until a trainer selects them)
    take part in predictions.

    Propagation of a batch of particles (PETS, Chua et al. 2018, https://arxiv.org/abs/1805.12114):

    ===================  ==================================================================  ===========
    ``propagation``      what each row gets                                                  PETS term
    ===================  ==================================================================  ===========
    ``"expectation"``    the mean of all elite members' predictions                          E (with D/DE/P/PE: the ensemble mean)
    ``"fixed_model"``    one member per row, kept for the whole rollout (``members`` input)  TS-inf
    ``"random_model"``   one member per row, redrawn uniformly at every step                 TS-1
    ``"distribution"``   a sample of the Gaussian moment-matched over the elite members      DS
    ===================  ==================================================================  ===========

    The PETS model classes are ``num_members`` x ``probabilistic``: D (1, False), DE (K, False), P (1, True),
    PE (K, True). ``sample_aleatoric`` draws each member's prediction from its Gaussian (P/PE); off, the
    member means are used. Predictions are returned in the input's dtype; reduced precision is the caller's
    choice (``ModelEnv(..., autocast=True)`` runs them under bfloat16 autocast).

    With ``learn_reward=True`` each member has one more output, the reward ``r(o_t, a_t)``, trained with the
    dynamics loss (whitened like the deltas) and propagated like them; :meth:`predict` then returns it on
    request and :meth:`forward` writes it to ``reward_key``. This is for tasks with no analytic reward.

    Args:
        observation_dim / action_dim: sizes of ``o_t`` and ``a_t``.
        num_members: K.
        hidden_sizes / activation / probabilistic / weight_decay / min_logvar / max_logvar: see
            :class:`EnsembleMLP`.
        propagation: one of :data:`PROPAGATIONS`.
        sample_aleatoric: sample member Gaussians when predicting (probabilistic members only).
        learn_reward: add a reward head.
        whiten_targets: predict whitened deltas (and rewards); False: raw ones.
        observation_key / action_key: the entries read.
        next_observation_key / reward_key: the entries written (the reward with ``learn_reward`` only).
            These four are the model's keys for its :class:`~torchrl_mbrl.trainers.DynamicsTrainer`, its
            default :class:`~torchrl_mbrl.objectives.DynamicsLoss` and :class:`~torchrl_mbrl.envs.ModelEnv`
            too: a rename here is the only one needed.
        member_key: the entry holding each row's member for ``"fixed_model"``: optional (``optional_in_keys``,
            read if present, else :meth:`assign_members`).

    Examples:
        >>> from tensordict import TensorDict
        >>> model = EnsembleWorldModel(17, 6, num_members=5, probabilistic=True, propagation="fixed_model")
        >>> td = TensorDict(observation=torch.randn(100, 20, 17), action=torch.rand(100, 20, 6), batch_size=[100, 20])
        >>> td["member_index"] = model.assign_members(td.batch_size)
        >>> model(td)["next", "observation"].shape
        torch.Size([100, 20, 17])
    """

    #: the keywords of ``predict`` (the :class:`~torchrl_mbrl.envs.model_protocol.DynamicsModel` contract)
    predict_keywords = frozenset({"members", "generator", "return_reward"})

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_members: int = 5,
        hidden_sizes: Sequence[int] = (200, 200, 200, 200),
        activation: str = "swish",
        probabilistic: bool = False,
        weight_decay: float | Sequence[float] = 0.0,
        min_logvar: float = -10.0,
        max_logvar: float = 0.5,
        propagation: Propagation = "expectation",
        sample_aleatoric: bool = False,
        learn_reward: bool = False,
        whiten_targets: bool = True,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        next_observation_key: NestedKey = ("next", "observation"),
        reward_key: NestedKey = ("next", "reward"),
        member_key: NestedKey = "member_index",
    ):
        super().__init__()
        self.observation_dim, self.action_dim = observation_dim, action_dim
        self.learns_reward = bool(learn_reward)
        self.whiten_targets = bool(whiten_targets)
        self.target_dim = observation_dim + int(self.learns_reward)  # [delta, reward]
        self.net = EnsembleMLP(
            num_members,
            observation_dim + action_dim,
            self.target_dim,
            hidden_sizes=hidden_sizes,
            activation=activation,
            probabilistic=probabilistic,
            weight_decay=weight_decay,
            min_logvar=min_logvar,
            max_logvar=max_logvar,
        )
        self.input_normalizer = Normalizer(observation_dim + action_dim)
        self.target_normalizer = Normalizer(self.target_dim)
        self.register_buffer("elites", torch.arange(num_members))
        self.propagation = propagation
        self.sample_aleatoric = sample_aleatoric
        self.member_key = member_key
        # the one place a key rename is made: DynamicsTrainer, DynamicsLoss and ModelEnv read these
        self.observation_key, self.action_key = observation_key, action_key
        self.next_observation_key, self.reward_key = next_observation_key, reward_key
        self.in_keys = [observation_key, action_key]  # what a call requires
        self.optional_in_keys = [member_key]  # read for "fixed_model" when present, else assigned
        self.out_keys = [next_observation_key] + ([reward_key] if self.learns_reward else [])

    # ---- configuration ------------------------------------------------------------------------------------
    @property
    def num_members(self) -> int:
        return self.net.num_members

    @property
    def probabilistic(self) -> bool:
        return self.net.probabilistic

    @property
    def propagation(self) -> str:
        return self._propagation

    @propagation.setter
    def propagation(self, mode: str) -> None:
        if mode not in PROPAGATIONS:
            raise ValueError(f"unknown propagation {mode!r}; valid: {', '.join(PROPAGATIONS)}")
        self._propagation = mode

    def set_elites(self, members: Sequence[int] | torch.Tensor) -> None:
        """Restrict predictions to ``members`` (indices into the ensemble)."""
        members = torch.as_tensor(members, dtype=torch.long).flatten()
        if members.numel() == 0 or members.min() < 0 or members.max() >= self.num_members or members.unique().numel() != members.numel():
            raise ValueError(f"elites must be distinct indices in [0, {self.num_members}), got {members.tolist()}")
        self.elites = members.sort().values.to(self.elites.device)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        elites = state_dict.get(prefix + "elites")
        if elites is not None:  # the number of elites is part of the saved state
            self.elites = torch.empty_like(elites, device=self.elites.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ---- data preparation (shared with the losses) --------------------------------------------------------
    @torch.no_grad()
    def fit_normalizers(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        next_observation: torch.Tensor,
        reward: torch.Tensor | None = None,
    ) -> None:
        """Fit input and target whitening on a dataset of transitions (``reward`` with ``learn_reward``)."""
        self.input_normalizer.fit(torch.cat([observation, action], -1))
        if self.whiten_targets:  # otherwise the target normaliser stays the identity
            self.target_normalizer.fit(self.target(observation, next_observation, reward))

    def normalized_input(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        self._check(observation, action)
        return self.input_normalizer(torch.cat([observation, action.to(observation.dtype)], -1))

    def target(
        self, observation: torch.Tensor, next_observation: torch.Tensor, reward: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The raw regression target: ``delta`` and, with ``learn_reward``, the reward ``(..., 1)`` after it."""
        delta = next_observation - observation
        if not self.learns_reward:
            return delta
        if reward is None:
            raise KeyError("this model learns the reward: its targets need the transitions' rewards")
        reward = reward.to(delta.dtype)
        if reward.shape == delta.shape[:-1]:  # accept (...) as well as TorchRL's (..., 1)
            reward = reward.unsqueeze(-1)
        return torch.cat([delta, reward], -1)

    def normalized_target(
        self, observation: torch.Tensor, next_observation: torch.Tensor, reward: torch.Tensor | None = None
    ) -> torch.Tensor:
        return self.target_normalizer(self.target(observation, next_observation, reward))

    def member_outputs(
        self, observation: torch.Tensor, action: torch.Tensor, members: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Whitened target mean and log-variance of each member: ``(K or 1, N, d) -> (K, N, target_dim)``.

        Inputs with a leading member dimension of size K give each member its own rows (bootstrap
        training); inputs of shape ``(N, d)`` are shared by all members.
        """
        x = self.normalized_input(observation, action)
        if x.ndim == 2:
            x = x.unsqueeze(0)
        return self.net(x, members)

    # ---- prediction ---------------------------------------------------------------------------------------
    def assign_members(self, batch_shape: Sequence[int], *, device: torch.device | str | None = None) -> torch.Tensor:
        """Fixed member per row for ``"fixed_model"`` (TS-inf): elites assigned round-robin over the
        flattened batch, so with particles as the last batch dimension and a particle count divisible by the
        number of elites, every candidate's particles are spread evenly over the members."""
        n = int(torch.Size(batch_shape).numel())
        idx = torch.arange(n, device=device if device is not None else self.elites.device) % self.elites.numel()
        return self.elites.to(idx.device)[idx].reshape(tuple(batch_shape))

    def distinct_particles(self, num_particles: int) -> torch.Tensor | None:
        """Weights of the particles that differ, when the particles of one candidate repeat each other.

        The contract planners rely on: ``num_particles`` particles of one candidate share a start state and
        an action sequence, form the last batch dimension of what :meth:`assign_members` and :meth:`predict`
        see, and their mean return is wanted. If predictions are deterministic given the member (no
        aleatoric sampling; ``"expectation"`` or ``"fixed_model"``), evaluating only the returned number of
        particles, weighted by the returned weights, gives the same mean. For ``"fixed_model"`` that pays
        when the particle count is a multiple of the number of elites E above E: under the round-robin of
        :meth:`assign_members` every candidate's particles then meet each member equally often, and E
        particles stand for all. ``None`` otherwise (nothing to merge, or nothing saved).
        """
        if num_particles == 1 or self.sample_aleatoric or self.propagation not in ("expectation", "fixed_model"):
            return None
        if self.propagation == "expectation":
            return torch.ones(1)
        members = self.elites.numel()
        if num_particles <= members or num_particles % members:
            return None
        return torch.full((members,), 1.0 / members)

    def predict(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        *,
        members: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        return_reward: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``(..., obs_dim), (..., action_dim) -> (..., obs_dim)`` next observations (and ``(..., 1)``
        rewards with ``return_reward``, for a model with ``learn_reward``).

        ``members`` (long, the observation's batch shape) is used by ``"fixed_model"`` (default:
        :meth:`assign_members`); ``"random_model"`` draws fresh members each call, from ``generator``
        like the aleatoric and moment-matched noise (default: the global RNG).
        """
        if return_reward and not self.learns_reward:
            raise ValueError("return_reward=True needs a model built with learn_reward=True")
        self._check(observation, action)
        lead = observation.shape[:-1]
        obs = observation.reshape(-1, self.observation_dim)
        x = self.normalized_input(obs, action.reshape(-1, self.action_dim))
        mode = self.propagation
        if mode in ("expectation", "distribution"):
            mean, logvar = self.net(x.unsqueeze(0), self._elite_subset(), with_logvar=self._needs_logvar())
            out = self._combine(mean.float(), None if logvar is None else logvar.float(), generator)
        else:
            if mode == "random_model":
                pick = torch.randint(self.elites.numel(), (obs.shape[0],), device=x.device, generator=generator)
                members = self.elites[pick]
            elif members is None:
                members = self.assign_members((obs.shape[0],), device=x.device)
            out = self._grouped(x, members.reshape(-1), generator)
        out = self.target_normalizer.inverse(out.to(obs.dtype))
        next_obs = (obs + out[:, : self.observation_dim]).reshape(*lead, self.observation_dim)
        if return_reward:
            return next_obs, out[:, self.observation_dim :].reshape(*lead, 1)
        return next_obs

    def mean_std(
        self, observation: torch.Tensor, action: torch.Tensor, *, member: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One probabilistic member's Gaussian over the next observation, in raw units: ``(mean, std)``, each
        ``(..., obs_dim)``, with ``mean = o + delta_mean``. Differentiable in both inputs (SVG's value
        gradient goes through it). ``member`` defaults to the only one (a one-member model).

        Examples:
            >>> model = EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,), probabilistic=True)
            >>> mean, std = model.mean_std(torch.zeros(5, 3), torch.zeros(5, 1))
            >>> mean.shape, bool((std > 0).all())
            (torch.Size([5, 3]), True)
        """
        if not self.probabilistic:
            raise ValueError("mean_std needs a probabilistic model (probabilistic=True)")
        if member is None:
            if self.num_members != 1:
                raise ValueError(f"this model has {self.num_members} members: pass member= (0 to {self.num_members - 1})")
            member = 0
        if not 0 <= member < self.num_members:
            raise ValueError(f"member must be in [0, {self.num_members}), got {member}")
        self._check(observation, action)
        lead = observation.shape[:-1]
        x = self.normalized_input(observation.reshape(-1, self.observation_dim), action.reshape(-1, self.action_dim))
        mean, logvar = self.net(x.unsqueeze(0), slice(member, member + 1))
        scale = self.target_normalizer.std[: self.observation_dim]
        delta = mean[0, :, : self.observation_dim] * scale + self.target_normalizer.mean[: self.observation_dim]
        std = (0.5 * logvar[0, :, : self.observation_dim]).exp() * scale
        next_mean = observation + delta.reshape(*lead, self.observation_dim).to(observation.dtype)
        return next_mean, std.reshape(*lead, self.observation_dim).to(observation.dtype)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs_key, act_key = self.in_keys
        members = tensordict.get(self.optional_in_keys[0], None) if self.propagation == "fixed_model" else None
        obs, act = tensordict.get(obs_key), tensordict.get(act_key)
        if self.learns_reward:
            next_obs, reward = self.predict(obs, act, members=members, return_reward=True)
            tensordict.set(self.out_keys[1], reward)
        else:
            next_obs = self.predict(obs, act, members=members)
        tensordict.set(self.out_keys[0], next_obs)
        return tensordict

    # ---- internals ----------------------------------------------------------------------------------------
    def _check(self, observation: torch.Tensor, action: torch.Tensor) -> None:
        if observation.shape[-1:] != (self.observation_dim,) or action.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"expected observation (..., {self.observation_dim}) and action (..., {self.action_dim}), "
                f"got {tuple(observation.shape)} and {tuple(action.shape)}"
            )
        if observation.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"observation batch {tuple(observation.shape[:-1])} and action batch {tuple(action.shape[:-1])} differ"
            )

    def _needs_logvar(self) -> bool:
        return self.probabilistic and self.sample_aleatoric

    def _elite_subset(self) -> torch.Tensor | None:
        return None if self.elites.numel() == self.num_members else self.elites

    def _sample(self, mean: torch.Tensor, logvar: torch.Tensor | None, generator) -> torch.Tensor:
        if logvar is None or not self.sample_aleatoric:
            return mean
        noise = torch.randn(mean.shape, device=mean.device, dtype=mean.dtype, generator=generator)
        return mean + noise * (0.5 * logvar).exp()

    def _combine(self, mean: torch.Tensor, logvar: torch.Tensor | None, generator) -> torch.Tensor:
        """Reduce the member dimension of ``(E, N, d)`` outputs for expectation / distribution."""
        if self.propagation == "expectation":
            return self._sample(mean, logvar, generator).mean(0)
        mu = mean.mean(0)
        var = (mean - mu).pow(2).mean(0)  # epistemic spread
        if logvar is not None and self.sample_aleatoric:
            var = var + logvar.exp().mean(0)
        noise = torch.randn(mu.shape, device=mu.device, dtype=mu.dtype, generator=generator)
        return mu + noise * var.sqrt()

    def _grouped(self, x: torch.Tensor, members: torch.Tensor, generator) -> torch.Tensor:
        """Run each row through its own member: rows sorted by member into a padded ``(E, m, d)`` block over
        the E members that have rows, one batched forward, then scattered back. Balanced assignments need no
        padding; one member expanded over every row (ME-TRPO's draw per step) runs that member alone."""
        n = x.shape[0]
        # one member expanded over the whole batch (ME-TRPO's draw per step): that member alone, on weight views;
        # no scan of the indices, so per-row assignments (the planners' hot path) pay nothing for it
        if n > 1 and members.stride(0) == 0:
            if torch.compiler.is_compiling():  # traced: gather the member's weights, no host read of its index (unchecked)
                chosen = members[:1]
            else:
                member = int(members[0])
                if member not in self.elites.tolist():
                    raise ValueError(f"member indices must be elites {self.elites.tolist()}, got {[member]}")
                chosen = slice(member, member + 1)
            mean, logvar = self.net(x.unsqueeze(0), chosen, with_logvar=self._needs_logvar())
            return self._sample(mean.float(), None if logvar is None else logvar.float(), generator)[0]
        # assign_members's round-robin (the planners' layout: row r on elite r % E) is already member-major
        # under a transposed view: no sort, gather or scatter (about 6% of a PETS planning call)
        elites = self.elites.numel()
        if n > elites and n % elites == 0 and torch.equal(members.view(-1, elites), self.elites.expand(n // elites, elites)):
            block = x.view(n // elites, elites, x.shape[-1]).transpose(0, 1)
            mean, logvar = self.net(block, self._elite_subset(), with_logvar=self._needs_logvar())
            out = self._sample(mean.float(), None if logvar is None else logvar.float(), generator)
            return out.transpose(0, 1).reshape(n, out.shape[-1])
        slot_of = torch.full((self.num_members,), -1, dtype=torch.long, device=x.device)
        slot_of[self.elites] = torch.arange(self.elites.numel(), device=x.device)
        slots = slot_of[members]
        if n and slots.min() < 0:
            raise ValueError(f"member indices must be elites {self.elites.tolist()}, got {members.unique().tolist()}")
        order = torch.argsort(slots, stable=True)
        counts = torch.bincount(slots, minlength=self.elites.numel())
        width = int(counts.max()) if n else 0
        sorted_slots = slots[order]
        position = torch.arange(n, device=x.device) - (counts.cumsum(0) - counts)[sorted_slots]
        if bool((counts == width).all()):
            block = x[order].reshape(self.elites.numel(), width, x.shape[-1])
        else:
            block = x.new_zeros(self.elites.numel(), width, x.shape[-1])
            block[sorted_slots, position] = x[order]
        mean, logvar = self.net(block, self._elite_subset(), with_logvar=self._needs_logvar())
        out = self._sample(mean.float(), None if logvar is None else logvar.float(), generator)[sorted_slots, position]
        delta = torch.empty_like(out)
        delta[order] = out
        return delta
