"""Imagined rollouts: a TorchRL env over any dynamics model, with a reward, an optional termination and specs.

The dynamics-model contract (learned ensembles, the true simulator, or any module of the user's) is
:class:`~torchrl_mbrl.envs.model_protocol.DynamicsModel`: ``predict(observation, action) -> next_observation``,
with the keywords it declares in ``predict_keywords`` (``members``, ``generator``, ``return_reward``), and the
optional capabilities ``assign_members`` (TS-inf members kept for a rollout), ``predict_sequence`` with
``simulates_sequences`` (a whole open-loop sequence in one call) and ``distinct_particles`` (the particles that
differ, for planners). The env reaches the model only through that contract, and gives its own collaborators
(planners, :class:`~torchrl_mbrl.collectors.ImaginedCollector`) public hooks: :attr:`ModelEnv.generator`,
:meth:`ModelEnv.autocast_context`, :meth:`ModelEnv.step_tensors`, :meth:`ModelEnv.imagine`,
:meth:`ModelEnv.distinct_particles` and :func:`tensor_callable`.

``ImaginedEnv``, the former name of :class:`ModelEnv`, stays one release as a deprecated alias (TorchRL's
``torchrl.envs.model_based.ImaginedEnv`` is another contract: PILCO's mean/variance env).
"""
from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable
from typing import Literal, get_args

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.envs.utils import RandomPolicy

from torchrl_mbrl.compat import former_names
from torchrl_mbrl.envs.model_protocol import DynamicsModel, MemberModel, ParticleModel, predict_keywords
from torchrl_mbrl.seeding import generator as seeded_generator

__all__ = [
    "REWARD_OBSERVATIONS", "TERMINATION_HANDLING", "DynamicsModel", "ModelEnv", "TerminationHandling", "native_bfloat16",
    "tensor_callable",
]


TerminationHandling = Literal["ignore", "mask", "penalty"]
TERMINATION_HANDLING: tuple[str, ...] = get_args(TerminationHandling)
REWARD_OBSERVATIONS = ("current", "next")

_FLATTEN_FIX = ("flatten the observations into one float32 entry with torchrl_mbrl.envs.flat_float_env(env) or "
                "TransformedEnv(env, CatTensors(in_keys=[...], out_key='observation')), or name the entry with "
                "observation_key=...")

RewardFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
TerminationFn = Callable[[torch.Tensor], torch.Tensor]


def native_bfloat16(device: torch.device | str) -> bool:
    """Whether ``device`` runs bfloat16 matmuls natively: CUDA, or a CPU with AVX512-BF16 or AMX tiles.

    Elsewhere (e.g. an AVX2-only CPU) PyTorch emulates them, tens of times slower than float32 (measured 30x
    for a PETS planning call on an AVX2 AMD EPYC), so bfloat16 autocast is a slowdown there, not a speed-up.
    """
    device = torch.device(device)
    if device.type != "cpu":
        return device.type == "cuda"
    cpu = torch.cpu
    return bool(getattr(cpu, "_is_avx512_bf16_supported", lambda: False)() or getattr(cpu, "_is_amx_tile_supported", lambda: False)())


def tensor_callable(module: TensorDictModuleBase) -> Callable[..., torch.Tensor | tuple[torch.Tensor, ...]] | None:
    """The plain network inside ``module`` when the module's forward is exactly ``network(*in_keys' tensors)``
    writing its out-keys (a ``TensorDictModule`` with list in-keys, no method, no hooks), else ``None``. Such a
    module can be called at tensor level, without building a TensorDict per call.

    Examples:
        >>> net = torch.nn.Linear(3, 1)
        >>> tensor_callable(TensorDictModule(net, in_keys=["observation"], out_keys=["action"])) is net
        True
        >>> tensor_callable(TensorDictModule(net, in_keys={"observation": "x"}, out_keys=["action"])) is None
        True
    """
    plain = (
        isinstance(module, TensorDictModule)
        and not isinstance(module.module, TensorDictModuleBase)
        and getattr(module, "_kwargs", None) is None
        and module.method is None
        and not module.method_kwargs
        and not module._forward_hooks
        and not module._forward_pre_hooks
    )
    return module.module if plain else None


class ModelEnv(ModelBasedEnvBase):
    """Rollouts of a dynamics model (a :class:`~torchrl_mbrl.envs.model_protocol.DynamicsModel`), rewarded and
    terminated by the given functions.

    ``reward`` is one of:

    * a callable ``reward(observation, action, next_observation) -> (..., 1) or (...)``, e.g. the suite's
      :class:`~torchrl_mbrl.envs.RewardFunction`;
    * a TensorDictModule reading any of ``observation_key``, ``action_key`` and ``("next", observation_key)``
      and writing the reward as its first out-key (a module of the user's, or a learned reward model; it is
      registered as ``reward_module``, so it moves with ``.to()`` and is saved with ``state_dict()``);
    * ``None``: the model's own reward head (a model with ``learns_reward``, e.g.
      ``EnsembleWorldModel(..., learn_reward=True)``).

    ``termination`` is ``None`` (never), a callable ``termination(next_observation) -> bool`` or a
    TensorDictModule reading the same keys as a reward module. How it acts on imagined rollouts is
    ``termination_handling`` (the paper's appendix schemes):

    * ``"ignore"``: never terminates (schemes A and D);
    * ``"mask"``: a row is done from the first step whose next observation is terminal; the reward of that
      step counts and later rewards are 0 (scheme C; MBBL's CEM);
    * ``"penalty"``: never terminates; every step into a terminal observation gets
      ``-termination_penalty`` (the appendix's penalty table; with the suite's alive bonus still in the
      reward, a penalty of 1 is its "2x penalty").

    The observation and action specs are copied from a real ``env`` (its ``observation_key`` and action
    entries, without its batch dimensions) or given as leaf specs. The observation must be one flat float
    entry in the model's dtype: a dict observation or float64 is refused at construction with the fix
    (:func:`torchrl_mbrl.envs.flat_float_env`, TorchRL's ``CatTensors`` / ``DoubleToFloat``, or
    ``observation_key=``). The env is unbatched, so it takes any batch (population x particles).

    Start states: the observations of the TensorDict given to ``reset``, e.g.
    ``env.reset(TensorDict(observation=obs, batch_size=obs.shape[:-1]))``; else ``start_observations``: draws
    from a pool of observations, or the ``reset()`` of a real env given there (its true initial states; give
    one of its own, since it is reset); else ``reset`` refuses, naming these fixes. It never makes up a start
    (an all-zero observation is rarely a valid state), and never resets the ``env`` the specs come from,
    which may be in the middle of an episode of the user's.

    Rollouts run the full ``max_steps`` for every row (finished rows are never reset). They are detached by
    default (``differentiable=False``): :meth:`rollout`, :meth:`step` and :meth:`imagine` run without an
    autograd graph, the policy included in :meth:`rollout`, so their outputs can go straight into a replay
    buffer (the MBPO pattern ``rb.extend(env.rollout(...))``) and planning pays for no graph.
    ``differentiable=True`` keeps the graph end to end, through the model, the reward and the policy, for
    learners that differentiate through imagined rollouts (SVG-style value gradients, PILCO-style policy
    search). :meth:`step_tensors` follows the caller's grad mode either way. :meth:`imagine` is the
    tensor-level fast path planners use: the same math without TensorDicts. For the MBBL suite,
    ``torchrl_mbrl.suite.imagined_env(model, name)`` fills reward, termination and specs from the name.

    Keys: ``observation_key`` and ``action_key`` default to the model's (``EnsembleWorldModel(...,
    observation_key=...)``), else ``"observation"`` and ``"action"``. A model with members (TS-inf) keeps
    each row's member in ``member_key``: a state entry (``state_spec``), not an observation, carried from
    ``reset`` through the rollout and returned in it, so a policy never sees it as an input.

    Args:
        model: the dynamics model.
        reward / termination: as above.
        termination_handling: one of :data:`TERMINATION_HANDLING`.
        termination_penalty: the penalty of ``"penalty"``.
        reward_observation: which observation a reward function scores: ``"current"``, r(o_t, a_t) as the
            suite's envs and MBBL's planners do, or ``"next"``, r(o_{t+1}, a_t) on the predicted next
            observation, as PETS's MPC cost does (its alive bonus then says whether the prediction is alive:
            the paper's scheme B). A learned reward head is unaffected.
        env: a real env to copy the specs from.
        observation_spec / action_spec: leaf specs of one observation and one action (instead of ``env``).
        start_observations: what resets without start observations draw from: an ``(M, obs_dim)`` pool
            (uniformly, from :attr:`generator`), or a real env whose ``reset()`` gives them (one reset per row
            for an unbatched env, or one reset of an env of the requested batch).
        differentiable: keep the autograd graph in :meth:`rollout`, :meth:`step` and :meth:`imagine`
            (default False: detached, see above).
        autocast: run imagination (the model, and the reward and termination functions) under bfloat16
            autocast: the one switch for reduced-precision imagination; planners inherit it.
        seed: seeds the env's own generator: start observations, and the model's draws in :meth:`rollout`
            (default: a seed drawn from the global RNG, so ``torch.manual_seed`` fixes them). Its state
            travels with ``state_dict()``; it is :attr:`generator`.
        device: where specs and outputs live (default: the model's parameters' device, else CPU).
        observation_key / action_key: the entries read and written (default: the model's
            ``observation_key`` / ``action_key`` where it has them, else ``"observation"`` / ``"action"``).
        member_key: the state entry holding each row's member (models with members).

    Examples:
        >>> from torchrl_mbrl.envs import GroundTruthDynamics, RewardFunction
        >>> from torchrl_mbrl.suite import env_spec, make_env
        >>> pendulum = env_spec("Pendulum")
        >>> env = ModelEnv(GroundTruthDynamics(pendulum), reward=RewardFunction(pendulum), env=make_env("Pendulum"))
        >>> start = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]).expand(8, 3), batch_size=[8])
        >>> env.rollout(10, auto_reset=False, tensordict=env.reset(start))["next", "reward"].shape
        torch.Size([8, 10, 1])
    """

    def __init__(
        self,
        model: DynamicsModel,
        *,
        reward: RewardFn | TensorDictModuleBase | None = None,
        termination: TerminationFn | TensorDictModuleBase | None = None,
        termination_handling: TerminationHandling = "ignore",
        termination_penalty: float = 1.0,
        reward_observation: str = "current",
        env: EnvBase | None = None,
        observation_spec: TensorSpec | None = None,
        action_spec: TensorSpec | None = None,
        start_observations: torch.Tensor | EnvBase | None = None,
        differentiable: bool = False,
        autocast: bool = False,
        seed: int | None = None,
        device: torch.device | str | None = None,
        observation_key: NestedKey | None = None,
        action_key: NestedKey | None = None,
        member_key: NestedKey = "member_index",
    ):
        if termination_handling not in TERMINATION_HANDLING:
            raise ValueError(
                f"unknown termination_handling {termination_handling!r}; valid: {', '.join(TERMINATION_HANDLING)}"
            )
        if reward_observation not in REWARD_OBSERVATIONS:
            raise ValueError(
                f"unknown reward_observation {reward_observation!r}; valid: {', '.join(REWARD_OBSERVATIONS)}"
            )
        if termination is None and termination_handling != "ignore":
            raise ValueError(f"termination_handling={termination_handling!r} needs a termination function")
        if not isinstance(model, DynamicsModel):
            raise TypeError(f"the model must have predict(observation, action) (a DynamicsModel), got {type(model).__name__}")
        if device is None:
            param = next(iter(model.parameters()), None)
            device = param.device if param is not None else torch.device("cpu")
        super().__init__(model, device=device)
        # one key setting: the model's keys are the env's unless given here
        if observation_key is None:
            observation_key = getattr(model, "observation_key", "observation")
        if action_key is None:
            action_key = getattr(model, "action_key", "action")
        self._obs_key, self._act_key, self._member_key = observation_key, action_key, member_key
        obs_leaf, act_leaf = self._leaf_specs(env, observation_spec, action_spec)
        self._check_dtypes(model, obs_leaf, act_leaf)
        self.observation_dim, self.action_dim = obs_leaf.shape[-1], act_leaf.shape[-1]
        self.differentiable = bool(differentiable)
        # a real env that resets draw from, kept out of the module tree (not in state_dict, not moved by .to())
        self.__dict__["_start_env"] = start_observations if isinstance(start_observations, EnvBase) else None
        if self._start_env is not None:
            self._real_entry(self._start_env.observation_spec, observation_key, "observation")
            start_observations = None

        self._predict_kwargs = predict_keywords(model)
        self._uses_members = isinstance(model, MemberModel)
        if reward is None and not getattr(model, "learns_reward", False):
            raise ValueError(
                f"{type(model).__name__} predicts no reward: pass reward= (a callable or a TensorDictModule), "
                "or a model with a reward head (EnsembleWorldModel(..., learn_reward=True))"
            )
        # modules are registered, so a learned reward moves with .to() and travels with state_dict()
        self.reward_module = reward if isinstance(reward, torch.nn.Module) else None
        self.termination_module = termination if isinstance(termination, torch.nn.Module) else None
        self.reward_fn = None if reward is None else self._as_transition_fn(reward, "reward")
        self.termination_fn = None if termination is None else self._as_transition_fn(termination, "termination")
        self.termination_handling = termination_handling
        self.termination_penalty = float(termination_penalty)
        self.reward_observation = reward_observation
        self.autocast = bool(autocast)
        if self.autocast and not native_bfloat16(self.device):
            warnings.warn(
                f"autocast=True on a {self.device.type} without native bfloat16 matmuls: imagination will run tens "
                "of times slower than in float32 (see torchrl_mbrl.envs.imagined.native_bfloat16)",
                RuntimeWarning, stacklevel=2,
            )

        if start_observations is not None and start_observations.shape[-1:] != (self.observation_dim,):
            raise ValueError(
                f"start_observations must be (M, {self.observation_dim}), got {tuple(start_observations.shape)}"
            )
        self.start_observations = (
            None if start_observations is None else start_observations.reshape(-1, self.observation_dim).to(self.device)
        )
        # unseeded, the env's draws follow the global RNG's seed rather than the generator's fixed default
        self._generator = seeded_generator(seed, self.device)

        self.observation_spec = Composite({observation_key: obs_leaf}, device=self.device)
        if self._uses_members:  # state, not observation: carried through the rollout, never a policy input
            self.state_spec = Composite(
                {member_key: Unbounded((), dtype=torch.long, device=self.device)}, device=self.device)
        self.action_spec = Composite({action_key: act_leaf}, device=self.device)
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, (1,), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), device=self.device)

    # ---- construction -------------------------------------------------------------------------------------
    def _leaf_specs(self, env, observation_spec, action_spec) -> tuple[TensorSpec, TensorSpec]:
        """One observation's and one action's spec, on this env's device, without the source's batch dims."""
        if env is not None:
            if observation_spec is not None or action_spec is not None:
                raise ValueError("pass either env= or observation_spec= / action_spec=, not both")
            dims = len(env.batch_size)
            observation_spec = self._real_entry(env.observation_spec, self._obs_key, "observation")
            action_spec = self._real_entry(env.full_action_spec, self._act_key, "action")
        elif observation_spec is None or action_spec is None:
            raise ValueError("the imagined env needs its specs: pass env= (a real env to copy them from) or "
                             "both observation_spec= and action_spec=")
        else:
            dims = 0

        def strip(spec: TensorSpec) -> TensorSpec:
            if isinstance(spec, Composite):
                raise TypeError(
                    f"the observation {self._obs_key!r} is a dict of entries {list(spec.keys(True, True))}; the model "
                    f"reads one flat tensor: {_FLATTEN_FIX}")
            shape, kind = spec.shape[dims:], spec.dtype
            if len(shape) != 1:
                raise ValueError(f"expected flat (dim,) observation and action specs, got shape {tuple(shape)}")
            if isinstance(spec, Bounded):
                index = (0,) * dims
                low, high = spec.space.low[index], spec.space.high[index]
                if not (bool((spec.space.low == low).all()) and bool((spec.space.high == high).all())):
                    raise ValueError("the real env's sub-envs have different action bounds; pass action_spec=")
                return Bounded(low.to(self.device), high.to(self.device), shape, dtype=kind, device=self.device)
            return Unbounded(shape, dtype=kind, device=self.device)

        return strip(observation_spec), strip(action_spec)

    @staticmethod
    def _real_entry(spec: Composite, key: NestedKey, what: str) -> TensorSpec:
        """``spec[key]`` of a real env, or a one-line error naming the key, the entries there and the fix."""
        if key in spec.keys(True):
            return spec[key]
        present = list(spec.keys(True, True))
        if what == "observation":
            raise KeyError(f"the real env has no observation {key!r} (its observations: {present}): {_FLATTEN_FIX}")
        raise KeyError(f"the real env has no action {key!r} (its actions: {present}); name it with action_key=...")

    def _check_dtypes(self, model, observation: TensorSpec, action: TensorSpec) -> None:
        """Refuse float observations or actions in another dtype than the model's weights (float64 from
        dm_control or Gymnasium reaching a float32 network fails deep inside, naming nothing)."""
        dtype = next((p.dtype for p in model.parameters() if p.is_floating_point()), None) if isinstance(
            model, torch.nn.Module) else None
        self._model_dtype = dtype
        for what, spec in (("observations", observation), ("actions", action)):
            if dtype is not None and spec.dtype.is_floating_point and spec.dtype != dtype:
                raise TypeError(
                    f"the {what} are {spec.dtype} but the model computes in {dtype}: cast them on the real env "
                    "with TorchRL's DoubleToFloat() transform, or build it through torchrl_mbrl.envs.flat_float_env(env)")

    def _as_transition_fn(self, fn, what: str) -> Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]:
        """``(obs, action, next_obs) -> tensor`` from a callable or a TensorDictModule over those keys."""
        keys = {self._obs_key: 0, self._act_key: 1, ("next", self._obs_key): 2}
        if isinstance(fn, TensorDictModuleBase):
            unknown = [k for k in fn.in_keys if k not in keys]
            if unknown:
                raise ValueError(
                    f"the {what} module reads {unknown}; an imagined transition has {list(keys)}"
                )
            slots = [keys[k] for k in fn.in_keys]
            inner = tensor_callable(fn)
            if inner is not None:  # tensor-level: skip building a TensorDict at every imagined step

                def call(*tensors):
                    out = inner(*(tensors[i] for i in slots))
                    return out[0] if isinstance(out, tuple) else out

                return call
            in_keys, out_key = list(fn.in_keys), fn.out_keys[0]

            def call_td(*tensors):
                td = TensorDict({k: tensors[i] for k, i in zip(in_keys, slots)}, batch_size=tensors[0].shape[:-1])
                return fn(td).get(out_key)

            return call_td
        if not callable(fn):
            raise TypeError(f"{what} must be a callable or a TensorDictModule, got {type(fn).__name__}")
        if what == "termination":
            return lambda obs, action, next_obs: fn(next_obs)
        return fn

    # ---- the TorchRL contract -----------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch = tensordict.batch_size if tensordict is not None else torch.Size([])
        obs = None if tensordict is None else tensordict.get(self._obs_key, None)
        if obs is None:
            obs = self._draw_starts(batch, tensordict)
        elif self._model_dtype is not None and obs.dtype != self._model_dtype:
            raise TypeError(f"the start observations {self._obs_key!r} are {obs.dtype} but the model computes in "
                            f"{self._model_dtype}: cast them (obs.float(), or TorchRL's DoubleToFloat() on the real env)")
        out = TensorDict({self._obs_key: obs.to(self.device)}, batch_size=batch, device=self.device)
        if self._uses_members:
            members = None if tensordict is None else tensordict.get(self._member_key, None)
            if members is None:
                members = self.world_model.assign_members(batch, device=self.device)
            out.set(self._member_key, members)
        zeros = torch.zeros((*batch, 1), dtype=torch.bool, device=self.device)
        out.update({"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self._obs_key, None)
        action = tensordict.get(self._act_key, None)
        if obs is None or action is None:
            self._missing(tensordict, self._obs_key if obs is None else self._act_key)
        members = tensordict.get(self._member_key, None) if self._uses_members else None
        prev = tensordict.get("terminated", None)
        with self.autocast_context(obs.device):
            next_obs, reward, terminated = self.step_tensors(obs, action, members, prev, self._generator)
        out = TensorDict(
            {
                self._obs_key: next_obs,
                "reward": reward,
                "terminated": terminated,
                "done": terminated.clone(),
                "truncated": torch.zeros_like(terminated),
            },
            batch_size=tensordict.batch_size,
            device=self.device,
        )
        if members is not None:
            out.set(self._member_key, members)
        return out

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # imagined rows run to max_steps; "mask" keeps finished rows done

    def rollout(self, max_steps: int, policy=None, *args, break_when_any_done: bool = False, **kwargs):
        """``EnvBase.rollout`` that, by default, runs every row for ``max_steps`` and builds no autograd graph,
        the policy's included (``differentiable=False``; see the class doc).

        The env takes any batch: a ``RandomPolicy(env.action_spec)`` draws one action per row of the start
        TensorDict, like ``policy=None``."""
        start = kwargs.get("tensordict")
        batch = start.batch_size if start is not None else torch.Size([])
        if isinstance(policy, RandomPolicy) and batch and policy.action_spec.shape == self.action_spec.shape:
            # the spec describes one row; TorchRL's RandomPolicy would draw a single action for the whole batch
            policy = RandomPolicy(policy.action_spec.expand(*batch, *policy.action_spec.shape))
        try:
            with self._graph():
                return super().rollout(max_steps, policy, *args, break_when_any_done=break_when_any_done, **kwargs)
        except RuntimeError as err:
            if "batch dimension mismatch" not in str(err) or not batch:
                raise
            raise RuntimeError(
                f"{err} This env is unbatched and takes the start TensorDict's batch {tuple(batch)}: the policy must "
                "act on every row of it (a policy built on env.action_spec draws one action: expand the spec, "
                "env.action_spec.expand(*batch, *env.action_spec.shape), or pass policy=None)") from err

    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``EnvBase.step``, without an autograd graph unless ``differentiable=True``."""
        with self._graph():
            return super().step(tensordict)

    def _graph(self) -> contextlib.AbstractContextManager:
        """Where imagination runs: under ``no_grad`` unless ``differentiable=True`` keeps the autograd graph."""
        return contextlib.nullcontext() if self.differentiable else torch.no_grad()

    def _missing(self, tensordict: TensorDictBase, key: NestedKey):
        what = "observation_key" if key == self._obs_key else "action_key"
        raise KeyError(f"the imagined env reads {key!r}, missing from the tensordict (keys: "
                       f"{list(tensordict.keys(True, True))}); set the entry's name with {type(self).__name__}(..., {what}=...)")

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._generator.manual_seed(seed)

    def get_extra_state(self) -> dict:  # the env's draws resume where a checkpoint left them
        return {"generator": self._generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self._generator.set_state(state["generator"])

    # ---- the tensor-level fast path -----------------------------------------------------------------------
    def imagine(
        self,
        observation: torch.Tensor,
        actions: torch.Tensor,
        *,
        gamma: float = 1.0,
        members: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        return_trajectory: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, TensorDict]:
        """Returns of open-loop action sequences from start observations.

        Args:
            observation: ``(*B, obs_dim)`` start observations.
            actions: ``(*B, H, action_dim)`` action sequences.
            gamma: discount of the summed rewards.
            members: ``(*B,)`` member of each row for the whole rollout (default: the model's
                ``assign_members``; models without members ignore it).
            generator: drives the model's random draws (TS-1 members, aleatoric noise); default the global RNG.
            return_trajectory: also return a TensorDict of batch ``(*B, H)`` with ``observation``,
                ``("next", "observation")``, ``action``, ``("next", "reward")``, ``("next", "terminated")``.

        Returns:
            ``(*B,)`` returns (sum over steps of ``gamma^t r_t`` under the termination handling), and the
            trajectory if asked for; without an autograd graph unless the env is ``differentiable``.
        """
        with self._graph():
            return self._imagine(observation, actions, gamma, members, generator, return_trajectory)

    def _imagine(self, observation, actions, gamma, members, generator, return_trajectory):
        if self._model_dtype is not None and observation.dtype != self._model_dtype:
            raise TypeError(f"the observations are {observation.dtype} but the model computes in {self._model_dtype}: "
                            "cast them (obs.float(), or TorchRL's DoubleToFloat() on the real env)")
        batch = observation.shape[:-1]
        if actions.shape[:-2] != batch or actions.shape[-1] != self.action_dim:
            raise ValueError(
                f"expected actions of shape {(*batch, 'H', self.action_dim)} for observations "
                f"{tuple(observation.shape)}, got {tuple(actions.shape)}"
            )
        if self._uses_members and members is None:
            members = self.world_model.assign_members(batch, device=observation.device)
        horizon = actions.shape[-2]
        obs, terminated = observation, None
        returns = observation.new_zeros(batch)
        record = [] if return_trajectory else None
        discount = 1.0
        # a model that simulates whole sequences predicts every step in one call; rewards stay per step
        predicted = self.world_model.predict_sequence(observation, actions) if getattr(
            self.world_model, "simulates_sequences", False) else None
        # one autocast region for the whole horizon, so the weights are cast to bfloat16 once, not per step
        with self.autocast_context(observation.device):
            for t in range(horizon):
                action = actions[..., t, :]
                next_obs, reward, terminated = self.step_tensors(
                    obs, action, members, terminated, generator,
                    next_observation=None if predicted is None else predicted[..., t, :])
                returns = returns + discount * reward.squeeze(-1)
                discount *= gamma
                if record is not None:
                    record.append((obs, action, next_obs, reward, terminated))
                obs = next_obs
        if record is None:
            return returns
        o, a, n, r, term = (torch.stack(x, dim=len(batch)) for x in zip(*record))
        trajectory = TensorDict(
            {"observation": o, "action": a, "next": {"observation": n, "reward": r, "terminated": term}},
            batch_size=(*batch, horizon),
        )
        return returns, trajectory

    # ---- hooks for planners and rollout sources -------------------------------------------------------------
    @property
    def observation_key(self) -> NestedKey:
        """The observation entry read and written (``("next", observation_key)`` after a step)."""
        return self._obs_key

    @property
    def action_key(self) -> NestedKey:
        return self._act_key

    @property
    def member_key(self) -> NestedKey:
        """The state entry holding each row's member (models with members only)."""
        return self._member_key

    @property
    def generator(self) -> torch.Generator:
        """The env's own stream (start draws, and the model's draws in :meth:`rollout`); rollout sources that run
        their own loop over :meth:`step_tensors` draw from it too. Seeded by ``seed``, saved with ``state_dict()``."""
        return self._generator

    def autocast_context(self, device: torch.device | str | None = None):
        """The reduced-precision region of imagination on ``device`` (default: the env's): bfloat16 autocast when
        the env was built with ``autocast=True``, else a region that changes nothing. Open it once around a
        whole rollout, so the weights are cast once, not per step."""
        device = torch.device(device) if device is not None else self.device
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.autocast)

    def distinct_particles(self, num_particles: int) -> torch.Tensor | None:
        """The model's weights of the distinct particles among ``num_particles`` (a
        :class:`~torchrl_mbrl.envs.model_protocol.ParticleModel`), or ``None``: evaluate every particle."""
        if not isinstance(self.world_model, ParticleModel):
            return None
        return self.world_model.distinct_particles(num_particles)

    # ---- shared math --------------------------------------------------------------------------------------

    def _predict(self, obs, action, members, generator):
        kwargs = {}
        if "members" in self._predict_kwargs and members is not None:
            kwargs["members"] = members
        if "generator" in self._predict_kwargs and generator is not None:
            kwargs["generator"] = generator
        if self.reward_fn is None:
            return self.world_model.predict(obs, action, return_reward=True, **kwargs)
        return self.world_model.predict(obs, action, **kwargs), None

    def step_tensors(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        members: torch.Tensor | None = None,
        prev_terminated: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        next_observation: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One imagined transition at tensor level, the step of :meth:`_step` and :meth:`imagine` without
        any TensorDict: ``(next_observation, reward (..., 1), terminated (..., 1))`` under the termination
        handling (``prev_terminated``: the rows already terminated, for ``"mask"``). ``members`` and
        ``generator`` go to the model's ``predict`` where it takes them; a ``next_observation`` already
        predicted (a whole sequence's step) replaces the call. Rollout sources that run their own loop
        (:class:`~torchrl_mbrl.collectors.ImaginedCollector`) call it directly."""
        if next_observation is None:
            next_obs, reward = self._predict(obs, action, members, generator)
        elif self.reward_fn is None:
            raise ValueError("a next_observation given to step_tensors needs a reward function: this env reads the model's reward")
        else:
            next_obs, reward = next_observation, None
        if reward is None:
            scored = next_obs if self.reward_observation == "next" else obs
            reward = self.reward_fn(scored, action, next_obs)
        reward = reward.to(next_obs.dtype)
        if reward.shape == next_obs.shape[:-1]:
            reward = reward.unsqueeze(-1)
        if self.termination_handling == "ignore":
            return next_obs, reward, torch.zeros(reward.shape, dtype=torch.bool, device=reward.device)
        hit = self.termination_fn(obs, action, next_obs).to(torch.bool).reshape(reward.shape)
        if self.termination_handling == "penalty":
            return next_obs, reward - self.termination_penalty * hit.to(reward.dtype), torch.zeros_like(hit)
        if prev_terminated is None:
            return next_obs, reward, hit
        return next_obs, reward * (~prev_terminated).to(reward.dtype), prev_terminated | hit

    def _draw_starts(self, batch: torch.Size, given: TensorDictBase | None = None) -> torch.Tensor:
        """Start observations for a reset without them: the pool, else the real env's resets, else an error."""
        if self.start_observations is not None:
            idx = torch.randint(
                self.start_observations.shape[0], tuple(batch), generator=self._generator, device=self.device
            )
            return self.start_observations[idx]
        env = self._start_env
        if env is None:
            given_keys = "" if given is None or given.is_empty() else (
                f"; the tensordict given holds {list(given.keys(True, True))} and no {self._obs_key!r} "
                "(observation_key= sets the name)")
            raise ValueError(
                f"{type(self).__name__}.reset() has no start observations{given_keys}: pass them, "
                f"env.reset(TensorDict({{{self._obs_key!r}: obs}}, batch_size=obs.shape[:-1])), or build the env with "
                "start_observations= an (M, obs_dim) pool or a real env of its own (its reset() gives the starts)")
        real_batch = tuple(env.batch_size)
        with torch.no_grad():
            if real_batch == tuple(batch):
                obs = env.reset().get(self._obs_key)
            elif not real_batch:
                obs = torch.stack([env.reset().get(self._obs_key) for _ in range(batch.numel())])
            else:
                raise ValueError(
                    f"the real env's batch {real_batch} cannot give starts for a batch {tuple(batch)}: reset with "
                    "start observations, or build the env with start_observations=")
        if self._model_dtype is not None and obs.dtype != self._model_dtype:
            raise TypeError(f"the start env's observations are {obs.dtype} but the model computes in "
                            f"{self._model_dtype}: cast them on that env with TorchRL's DoubleToFloat() transform, or "
                            "build it through torchrl_mbrl.envs.flat_float_env(env)")
        return obs.reshape(*batch, self.observation_dim).to(self.device)


# the former name, for one release: it clashed with torchrl.envs.model_based.ImaginedEnv (PILCO's mean/var env)
__getattr__ = former_names(__name__, ImaginedEnv=("torchrl_mbrl.envs.ModelEnv", ModelEnv))
