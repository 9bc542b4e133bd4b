"""One training run's bookkeeping: directory, logger, progress, episode returns, results file, checkpoints."""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import logging
import math
import os
import re
import random
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import CSVLogger, WandbLogger
from tqdm.auto import tqdm

from torchrl_mbrl.envs.transforms import env_state_dict, load_env_state_dict
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.record.files import RunDirLock, RunSetupError, load_checkpoint, save_checkpoint
from torchrl_mbrl.record.results import RunResults, library_versions
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.record.timing import ActionTimer, PhaseTimer, TimedBlock

__all__ = ["LOGGERS", "METRIC_STREAMS", "ResumeSettingsError", "Run", "RunExistsError", "RunInterrupted"]

log = logging.getLogger(__name__)

LOGGERS = ("csv", "wandb", "none")
METRIC_STREAMS = ("train", "eval")
#: The child of the run seed's streams (``spawn_seeds``) that seeds the global RNG once a fresh run is set up: the
#: random phase and all acting draw from it, whatever the construction of models before it consumed.
ACTING_STREAM = 31


class ResumeSettingsError(RunSetupError, ValueError):
    """A resume asked with settings the checkpoint was not run with."""


class RunExistsError(RunSetupError, FileExistsError):
    """A new run (``resume`` off) in a folder that already holds one."""


class RunInterrupted(SystemExit):
    """SIGTERM inside a run: the run is recorded ``"interrupted"`` and the process exits with 128 + the signal."""

    def __init__(self, signum: int):
        super().__init__(128 + signum)
        self.signum = signum


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["random"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _state_of(obj: Any) -> Any:
    if isinstance(obj, EnvBase):  # an env's state is its RNG streams (see env_state_dict)
        return env_state_dict(obj)
    if isinstance(obj, ReplayBuffer):
        return _compact_buffer_state(obj.state_dict())
    return obj.state_dict() if hasattr(obj, "state_dict") else obj


def _has_state(obj: Any) -> bool:
    return isinstance(obj, (EnvBase, ReplayBuffer)) or hasattr(obj, "load_state_dict")


def _learned_objects(state: dict[str, Any]) -> dict[str, Any]:
    """The entries of a checkpoint's state that hold learned numbers (modules, losses, optimisers): none of them
    may be saved non-finite."""
    return {k: v for k, v in state.items() if isinstance(v, (torch.nn.Module, torch.optim.Optimizer))}


def _compact_buffer_state(state: dict) -> dict:
    """A replay buffer's state with only its filled rows: a preallocated storage (e.g. 200k rows of
    Humanoid-ET, about 0.6 GB) is mostly empty when checkpointed early."""
    storage = state.get("_storage")
    if not isinstance(storage, dict) or not isinstance(storage.get("_storage"), dict) or "_len" not in storage:
        return state
    rows = storage["_len"]
    tensors = storage["_storage"]

    sizes = {v.shape[0] for v in _leaves(tensors) if torch.is_tensor(v) and v.ndim}
    if len(sizes) != 1 or rows >= min(sizes):
        return state
    size = sizes.pop()

    def cut(tree):  # clone: a view would save its whole underlying storage
        out = copy.copy(tree)  # keeps the state dict's type and metadata (the storage's batch size)
        for k, v in tree.items():
            out[k] = cut(v) if isinstance(v, dict) else v[:rows].clone() if torch.is_tensor(v) and v.ndim else v
        return out

    return {**state, "_storage": {**storage, "_storage": cut(tensors), "_rows_of": size}}


def _expand_buffer_state(state: dict) -> dict:
    """Undo :func:`_compact_buffer_state`: the filled rows back in a storage of the original size."""
    storage = state.get("_storage")
    if not isinstance(storage, dict) or "_rows_of" not in storage:
        return state
    size = storage["_rows_of"]

    def pad(tree):
        out = copy.copy(tree)
        for k, v in tree.items():
            if isinstance(v, dict):
                out[k] = pad(v)
            elif not (torch.is_tensor(v) and v.ndim):
                out[k] = v
            else:
                full = v.new_zeros((size, *v.shape[1:]))
                full[: v.shape[0]] = v
                out[k] = full
        return out

    rest = {k: v for k, v in storage.items() if k != "_rows_of"}
    return {**state, "_storage": {**rest, "_storage": pad(storage["_storage"])}}


def _leaves(tree: dict):
    for v in tree.values():
        yield from _leaves(v) if isinstance(v, dict) else (v,)


def _with_missing_fields(results: RunResults) -> RunResults:
    """A results object unpickled from an older checkpoint, given the defaults of the fields added since."""
    for f in dataclasses.fields(RunResults):
        if not hasattr(results, f.name):
            setattr(results, f.name, f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default)
    return results


def wandb_run_id(run_dir: str | os.PathLike, name: str) -> str:
    """A wandb run id unique to ``run_dir`` and stable across resumes: ``name`` plus a digest of the folder.

    Examples:
        >>> wandb_run_id("runs/a", "sac-Pendulum-seed0") == wandb_run_id("runs/a", "sac-Pendulum-seed0")
        True
        >>> wandb_run_id("runs/a", "x") != wandb_run_id("runs/b", "x")
        True
    """
    digest = hashlib.sha1(str(Path(run_dir).resolve()).encode()).hexdigest()[:10]
    return re.sub(r"[^A-Za-z0-9_-]", "_", f"{name}-{digest}")  # wandb ids take no "/" (dmc/<task>) and the like


RUN_OPTIONS = ("run_dir", "logger", "wandb_project", "wandb_group", "wandb_mode", "resume", "checkpoint_every", "progress")
#: The settings a resumed run may change; any other difference from the checkpoint's config is an error.
#: ``total_steps`` may only grow (it extends a run).
RESUMABLE_CHANGES = ("run_dir", "logger", "wandb_project", "wandb_group", "wandb_mode", "resume", "checkpoint_every",
                     "progress", "total_steps")


class Run:
    """Everything a recipe records, in one run directory::

        run_dir/results.json       the shared results file (RunResults, strict JSON), rewritten as episodes finish
        run_dir/checkpoint.pt      the latest checkpoint, for resume=True (atomic; checkpoint.prev.pt the one before,
                                   checkpoint.json their SHA-256: :mod:`torchrl_mbrl.record.files`)
        run_dir/run.lock           the pid of the live run; a second process on the folder is refused
        run_dir/logs/scalars/...   CSV logs (TorchRL CSVLogger), or run_dir/wandb for wandb

    :meth:`record` reads finished episodes out of collector batches (``("next", "reward")`` and
    ``("next", "done")``, time the last batch dimension), logs ``train/episode_return`` against env steps,
    and advances the progress bar (or a periodic log line without a terminal). :meth:`checkpoint` saves
    the ``state_dict()`` of every object it is given plus the RNG states and the run's own position (and, inside
    an episode, the collector's carried step), refusing non-finite weights; :meth:`restore` loads them back,
    truncates the logs to the checkpoint, puts an episode in flight back where the env can save one, and returns
    True. A fresh run's :meth:`restore` seeds the global RNG with the run's acting stream instead.

    :meth:`timed` splits the wall-clock time by phase of the loop (the results' ``phase_seconds``):
    :meth:`collect` times the collector's batches as ``"acting"``, :meth:`evaluate` its episodes as
    ``"evaluation"``, and the recipe wraps its fits and updates (``with run.timed("model_fit"): ...``).

    Args:
        run_dir: the run's directory.
        algorithm / env / seed / config: the run's identity (written to the results file).
        total_steps: the env-step budget.
        logger: one of :data:`LOGGERS`.
        wandb_project / wandb_group / wandb_mode: wandb settings (``"offline"`` or ``"online"``).
        resume: continue from ``run_dir/checkpoint.pt`` if it exists.
        checkpoint_every: env steps between checkpoints (0: only at the end).
        progress: show a progress bar.
        frames_per_batch: env steps per batch of the recipe's loop (:meth:`collect`); None: one batch.
        random_steps: the uniform random steps the run starts with (the collector's ``init_random_frames``):
            they make a batch of their own, so the first fit sees exactly them and the policy acts from
            step ``random_steps`` on, whatever ``frames_per_batch`` is.
        metric_stream: the episodes the paper's metric uses: ``"train"`` or ``"eval"`` (:meth:`evaluate`).
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        *,
        algorithm: str,
        env: str,
        seed: int,
        config: dict | None = None,
        total_steps: int,
        logger: str = "csv",
        wandb_project: str = "torchrl_mbrl",
        wandb_group: str | None = None,
        wandb_mode: str = "offline",
        resume: bool = False,
        checkpoint_every: int = 0,
        progress: bool = True,
        frames_per_batch: int | None = None,
        random_steps: int = 0,
        metric_stream: str = "train",
    ):
        if logger not in LOGGERS:
            raise ValueError(f"unknown logger {logger!r}; valid: {', '.join(LOGGERS)}")
        if total_steps < 1 or checkpoint_every < 0:
            raise ValueError(f"need total_steps >= 1 and checkpoint_every >= 0, got {total_steps}, {checkpoint_every}")
        if (frames_per_batch is not None and frames_per_batch < 1) or random_steps < 0:
            raise ValueError(f"need frames_per_batch >= 1 and random_steps >= 0, got {frames_per_batch}, {random_steps}")
        if metric_stream not in METRIC_STREAMS:
            raise ValueError(f"unknown metric_stream {metric_stream!r}; valid: {', '.join(METRIC_STREAMS)}")
        if not str(run_dir).strip():  # Path("") is the current directory
            raise ValueError("run_dir is empty: give the run a folder of its own, e.g. run_dir=runs/my_run")
        self.frames_per_batch, self.random_steps = frames_per_batch, random_steps
        self.dir = Path(run_dir)
        self.checkpoint_path = self.dir / "checkpoint.pt"
        self.results_path = self.dir / "results.json"
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = RunDirLock(self.dir)
        self._lock.acquire()  # one live run per folder: a second process is refused, naming the holder
        if not resume and self.results_path.exists():
            self._lock.release()
            raise RunExistsError(f"{self.dir} already holds a run; pass resume=true to continue it or choose another run_dir")
        self.resume = resume
        self.results = RunResults(
            algorithm, env, int(seed), config=dict(config or {}), total_steps=int(total_steps), versions=library_versions(),
            metric_stream=metric_stream,
        )
        self.checkpoint_every = checkpoint_every
        self._next_checkpoint = checkpoint_every or None
        self._carry_return: torch.Tensor | None = None  # per-env return of the episode in progress
        self._carry_length: torch.Tensor | None = None
        self._elapsed = 0.0
        self._started = time.perf_counter()
        self._phases = PhaseTimer()
        self.logger = self._make_logger(logger, wandb_project, wandb_group, wandb_mode)
        self._progress = None
        self._show_progress = progress
        self._last_log = time.perf_counter()
        self._action_timer: ActionTimer | None = None
        self._timed_before = (0.0, 0)  # action-selection seconds and calls up to the restored checkpoint
        self._collector = None  # the restored collector: its carrier is checkpointed when an episode is in flight
        self._previous_handlers: dict[int, Any] = {}  # the signal handlers the run replaced, while it runs
        self._deferred_signal: int | None = None  # a SIGTERM or Ctrl-C that came while a checkpoint was being written
        self._writing_checkpoint = False

    @classmethod
    def from_config(cls, config: dict, *, algorithm: str, random_steps: int | None = None) -> Run:
        """A run from a recipe's flat config (``env``, ``seed``, ``total_steps``, :data:`RUN_OPTIONS`, and
        ``frames_per_batch`` / ``init_random_steps`` where the recipe has them); ``random_steps`` overrides
        ``init_random_steps`` where the recipe knows better (none for a planner on the true model)."""
        missing = [k for k in ("env", "seed", "total_steps", "run_dir") if k not in config]
        if missing:
            raise KeyError(f"the recipe config lacks {missing}")
        options = {k: config[k] for k in RUN_OPTIONS if k in config}
        return cls(
            options.pop("run_dir"), algorithm=algorithm, env=config["env"], seed=config["seed"], config=config,
            total_steps=config["total_steps"], frames_per_batch=config.get("frames_per_batch"),
            random_steps=(config.get("init_random_steps") or 0) if random_steps is None else random_steps,
            metric_stream=config.get("metric_stream", "train"),
            **options,
        )

    # ---- position -----------------------------------------------------------------------------------------
    @property
    def env_steps(self) -> int:
        return self.results.env_steps

    @property
    def done(self) -> bool:
        return self.env_steps >= self.results.total_steps

    @property
    def elapsed(self) -> float:
        """Wall-clock seconds of the run so far, across resumes (the results' ``wall_clock_s``)."""
        return self._elapsed + time.perf_counter() - self._started

    @property
    def collector_frames(self) -> int:
        """The ``frames_per_batch`` to build the collector with: the largest step count dividing the random
        phase, the batch and the budget. :meth:`collect` joins the collector's batches into the run's own, so
        the random phase and the budget are exact (the last batch is short when the budget asks for it)."""
        return math.gcd(self.frames_per_batch or self.results.total_steps, self.random_steps, self.results.total_steps)

    def _batch_end(self, step: int) -> int:
        """Where the run's batch that starts at env step ``step`` ends."""
        total, random_steps = self.results.total_steps, self.random_steps
        if step < random_steps:
            return min(random_steps, total)
        if self.frames_per_batch is None:
            return total
        return min(random_steps + ((step - random_steps) // self.frames_per_batch + 1) * self.frames_per_batch, total)

    # ---- logging ------------------------------------------------------------------------------------------
    def _make_logger(self, kind: str, project: str, group: str | None, mode: str):
        if kind == "none":
            return None
        if kind == "csv":
            return CSVLogger(exp_name="logs", log_dir=str(self.dir))
        if mode not in ("offline", "online"):
            raise ValueError(f"unknown wandb_mode {mode!r}; valid: offline, online")
        name = f"{self.results.algorithm}-{self.results.env}-seed{self.results.seed}"
        # one wandb run per run folder, the same across resumes (variants and sweeps share names, not folders)
        return WandbLogger(
            exp_name=name, save_dir=str(self.dir), project=project, group=group, offline=mode == "offline",
            config=self.results.config, id=wandb_run_id(self.dir, name), resume="allow",
        )

    def log(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Log scalars (names like ``train/...``, ``time/...``) at ``step`` (default: the env step)."""
        if self.logger is None:
            return
        step = self.env_steps if step is None else step
        for name, value in metrics.items():
            self.logger.log_scalar(name, float(value.detach()) if torch.is_tensor(value) else float(value), step=step)

    def record(self, batch: TensorDictBase) -> list[float]:
        """Account for a collector batch: advance env steps, close finished episodes, log their returns.

        Returns the returns of the episodes that ended in this batch."""
        reward = batch.get(("next", "reward")).reshape(*batch.batch_size)
        done = batch.get(("next", "done")).reshape(*batch.batch_size)
        if batch.batch_dims == 1:
            reward, done = reward.unsqueeze(0), done.unsqueeze(0)
        n_envs, horizon = reward.shape
        if self._carry_return is None or self._carry_return.shape[0] != n_envs:
            self._carry_return = torch.zeros(n_envs, dtype=torch.float64)
            self._carry_length = torch.zeros(n_envs, dtype=torch.long)
        finished = []
        reward, done = reward.double().cpu(), done.cpu()
        start = self.env_steps
        last_end = torch.full((n_envs,), -1)
        ends = done.nonzero().tolist()
        # episode returns are sums over their own steps (not differences of running sums), so a NaN reward
        # spoils its episode's return only
        for e, t in sorted(ends, key=lambda et: (et[1], et[0])):  # in env-step order: by time, then env
            prev = int(last_end[e])
            episode_return = float(self._carry_return[e] + reward[e, prev + 1:t + 1].sum())
            length = int(self._carry_length[e]) + t - prev
            step = start + (t + 1) * n_envs
            finished.append(episode_return)
            self.results.add_episode(step, episode_return, length)
            self.log({"train/episode_return": episode_return, "train/episode_length": length}, step)
            self._carry_return[e], self._carry_length[e] = 0.0, 0
            last_end[e] = t
        # the episodes still running carry their partial sums into the next batch
        in_tail = torch.arange(horizon) > last_end[:, None]
        self._carry_return += torch.where(in_tail, reward, 0.0).sum(1)
        self._carry_length += horizon - 1 - last_end
        self.results.env_steps = start + n_envs * horizon
        self._update_progress(n_envs * horizon)
        if finished:
            self.save_results()
        return finished

    def _update_progress(self, steps: int) -> None:
        fps = self.env_steps / max(self.elapsed, 1e-9)
        last = self.results.episode_returns[-1] if self.results.episode_returns else float("nan")
        if self._show_progress:
            if self._progress is None:
                self._progress = tqdm(total=self.results.total_steps, initial=self.env_steps - steps, unit="step",
                                      desc=f"{self.results.algorithm} {self.results.env} seed {self.results.seed}")
            self._progress.update(steps)
            self._progress.set_postfix(ret=f"{last:.1f}", fps=f"{fps:.0f}", refresh=False)
        elif time.perf_counter() - self._last_log > 30:
            log.info("step %d/%d  last return %.1f  %.0f steps/s", self.env_steps, self.results.total_steps, last, fps)
            self._last_log = time.perf_counter()

    @torch.no_grad()
    def evaluate(self, policy, env: EnvBase, *, steps: int, deterministic: bool = True) -> list[float]:
        """Play ``policy`` deterministically (its mode: ``ExplorationType.DETERMINISTIC``; ``deterministic=False``:
        sampled, as SLBO evaluated) on ``env`` (not the training env) for up to ``steps`` env steps, episode
        after episode, as rlkit's evaluation did: an episode cut short by the step budget is dropped. The
        complete episodes are recorded at the current training step (``eval/episode_return``, the results'
        ``eval_*``); their returns are returned. The time is the run's ``"evaluation"`` phase."""
        horizon = getattr(env, "horizon", None) or steps
        returns, remaining = [], steps
        mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        with self.timed("evaluation"), set_exploration_type(mode):
            while remaining > 0:
                episode = env.rollout(min(remaining, horizon), policy, break_when_any_done=True)
                remaining -= episode.numel()
                if not bool(episode.get(("next", "done"))[-1].all()):
                    break  # cut short by the budget: not an episode
                episode_return = float(episode.get(("next", "reward")).sum())
                returns.append(episode_return)
                self.results.add_eval_episode(self.env_steps, episode_return, episode.numel())
        if returns:
            self.log({"eval/episode_return": sum(returns) / len(returns)})
        self.save_results()
        return returns

    @contextmanager
    def timed(self, phase: str) -> Iterator[TimedBlock]:
        """Add the seconds spent inside the block to ``phase``'s total (the results' ``phase_seconds``, kept
        across resumes like the wall-clock time). The recipes use :data:`~torchrl_mbrl.record.timing.PHASES`:
        ``"acting"`` (:meth:`collect`'s own), ``"model_fit"``, ``"policy_update"`` and ``"evaluation"``
        (:meth:`evaluate`'s own), and may add names of their own.

        Blocks may nest; each second counts once, in the innermost block (an evaluation inside a timed
        update is evaluation time, not update time), so the totals never exceed the wall-clock time. The block
        yields a :class:`~torchrl_mbrl.record.timing.TimedBlock` whose ``seconds`` (the whole span, set on exit)
        serve the per-batch ``time/*_s`` logs: ``with run.timed("model_fit") as fit_time: ...``."""
        with self._phases.timed(phase) as block:
            yield block

    @property
    def phase_seconds(self) -> dict[str, float]:
        """Seconds per phase so far (the closed :meth:`timed` blocks), across resumes."""
        return self._phases.state_dict()

    def time_actions(self, policy):
        """Wrap the collector's policy in an :class:`ActionTimer`; the results file then reports its mean
        seconds per action (``metrics["action_selection_s"]``), across resumes."""
        self._action_timer = ActionTimer(policy)
        return self._action_timer

    def save_results(self) -> None:
        self.results.wall_clock_s = self.elapsed
        self.results.phase_seconds = self._phases.state_dict()
        if self._action_timer is not None:
            seconds = self._timed_before[0] + self._action_timer.seconds
            calls = self._timed_before[1] + self._action_timer.calls
            self.results.metrics.update(action_selection_total_s=seconds, action_selections=calls,
                                        action_selection_s=seconds / calls if calls else None)
        self.results.save(self.results_path)

    # ---- checkpoints --------------------------------------------------------------------------------------
    def checkpoint_due(self) -> bool:
        return self._next_checkpoint is not None and self.env_steps >= self._next_checkpoint

    def checkpoint(self, state: dict[str, Any]) -> None:
        """Save ``{name: obj.state_dict()}`` for each object (or the value itself if it has no
        ``state_dict``), the RNG states and the run's position (:func:`~torchrl_mbrl.record.files.save_checkpoint`:
        atomic, checksummed, the previous checkpoint kept).

        Raises:
            NonFiniteError: a module or optimiser in ``state`` holds a NaN or an inf; nothing is saved, so the
                last checkpoint stays a good one to resume from.
        """
        check_finite(f"checkpoint at env step {self.env_steps}", **_learned_objects(state))
        payload = {
            "objects": {k: _state_of(v) for k, v in state.items()},
            "rng": _rng_state(),
            "results": self.results,
            "carry": (self._carry_return, self._carry_length),
            "elapsed": self.elapsed,
            "phase_seconds": self._phases.state_dict(),  # taken with the elapsed time: their sum stays below it
            "log_rows": self._csv_rows(),
        }
        carrier = getattr(self._collector, "_carrier", None)
        if carrier is not None and self._carry_length is not None and bool((self._carry_length > 0).any()):
            payload["collector_carrier"] = carrier.clone()  # the step the episode in flight goes on from
        self._writing_checkpoint = True  # a SIGTERM or Ctrl-C now waits until the files are consistent
        try:
            save_checkpoint(payload, self.dir, env_steps=self.env_steps)
        finally:
            self._writing_checkpoint = False
        if self.checkpoint_every:
            while self._next_checkpoint <= self.env_steps:
                self._next_checkpoint += self.checkpoint_every
        self.save_results()
        if self._deferred_signal is not None:
            self._raise_for(self._deferred_signal)

    def restore(self, state: dict[str, Any], collector=None) -> bool:
        """Load the checkpoint into the given objects (same names as saved); False if there is none or
        resume is off. Values without ``load_state_dict`` are returned through ``state`` (replaced).

        ``collector`` (a TorchRL collector over the env in ``state``) is reset after the env's RNG streams
        are restored, since it reset its env on creation, and its ``init_random_frames`` shrink by the steps
        already taken: the resumed run then continues exactly where the checkpoint left off.

        The action timer starts from zero here: a collector calls its policy once on creation (to learn its
        output keys), and that call is not an action of the run."""
        if self._action_timer is not None:
            self._action_timer.reset()
        self._collector = collector
        # a damaged checkpoint raises here, before anything is written: the results on disk stay as they were
        payload = load_checkpoint(self.dir) if self.resume else None
        if payload is None:
            if self.resume:
                log.info("resume requested but %s has no checkpoint: starting afresh", self.dir)
            # the global RNG from here on is the run's acting stream, whatever building the models drew before
            # (so the random phase sees the same actions whatever the model sizes)
            torch.manual_seed(spawn_seeds(self.results.seed, ACTING_STREAM + 1)[ACTING_STREAM])
            return False
        self._check_resumed_config(payload["results"])
        # a plain value an older checkpoint lacks (a flag added since) keeps the recipe's default; a missing module,
        # optimiser, buffer or env means the state was laid out otherwise
        missing = [name for name, obj in state.items() if name not in payload["objects"] and _has_state(obj)]
        if missing:  # e.g. a checkpoint of an earlier version of the recipe
            raise ResumeSettingsError(f"the checkpoint {self.checkpoint_path} holds no {', '.join(missing)} (it holds "
                                      f"{', '.join(payload['objects'])}): it was written by another version of this "
                                      "recipe and cannot be resumed by this one; start a new run_dir")
        for name, obj in state.items():
            if name not in payload["objects"]:
                continue
            saved = payload["objects"][name]
            if isinstance(obj, EnvBase):
                load_env_state_dict(obj, saved)
            elif isinstance(obj, ReplayBuffer):
                obj.load_state_dict(_expand_buffer_state(saved))
            elif hasattr(obj, "load_state_dict"):
                obj.load_state_dict(saved)
            else:
                state[name] = saved
        _set_rng_state(payload["rng"])
        requested = self.results
        self.results = _with_missing_fields(payload["results"])
        self.results.total_steps, self.results.config = requested.total_steps, requested.config
        metrics = self.results.metrics
        self._timed_before = (metrics.get("action_selection_total_s", 0.0), metrics.get("action_selections", 0))
        self._carry_return, self._carry_length = payload["carry"]
        in_episode = self._carry_length is not None and bool((self._carry_length > 0).any())
        self._elapsed = payload["elapsed"]
        self._phases.load_state_dict(payload.get("phase_seconds", {}))  # {}: a checkpoint from before the phases
        self._started = time.perf_counter()
        if self.checkpoint_every:
            self._next_checkpoint = (self.env_steps // self.checkpoint_every + 1) * self.checkpoint_every
        self._truncate_csv_logs(self.env_steps, payload.get("log_rows"))
        if collector is not None:
            collector.reset()
            collector.init_random_frames = max(0, (collector.init_random_frames or 0) - self.env_steps)
        if in_episode and not self._continue_episode(state, payload, collector):
            log.warning("the checkpoint fell inside an episode and this env cannot save one in flight: the resumed "
                        "run starts a new one")
            self._carry_return.zero_()
            self._carry_length.zero_()
        log.info("resumed %s at env step %d", self.dir, self.env_steps)
        return True

    def _continue_episode(self, state: dict[str, Any], payload: dict, collector) -> bool:
        """Put the episode that was in flight at the checkpoint back: the env's live episode (its simulator state,
        step count and RNG streams, where the env saves them) and the collector's carrier (the observation it
        steps from). False when that cannot be done (another env, an older checkpoint)."""
        carrier = payload.get("collector_carrier")
        envs = {k: v for k, v in state.items() if isinstance(v, EnvBase)}
        if carrier is None or collector is None or not hasattr(collector, "_carrier") or not envs:
            return False
        if not any("episode" in payload["objects"][k] for k in envs):  # the training env saved no live episode
            return False
        for name, env in envs.items():  # the collector's reset moved them on: back to the checkpoint
            load_env_state_dict(env, payload["objects"][name])
        collector._carrier.update(carrier.to(collector._carrier.device))
        return True

    def _check_resumed_config(self, saved: RunResults) -> None:
        """A resume runs the checkpoint's algorithm: only :data:`RESUMABLE_CHANGES` may differ."""
        old, new = saved.config, self.results.config
        changed = sorted(k for k in set(old) | set(new) if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k))
        if changed:
            diffs = ", ".join(f"{k} ({old.get(k)!r} in the checkpoint, {new.get(k)!r} now)" for k in changed)
            raise ResumeSettingsError(
                f"{self.dir} was run with other settings: {diffs}. Resume with the checkpoint's settings (only "
                f"{', '.join(RESUMABLE_CHANGES)} may change), or start a new run_dir"
            )
        if self.results.total_steps < saved.total_steps:
            raise ResumeSettingsError(
                f"total_steps={self.results.total_steps}: {self.dir} was run with total_steps={saved.total_steps}; a "
                f"resume keeps the budget or extends it (total_steps >= {saved.total_steps})")

    def _csv_rows(self) -> dict[str, int]:
        """Rows written so far to each CSV log (relative path: count), the cut a resume truncates back to."""
        root = self.dir / "logs" / "scalars"
        if not root.exists():
            return {}
        counts = {}
        for path in root.rglob("*.csv"):
            with open(path) as f:
                counts[str(path.relative_to(root))] = sum(1 for _ in f)
        return counts

    def _truncate_csv_logs(self, step: int, rows: dict[str, int] | None = None) -> None:
        """Drop CSV rows written after the checkpoint, so the resumed run's logs have no duplicates: each file back
        to the rows it had at the checkpoint (``rows``; a file made since is emptied), whatever its rows are indexed
        by (env steps, or a model's epochs). A checkpoint from before that record cuts at env step ``step``."""
        root = self.dir / "logs" / "scalars"
        for path in root.rglob("*.csv"):
            lines = path.read_text().splitlines(keepends=True)
            if rows is not None:
                kept = lines[: rows.get(str(path.relative_to(root)), 0)]
            else:
                kept = [line for line in lines if line.strip() and int(float(line.split(",")[0])) <= step]
            path.write_text("".join(kept))

    # ---- the recipe's loop, whose body the recipe writes ----------------------------------------------------
    #     with run:
    #         for batch in run.collect(collector):   # until total_steps (nothing for a finished run)
    #             run.record(batch)                 # env steps, finished episodes, progress
    #             ...                               # store, fit, update: the algorithm, in run.timed(...) blocks
    #             run.log(metrics)
    #             run.end_of_batch(state)           # checkpoint when due
    #         return run.close(collector, state)
    def collect(self, collector, batch_end: Callable[[int], int] | None = None):
        """The run's batches until ``total_steps`` env steps are done: the random phase (``random_steps``), then
        ``frames_per_batch`` steps each, the last one short if the budget says so; none for a run that is
        already done (a finished run resumed with the same budget is left as it is).

        The collector must be built with ``frames_per_batch=run.collector_frames``: its batches are joined
        (along time) into the run's. A recipe with a schedule of its own (phases of different batch sizes)
        passes ``batch_end``, the env step at which the batch starting at a given step ends, and builds its
        collector with a ``frames_per_batch`` that divides every such batch.

        The time spent inside the collector (env steps plus the policy or planner) is the ``"acting"`` phase."""
        if self.done:
            log.info("%s has already run its %d env steps: nothing to do", self.dir, self.results.total_steps)
            return
        schedule = batch_end or self._batch_end

        def batch_end(start: int) -> int:
            end = schedule(start)
            if not start < end <= self.results.total_steps:
                raise ValueError(f"the batch starting at env step {start} must end after it and by total_steps="
                                 f"{self.results.total_steps}; the schedule says {end}")
            return end

        step, parts = self.env_steps, []
        end = batch_end(step)
        batches = iter(collector)
        while True:
            with self.timed("acting"):  # the collector's own time: env steps plus the policy or planner
                part = next(batches, None)
            if part is None:
                return
            parts.append(part)
            step += part.numel()
            if step > end:
                raise ValueError(f"the collector's batches of {part.numel()} steps overshoot the run's batch ending at "
                                 f"env step {end}: build it with frames_per_batch=run.collector_frames "
                                 f"({self.collector_frames})")
            if step < end:
                continue
            yield parts[0] if len(parts) == 1 else torch.cat(parts, dim=parts[0].batch_dims - 1)
            if step >= self.results.total_steps:
                return
            parts, end = [], batch_end(step)

    def end_of_batch(self, state: dict[str, Any]) -> None:
        """Checkpoint ``state`` when due (the last checkpoint is :meth:`close`'s)."""
        if not self.done and self.checkpoint_due():
            self.checkpoint(state)

    def close(self, collector, state: dict[str, Any]) -> RunResults:
        """Shut the collector down, take the final checkpoint and mark the run finished."""
        collector.shutdown()
        self.checkpoint(state)
        return self.finish()

    # ---- end ----------------------------------------------------------------------------------------------
    def __enter__(self) -> Run:
        """A run used as a context marks its results file ``"failed"`` with the error if the body raises, and
        ``"interrupted"`` on Ctrl-C or SIGTERM (which then exits the process with status 143); either signal during
        a checkpoint waits until its files are written."""
        if threading.current_thread() is threading.main_thread():  # signal handlers live in the main thread
            self._previous_handlers[signal.SIGTERM] = signal.signal(signal.SIGTERM, self._on_signal)
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not where Ctrl-C is ignored
                self._previous_handlers[signal.SIGINT] = signal.signal(signal.SIGINT, self._on_signal)
        return self

    def _on_signal(self, signum, frame) -> None:
        if self._writing_checkpoint:
            self._deferred_signal = signum
            return
        self._raise_for(signum)

    @staticmethod
    def _raise_for(signum: int) -> None:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise RunInterrupted(signum)

    def __exit__(self, exc_type, exc, tb) -> bool:
        for signum, previous in self._previous_handlers.items():  # None: a handler set outside Python
            signal.signal(signum, signal.SIG_DFL if previous is None else previous)
        self._previous_handlers = {}
        if isinstance(exc, (KeyboardInterrupt, RunInterrupted)):
            how = f"signal {signal.Signals(exc.signum).name}" if isinstance(exc, RunInterrupted) else "Ctrl-C"
            self.finish("interrupted", f"stopped by {how} at env step {self.env_steps}; resume=true continues from "
                                       "the last checkpoint")
        elif exc is not None:
            self.finish("failed", f"{exc_type.__name__}: {exc}")
        return False

    def finish(self, status: str = "finished", error: str | None = None) -> RunResults:
        self.results.status, self.results.error = status, error
        self.save_results()
        if self._progress is not None:
            self._progress.close()
        if self.logger is not None and hasattr(self.logger, "experiment") and status != "running":
            finish = getattr(self.logger.experiment, "finish", None)
            if callable(finish):
                finish()
        if status != "running":
            self._lock.release()
        return self.results
