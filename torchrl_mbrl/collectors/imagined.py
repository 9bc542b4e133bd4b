"""On-policy rollouts in imagination, in the layout TorchRL's collectors produce (the Dyna family's data source).

ME-TRPO, SLBO and MB-MPO train a stochastic policy with TRPO on trajectories a learned model imagines. The
:class:`ImaginedCollector` runs N rollouts of H steps at once: a tensor-level loop over time (the policy's
network, a Gaussian draw, one :meth:`~torchrl_mbrl.envs.ModelEnv.step_tensors` per step) with a TensorDict
only at the end, of batch ``(N, H)``, time last, like a batched collector's::

    observation, action, loc, scale, action_log_prob, step_count, member_index, done, terminated, truncated
    ("next", observation | reward | done | terminated | truncated | step_count)

so TorchRL's value estimators (``GAE``) and :class:`~torchrl_mbrl.objectives.TRPOLoss` consume it unchanged.
Beyond a real collector's entries, ``loc`` and ``scale`` are the sampling policy's Gaussian (MAML's adaptation
and the off-policy corrections read the old distribution from them) and ``member_index`` is the member that
imagined each step (for diagnostics: which member made a rollout); learners that need neither ignore them.
``("next", "truncated")`` is set at the last step of every rollout. :func:`drop_nonfinite_rollouts` takes out
the rollouts a model made non-finite before a learner sees them.
"""
from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator
from typing import Literal, get_args

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch._dynamo.exc import BackendCompilerFailed
from torch.func import functional_call, vmap
from torchrl.data import Bounded, ReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import IndependentNormal

from torchrl_mbrl.envs.definition import EnvDefinition, require_definition
from torchrl_mbrl.envs.imagined import ModelEnv, tensor_callable
from torchrl_mbrl.envs.model_protocol import MemberModel
from torchrl_mbrl.envs.transforms import env_state_dict, load_env_state_dict
from torchrl_mbrl.finite import NonFiniteError, nonfinite_tensors
from torchrl_mbrl.modules.actors import gaussian_log_prob, gaussian_network
from torchrl_mbrl.seeding import generator as seeded_generator

__all__ = [
    "MEMBER_MODES", "BufferStartSampler", "EnvResetSampler", "ImaginedCollector", "InitialStateSampler", "MemberMode",
    "drop_nonfinite_rollouts",
]

ROLLOUT_KEYS: tuple[NestedKey, ...] = ("observation", "action", ("next", "observation"), ("next", "reward"))

MemberMode = Literal["shared_per_step", "per_step", "per_rollout", "model"]
MEMBER_MODES: tuple[str, ...] = get_args(MemberMode)

StartSampler = Callable[..., torch.Tensor]


class InitialStateSampler:
    """Start observations from an environment's true initial-state distribution (what ME-TRPO, SLBO and
    MB-MPO imagined from): ``sampler(n, device=) -> (n, obs_dim)`` float32, from its own seeded stream.

    Examples:
        >>> from torchrl_mbrl.suite import env_spec
        >>> InitialStateSampler(env_spec("Pendulum"), seed=0)(4).shape
        torch.Size([4, 3])
    """

    def __init__(self, definition: EnvDefinition, *, seed: int | None = None):
        self.definition = require_definition(definition, "InitialStateSampler")
        self.simulator = definition.make_simulator()
        self.rng = np.random.default_rng(seed)

    def __call__(self, n: int, *, device: torch.device | str | None = None, generator=None) -> torch.Tensor:
        starts = np.stack([self.simulator.reset(self.rng) for _ in range(n)])
        return torch.as_tensor(starts, dtype=torch.float32, device=device)

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]


class EnvResetSampler:
    """Start observations from an env's own resets, for an env without a suite definition (its initial-state
    distribution is whatever its ``reset`` draws): ``sampler(n, device=) -> (n, obs_dim)`` float32. The env's RNG
    streams travel with ``state_dict()`` (:func:`~torchrl_mbrl.envs.env_state_dict`), so a resumed run draws the
    same starts.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> sampler = EnvResetSampler(GymEnv("Pendulum-v1"))
        >>> sampler(4).shape
        torch.Size([4, 3])
    """

    def __init__(self, env: EnvBase, *, observation_key: NestedKey = "observation"):
        self.env, self.observation_key = env, observation_key
        # one reset first: a state saved after a reset replays that reset on load, which load_state_dict skips
        self.env.reset()

    def __call__(self, n: int, *, device: torch.device | str | None = None, generator=None) -> torch.Tensor:
        # one reset per start: an env's reset is its only sampler of initial states (a batch of n real envs
        # would draw the same distribution, at n times the memory)
        starts = torch.stack([self.env.reset().get(self.observation_key) for _ in range(n)])
        return starts.to(device=device, dtype=torch.float32)

    def state_dict(self) -> dict:
        return {"env": env_state_dict(self.env)}

    def load_state_dict(self, state: dict) -> None:
        load_env_state_dict(self.env, state["env"])
        self.env.reset()  # the replay of the last reset before the save (see load_env_state_dict)


class BufferStartSampler:
    """Start observations drawn uniformly from a replay buffer's stored observations (or a TensorDict of
    transitions); the draws come from the collector's generator.

    Examples:
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
        >>> _ = buffer.extend(TensorDict(observation=torch.arange(10.0)[:, None], batch_size=[10]))
        >>> BufferStartSampler(buffer)(3).shape
        torch.Size([3, 1])
    """

    def __init__(self, buffer: ReplayBuffer | TensorDictBase, *, observation_key: NestedKey = "observation"):
        self.buffer, self.key = buffer, observation_key

    def __call__(self, n: int, *, device: torch.device | str | None = None, generator=None) -> torch.Tensor:
        size = len(self.buffer)
        if size == 0:
            raise ValueError("BufferStartSampler: the buffer is empty; store real transitions before imagining from them")
        index = torch.randint(size, (n,), generator=generator)
        rows = self.buffer.storage[index] if isinstance(self.buffer, ReplayBuffer) else self.buffer.reshape(-1)[index]
        return rows.get(self.key).to(device=device, dtype=torch.float32)


class ImaginedCollector:
    """N parallel imagined rollouts of H steps of a TorchRL policy, one batch ``(N, H)`` per call.

    Args:
        env: the imagined env (model, reward, termination handling); its ``step_tensors`` makes each step.
        policy: a probabilistic TorchRL actor. Its action is **sampled** (exploration type RANDOM, as inside
            a collector), and its log-probability and distribution parameters are recorded with it. A
            ``ProbabilisticActor`` over one plain network (e.g. :func:`~torchrl_mbrl.modules.gaussian_actor`)
            runs at tensor level; any other policy is called on a TensorDict per step.
        num_rollouts / horizon: N and H (``frames_per_batch = N * H``).
        start_sampler: ``sampler(n, device=, generator=) -> (n, obs_dim)`` start observations:
            :class:`InitialStateSampler` (the true initial distribution) or :class:`BufferStartSampler`.
        member_mode: which ensemble member predicts each step: ``"shared_per_step"`` one random elite for the
            whole batch, redrawn every step (ME-TRPO's code); ``"per_step"`` one per row, redrawn every step;
            ``"per_rollout"`` one per row for the whole rollout; ``"model"`` the model's own propagation.
            Models without members ignore it.
        clip_actions: the model and the reward see the action clipped to the action spec's bounds (the
            originals'); the recorded ``action`` and its log-probability are the unclipped sample's.
        observation_clip: predicted observations are clipped to ``[-c, c]`` (ME-TRPO: 1e5); None: no clip.
        compile: run each step (the policy's draw, the model, the reward) as one ``torch.compile``d graph, built
            on the first batch (seconds) and reused. It pays where per-op overhead dominates, the small batches
            of on-policy imagination (``benchmarks/imagined_onpolicy.py``). The compiled graph draws the
            action noise from inductor's generator: seeded runs repeat, but do not equal the eager path's
            draws (``torch._inductor.config.fallback_random = True`` makes them equal, checked to 1e-5). Batches
            with ``params`` or ``task_params``, and a policy that is not tensor-level, run eagerly. Where
            compiling fails (no C++ compiler, an unsupported backend) it warns once and runs eagerly.
        total_batches: batches :meth:`__iter__` yields (-1: forever).
        seed: the collector's generator (start draws from a buffer, member draws).
        observation_key / action_key / member_key: the entries written (default: the env's).

    The batches carry no autograd graph (rollouts run under ``torch.no_grad()``): the learners that consume
    them (TRPO, PPO, GAE) recompute what they differentiate, and a batch can be stored as it is.

    Examples:
        >>> from torchrl_mbrl.modules import gaussian_actor
        >>> from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, imagined_env
        >>> env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
        >>> source = ImaginedCollector(env, gaussian_actor(3, 1), num_rollouts=8, horizon=20,
        ...                            start_sampler=InitialStateSampler(env_spec("Pendulum"), seed=0))
        >>> batch = source.rollout()
        >>> batch.shape, batch["next", "truncated"][:, -1].all().item()
        (torch.Size([8, 20]), True)
    """

    def __init__(
        self,
        env: ModelEnv,
        policy: ProbabilisticTensorDictSequential,
        *,
        num_rollouts: int,
        horizon: int,
        start_sampler: StartSampler,
        member_mode: MemberMode = "shared_per_step",
        clip_actions: bool = True,
        observation_clip: float | None = None,
        compile: bool = False,
        total_batches: int = -1,
        seed: int | None = None,
        observation_key: NestedKey | None = None,
        action_key: NestedKey | None = None,
        member_key: NestedKey | None = None,
    ):
        if num_rollouts < 1 or horizon < 1:
            raise ValueError(f"need num_rollouts >= 1 and horizon >= 1, got {num_rollouts} and {horizon}")
        if member_mode not in MEMBER_MODES:
            raise ValueError(f"unknown member_mode {member_mode!r}; valid: {', '.join(MEMBER_MODES)}")
        if observation_clip is not None and observation_clip <= 0:
            raise ValueError(f"observation_clip must be > 0 (or None), got {observation_clip}")
        if not callable(start_sampler):
            raise TypeError(f"start_sampler must be callable (n, device=, generator=) -> starts, got {type(start_sampler).__name__}")
        self.env, self.policy = env, policy
        self.num_rollouts, self.horizon = num_rollouts, horizon
        self.start_sampler, self.member_mode = start_sampler, member_mode
        self.observation_clip, self.total_batches = observation_clip, total_batches
        # the env's keys unless given: one key setting, on the model, flows through env and collector
        self.keys = tuple(key if key is not None else getattr(env, name, default) for key, name, default in (
            (observation_key, "observation_key", "observation"), (action_key, "action_key", "action"),
            (member_key, "member_key", "member_index")))
        action_key = self.keys[1]
        spec = env.full_action_spec[action_key]
        self._bounds = (spec.space.low, spec.space.high) if clip_actions and isinstance(spec, Bounded) else None
        self.generator = seeded_generator(seed)
        self._act = self._tensor_policy(policy)
        self.compile = compile
        self._compiled_transition = None  # built on the first compiled batch

    @property
    def frames_per_batch(self) -> int:
        return self.num_rollouts * self.horizon

    # ---- the policy at tensor level -----------------------------------------------------------------------
    def _tensor_policy(self, policy):
        """``obs -> (action, log_prob, {param: tensor})`` without TensorDicts for a ``ProbabilisticActor`` of
        one plain network; None for any other policy (then :meth:`_td_policy` runs it)."""
        obs_key, act_key, _ = self.keys
        parts = list(getattr(policy, "module", ()))
        if not isinstance(policy, ProbabilisticTensorDictSequential) or len(parts) != 2:
            return None
        head, prob = parts
        net = tensor_callable(head)
        if (net is None or list(head.in_keys) != [obs_key] or prob.out_keys[0] != act_key
                or not set(prob.in_keys) <= set(head.out_keys)):
            return None
        out_keys = list(head.out_keys)
        dist_kwargs = dict(prob.distribution_kwargs)
        param_names = dict(zip(prob.in_keys, prob.dist_keys))
        cls = prob.distribution_class
        if cls is IndependentNormal and not dist_kwargs.get("tanh_loc", False) and set(param_names.values()) == {"loc", "scale"}:
            by_name = {v: k for k, v in param_names.items()}

            def act_normal(obs: torch.Tensor):  # IndependentNormal's sample and log-probability, written out
                outputs = net(obs)
                outputs = dict(zip(out_keys, outputs if isinstance(outputs, tuple) else (outputs,)))
                loc, scale = outputs[by_name["loc"]], outputs[by_name["scale"]]
                noise = torch.randn_like(loc)
                action = loc + scale * noise
                return action, gaussian_log_prob(action, loc, scale), outputs

            return act_normal

        def act(obs: torch.Tensor):
            outputs = net(obs)
            outputs = dict(zip(out_keys, outputs if isinstance(outputs, tuple) else (outputs,)))
            dist = cls(**{param_names[k]: outputs[k] for k in param_names}, **dist_kwargs)
            action = dist.sample()
            return action, dist.log_prob(action), outputs

        return act

    def _task_policy(self, task_params: TensorDictBase):
        """``obs -> (action, log_prob, {loc, scale})`` with task k's parameters for the k-th group of rows."""
        network = gaussian_network(self.policy, self.keys[0])
        tasks = task_params.batch_size[0]
        if self.num_rollouts % tasks:
            raise ValueError(f"num_rollouts={self.num_rollouts} is not a multiple of the {tasks} tasks' parameters")
        params = dict(task_params.items())

        def act(obs: torch.Tensor):
            grouped = obs.reshape(tasks, -1, obs.shape[-1])
            loc, scale = vmap(lambda p, o: functional_call(network, p, (o,)))(params, grouped)
            loc, scale = loc.reshape(*obs.shape[:-1], -1), scale.reshape(*obs.shape[:-1], -1)
            noise = torch.randn_like(loc)
            action = loc + scale * noise
            return action, gaussian_log_prob(action, loc, scale), {"loc": loc, "scale": scale}

        return act

    def _td_policy(self, obs: torch.Tensor):
        obs_key, act_key, _ = self.keys
        td = self.policy(TensorDict({obs_key: obs}, batch_size=obs.shape[:-1]))
        log_prob = td.get("action_log_prob", None)
        if log_prob is None:
            log_prob = self.policy.get_dist(td).log_prob(td.get(act_key))
        params = {k: td.get(k) for k in ("loc", "scale") if k in td.keys()}
        return td.get(act_key), log_prob, params

    # ---- members ------------------------------------------------------------------------------------------
    def _members_honoured(self):
        """While members are chosen here, the ensemble predicts with the given member of each row (its
        ``propagation`` set to ``"fixed_model"`` for the batch; a model without propagation modes always does)."""
        model = self.env.world_model
        if self.member_mode == "model" or not isinstance(model, MemberModel):
            return contextlib.nullcontext()
        if hasattr(model, "propagation"):  # an ensemble's mode: the given member of each row, for the batch
            return _attribute_set_to(model, "propagation", "fixed_model")
        return contextlib.nullcontext()

    def _draw_members(self, shape: tuple[int, ...], device) -> torch.Tensor:
        elites = self.env.world_model.elites
        return elites[torch.randint(elites.numel(), shape, generator=self.generator).to(elites.device)].to(device)

    # ---- the batch ----------------------------------------------------------------------------------------
    @torch.no_grad()
    def rollout(
        self,
        *,
        start_observations: torch.Tensor | None = None,
        members: torch.Tensor | None = None,
        params: TensorDictBase | None = None,
        task_params: TensorDictBase | None = None,
    ) -> TensorDict:
        """One batch of ``num_rollouts`` imagined rollouts of ``horizon`` steps.

        Args:
            start_observations: ``(N, obs_dim)`` starts (default: drawn from the start sampler).
            members: ``(N,)`` member of each rollout for the whole rollout (MB-MPO's tasks); overrides
                ``member_mode``.
            params: policy parameters to act with instead of the policy's own (a ``TensorDict.from_module``
                layout), e.g. an adapted policy's.
            task_params: one set of parameters per task, a TensorDict of batch ``[K]`` keyed by the policy
                network's parameter names (:meth:`~torchrl_mbrl.objectives.MAMLTRPOLoss.adapt`); the rows are
                K contiguous groups of ``N / K``, group k acting with task k's parameters (MB-MPO's adapted
                policies), all in one vmapped call per step.
        """
        obs_key, act_key, member_key = self.keys
        env, n, horizon = self.env, self.num_rollouts, self.horizon
        device = env.device
        obs = start_observations if start_observations is not None else self.start_sampler(
            n, device=device, generator=self.generator)
        obs = obs.to(device=device, dtype=torch.float32)
        if obs.shape != (n, env.observation_dim):
            raise ValueError(f"expected start observations of shape {(n, env.observation_dim)}, got {tuple(obs.shape)}")
        uses_members = isinstance(env.world_model, MemberModel) and (members is not None or self.member_mode != "model")
        if members is not None:
            members = members.to(device).reshape(n)
        elif uses_members and self.member_mode == "per_rollout":
            members = self._draw_members((n,), device)
        shared = self._draw_members((horizon, 1), device) if uses_members and members is None and \
            self.member_mode == "shared_per_step" else None  # one member per step, drawn for the whole rollout
        swap = params.to_module(self.policy) if params is not None else contextlib.nullcontext()
        act = self._act or self._td_policy
        if task_params is not None:
            act = self._task_policy(task_params)
        transition = self._transition
        if self.compile and act is self._act and params is None:
            transition = self._compiled()
        steps = []
        terminated = None
        with swap, self._members_honoured(), set_exploration_type(ExplorationType.RANDOM), env.autocast_context(obs.device):
            for t in range(horizon):
                if not uses_members:
                    step_members = None
                elif members is not None:
                    step_members = members
                elif shared is not None:
                    step_members = shared[t].expand(n)
                else:  # per_step
                    step_members = self._draw_members((n,), device)
                try:
                    step = transition(act, obs, step_members, terminated)
                except BackendCompilerFailed as error:  # e.g. no C++ compiler on this host
                    lines = [line for line in str(error).splitlines() if line.strip()]
                    reason = lines[1] if len(lines) > 1 and lines[0].endswith("raised:") else lines[0] if lines else ""
                    warnings.warn(f"ImaginedCollector(compile=True): compiling failed ({reason}); imagining eagerly",
                                  stacklevel=2)
                    self.compile, transition = False, self._transition
                    step = transition(act, obs, step_members, terminated)
                action, log_prob, dist_params, next_obs, reward, terminated = step
                steps.append((obs, action, log_prob, dist_params, step_members, next_obs, reward, terminated))
                obs = next_obs.to(obs.dtype)
        return self._stack(steps)

    def _transition(self, act, obs, step_members, terminated):
        """One imagined step: the policy's draw, the model's next observation for the (clipped) action, the
        reward and termination."""
        action, log_prob, dist_params = act(obs)
        model_action = action if self._bounds is None else action.clamp(*self._bounds)
        next_obs, reward, terminated = self.env.step_tensors(obs, model_action, step_members, terminated, self.env.generator)
        if self.observation_clip is not None:
            next_obs = next_obs.clamp(-self.observation_clip, self.observation_clip)
        return action, log_prob, dist_params, next_obs, reward, terminated

    def _compiled(self):
        if self._compiled_transition is None:
            # static shapes: a batch's shapes never change within a run; the first step (no termination yet)
            # and the later ones are two graphs
            self._compiled_transition = torch.compile(self._transition, dynamic=False)
        return self._compiled_transition

    def _stack(self, steps) -> TensorDict:
        obs_key, act_key, member_key = self.keys
        n, horizon = self.num_rollouts, self.horizon
        o, a, lp, dp, m, no, r, term = zip(*steps)
        stack = lambda xs: torch.stack(xs, dim=1)  # noqa: E731  (N, H, ...)
        device = o[0].device
        terminated = stack(term).reshape(n, horizon, 1)
        truncated = torch.zeros_like(terminated)
        truncated[:, -1] = ~terminated[:, -1]
        done = terminated | truncated
        step_count = torch.arange(horizon, device=device).expand(n, horizon).unsqueeze(-1)
        start = torch.zeros_like(done[:, :1])
        td = TensorDict(
            {
                obs_key: stack(o), act_key: stack(a), "action_log_prob": stack(lp).float(),
                **{k: stack([p[k] for p in dp]) for k in dp[0]},
                "step_count": step_count,
                "done": torch.cat([start, done[:, :-1]], 1), "terminated": torch.cat([start, terminated[:, :-1]], 1),
                "truncated": torch.cat([start, truncated[:, :-1]], 1),
                "next": {obs_key: stack(no), "reward": stack(r).float(), "done": done, "terminated": terminated,
                         "truncated": truncated, "step_count": step_count + 1},
            },
            batch_size=[n, horizon],
            device=device,
        )
        if m[0] is not None:
            td.set(member_key, stack(m))
        return td

    def __iter__(self) -> Iterator[TensorDict]:
        produced = 0
        while self.total_batches < 0 or produced < self.total_batches:
            yield self.rollout()
            produced += 1

    # ---- checkpoint ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {"generator": self.generator.get_state()}
        if hasattr(self.start_sampler, "state_dict"):
            state["start_sampler"] = self.start_sampler.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        if "start_sampler" in state:
            self.start_sampler.load_state_dict(state["start_sampler"])


def drop_nonfinite_rollouts(
    batch: TensorDictBase,
    *,
    phase: str,
    model: torch.nn.Module | None = None,
    groups: int = 1,
    group_name: str = "group",
    keys: tuple[NestedKey, ...] = ROLLOUT_KEYS,
) -> tuple[TensorDictBase, int]:
    """``batch`` (``(N, H)``, rollouts first) without the rollouts that hold a NaN or inf in any of ``keys`` at
    any step, and how many rollouts were dropped: the imagined counterpart of
    :func:`~torchrl_mbrl.trainers.drop_nonfinite`. A model that predicts one non-finite step makes the rest of
    that rollout non-finite (and, through GAE, a baseline fit or a value net, every later update), so the
    whole rollout goes, as the planners rank a NaN candidate lowest.

    With ``groups=K`` the rows are K contiguous groups of ``N / K`` (MB-MPO's tasks); each group keeps its
    first ``m`` finite rollouts, ``m`` the fewest finite rollouts of any group, so the result still splits
    into K equal groups (the count then includes the finite rollouts cut to keep the groups equal).

    Args:
        batch: imagined rollouts, ``(N, H)``.
        phase: where the run is, for the error (``"ME-TRPO policy phase"``).
        model: the model that imagined them, named in the error (and its non-finite weights, if any).
        groups: K, the contiguous groups of rows that must stay equal in size.
        group_name: what a group is, for the error (``"task"``).
        keys: the entries checked (those present).

    Raises:
        NonFiniteError: every rollout (of some group) is non-finite: nothing is left to learn from.

    Examples:
        >>> td = TensorDict(observation=torch.zeros(4, 5, 1), batch_size=[4, 5])
        >>> td["observation"][1, 3] = float("nan")
        >>> kept, dropped = drop_nonfinite_rollouts(td, phase="example")
        >>> kept.shape, dropped
        (torch.Size([3, 5]), 1)
        >>> kept, dropped = drop_nonfinite_rollouts(td, phase="example", groups=2)  # 2 groups of 2 rows
        >>> kept.shape, dropped  # the NaN rollout, and one finite rollout of the other group
        (torch.Size([2, 5]), 2)
    """
    n = batch.batch_size[0]
    if groups < 1 or n % groups:
        raise ValueError(f"groups={groups} must divide the {n} rollouts")
    values = [v for v in (batch.get(key, None) for key in keys) if v is not None]
    finite = torch.ones(n, dtype=torch.bool, device=values[0].device if values else batch.device)
    for value in values:
        finite &= torch.isfinite(value.reshape(n, -1)).all(-1)
    if bool(finite.all()):
        return batch, 0
    per_group = finite.reshape(groups, -1)
    kept_per_group = int(per_group.sum(-1).min())
    if kept_per_group == 0:
        worst = int(per_group.sum(-1).argmin())
        where = f"all {n} imagined rollouts" if groups == 1 else \
            f"all {n // groups} imagined rollouts of {group_name} {worst} (of {groups})"
        name = "the model" if model is None else f"the model ({type(model).__name__})"
        broken = nonfinite_tensors(model) if model is not None else []
        weights = f"; its weights are non-finite ({', '.join(broken[:4])})" if broken else ""
        checked = ", ".join(".".join(key) if isinstance(key, tuple) else key for key in keys)
        raise NonFiniteError(f"{phase}: {where} hold a NaN or inf (in {checked}): {name} predicts non-finite "
                             f"values{weights}")
    # the first kept_per_group finite rows of each group, in their order
    rank = per_group.cumsum(-1) * per_group  # 1.. for the finite rows, 0 for the others
    keep = ((rank >= 1) & (rank <= kept_per_group)).reshape(n)
    return batch[keep], n - groups * kept_per_group


@contextlib.contextmanager
def _attribute_set_to(obj, name: str, value):
    """``obj.name = value`` for the block, the old value back after it."""
    before = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, before)
