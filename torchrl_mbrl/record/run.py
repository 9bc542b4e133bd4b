"""One training run's bookkeeping, as a recipe sees it: a facade over the run directory, the logger, the results file
and the parts in their own modules (checkpoints :mod:`~torchrl_mbrl.record.checkpoint`, episodes
:mod:`~torchrl_mbrl.record.episodes`, batches :mod:`~torchrl_mbrl.record.batches`, the progress bar
:mod:`~torchrl_mbrl.record.progress`, timing :mod:`~torchrl_mbrl.record.timing`)."""
from __future__ import annotations

import hashlib
import logging
import math
import os
import re
import signal
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.record.loggers import WandbLogger

from torchrl_mbrl.extras import require
from torchrl_mbrl.progress import add_listener, remove_listener
from torchrl_mbrl.record.batches import BatchSchedule
from torchrl_mbrl.record.checkpoint import RESUMABLE_CHANGES, ResumeSettingsError, RunCheckpoint, upgrade_results
from torchrl_mbrl.record.episodes import EpisodeLog, play_episodes
from torchrl_mbrl.record.files import RunDirLock, RunInterrupted, RunSetupError, SignalGuard
from torchrl_mbrl.record.logs import CSVLog
from torchrl_mbrl.record.progress import RunProgress
from torchrl_mbrl.record.results import RunResults, library_versions
from torchrl_mbrl.record.timing import ActionTimer, PhaseTimer, TimedBlock
from torchrl_mbrl.seeding import spawn_seeds

__all__ = ["LOGGERS", "METRIC_STREAMS", "RESUMABLE_CHANGES", "ResumeSettingsError", "Run", "RunExistsError",
           "RunInterrupted"]

log = logging.getLogger(__name__)

LOGGERS = ("csv", "wandb", "none")
METRIC_STREAMS = ("train", "eval")
#: The child of the run seed's streams (``spawn_seeds``) that seeds the global RNG once a fresh run is set up: the
#: random phase and all acting draw from it, whatever the construction of models before it consumed.
ACTING_STREAM = 31
RUN_OPTIONS = ("run_dir", "logger", "wandb_project", "wandb_group", "wandb_mode", "resume", "checkpoint_every", "progress")


class RunExistsError(RunSetupError, FileExistsError):
    """A new run (``resume`` off) in a folder that already holds one."""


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


def make_logger(kind: str, run_dir: Path, results: RunResults, project: str, group: str | None, mode: str):
    """The run's logger: one of :data:`LOGGERS` (``"none"``: None), in ``run_dir``."""
    if kind == "none":
        return None
    if kind == "csv":
        return CSVLog(exp_name="logs", log_dir=str(run_dir))
    if mode not in ("offline", "online"):
        raise ValueError(f"unknown wandb_mode {mode!r}; valid: offline, online")
    require("wandb", "wandb", what="logger=wandb")  # TorchRL's WandbLogger would name no extra
    name = f"{results.algorithm}-{results.env}-seed{results.seed}"
    # one wandb run per run folder, the same across resumes (variants and sweeps share names, not folders)
    return WandbLogger(exp_name=name, save_dir=str(run_dir), project=project, group=group, offline=mode == "offline",
                       config=results.config, id=wandb_run_id(run_dir, name), resume="allow")


class Run:
    """Everything a recipe records, in one run directory::

        run_dir/results.json       the shared results file (RunResults, strict JSON), rewritten as episodes finish
        run_dir/checkpoint.pt      the latest checkpoint, for resume=True (:class:`~torchrl_mbrl.record.checkpoint.RunCheckpoint`)
        run_dir/run.lock           the pid of the live run; a second process on the folder is refused
        run_dir/logs/scalars/...   CSV logs, ``step,value`` per metric (TorchRL's CSVLogger), or run_dir/wandb for wandb

    The recipe's loop, whose body the recipe writes::

        with run:                                   # failures and signals recorded; the progress bar listens
            for batch in run.collect(collector):    # the run's batches (run.schedule) until total_steps
                run.record(batch)                   # env steps, finished episodes, progress
                ...                                 # store, fit, update: in run.timed(...) blocks
                run.log(metrics)
                run.end_of_batch(state)             # checkpoint when due
            return run.close(collector, state)

    Its parts: :class:`~torchrl_mbrl.record.checkpoint.RunCheckpoint` (:meth:`checkpoint`, :meth:`restore`),
    :class:`~torchrl_mbrl.record.episodes.EpisodeLog` (:meth:`record`), :class:`~torchrl_mbrl.record.batches.BatchSchedule`
    (:meth:`collect`), :class:`~torchrl_mbrl.record.timing.PhaseTimer` (:meth:`timed`) and
    :class:`~torchrl_mbrl.record.progress.RunProgress` (moved per action of :meth:`time_actions`'s policy).

    Args:
        run_dir: the run's directory.
        algorithm / env / seed / config: the run's identity (written to the results file).
        total_steps: the env-step budget.
        logger: one of :data:`LOGGERS`.
        wandb_project / wandb_group / wandb_mode: wandb settings (``"offline"`` or ``"online"``).
        resume: continue from ``run_dir/checkpoint.pt`` if it exists.
        checkpoint_every: env steps between checkpoints (0: only at the end).
        progress: show a progress bar (off: a log line every 30 s).
        frames_per_batch / random_steps: the batch schedule (:class:`~torchrl_mbrl.record.batches.BatchSchedule`):
            the random steps (the collector's ``init_random_frames``) make a batch of their own, then
            ``frames_per_batch`` steps each (None: one batch).
        metric_stream: the episodes the paper's metric uses: ``"train"`` or ``"eval"`` (:meth:`evaluate`).
    """

    def __init__(
        self, run_dir: str | os.PathLike, *, algorithm: str, env: str, seed: int, config: dict | None = None,
        total_steps: int, logger: str = "csv", wandb_project: str = "torchrl_mbrl", wandb_group: str | None = None,
        wandb_mode: str = "offline", resume: bool = False, checkpoint_every: int = 0, progress: bool = True,
        frames_per_batch: int | None = None, random_steps: int = 0, metric_stream: str = "train",
    ):
        if logger not in LOGGERS:
            raise ValueError(f"unknown logger {logger!r}; valid: {', '.join(LOGGERS)}")
        if total_steps < 1 or checkpoint_every < 0:
            raise ValueError(f"need total_steps >= 1 and checkpoint_every >= 0, got {total_steps}, {checkpoint_every}")
        self.schedule = BatchSchedule(total_steps, random_steps, frames_per_batch)
        if metric_stream not in METRIC_STREAMS:
            raise ValueError(f"unknown metric_stream {metric_stream!r}; valid: {', '.join(METRIC_STREAMS)}")
        if not str(run_dir).strip():  # Path("") is the current directory
            raise ValueError("run_dir is empty: give the run a folder of its own, e.g. run_dir=runs/my_run")
        self.frames_per_batch, self.random_steps = frames_per_batch, random_steps
        self.dir = Path(run_dir)
        self.checkpoint_path, self.results_path = self.dir / "checkpoint.pt", self.dir / "results.json"
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = RunDirLock(self.dir)
        self._lock.acquire()  # one live run per folder: a second process is refused, naming the holder
        if not resume and self.results_path.exists():
            self._lock.release()
            raise RunExistsError(f"{self.dir} already holds a run; pass resume=true to continue it or choose another run_dir")
        self.resume, self.checkpoint_every = resume, checkpoint_every
        self.results = RunResults(algorithm, env, int(seed), config=dict(config or {}), total_steps=int(total_steps),
                                  versions=library_versions(), metric_stream=metric_stream)
        self._checkpoint = RunCheckpoint(self.dir, resume=resume)
        self._next_checkpoint = checkpoint_every or None
        self._episodes = EpisodeLog()
        self._elapsed, self._started = 0.0, time.perf_counter()
        self._phases = PhaseTimer()
        self.logger = make_logger(logger, self.dir, self.results, wandb_project, wandb_group, wandb_mode)
        self.progress = RunProgress(total=int(total_steps), desc=f"{algorithm} {env} seed {seed}", show=progress)
        self._action_timer: ActionTimer | None = None
        self._timed_before = (0.0, 0)  # action-selection seconds and calls up to the restored checkpoint
        self._signals = SignalGuard()  # SIGTERM and Ctrl-C, deferred while a checkpoint is written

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
            metric_stream=config.get("metric_stream", "train"), **options,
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
        """The ``frames_per_batch`` to build the collector with (:attr:`BatchSchedule.collector_frames`)."""
        return self.schedule.collector_frames

    # ---- logging and the results file ---------------------------------------------------------------------
    def log(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Log scalars (names like ``train/...``, ``time/...``) at ``step`` (default: the env step)."""
        if self.logger is None:
            return
        step = self.env_steps if step is None else step
        for name, value in metrics.items():
            self.logger.log_scalar(name, float(value.detach()) if torch.is_tensor(value) else float(value), step=step)

    def record(self, batch: TensorDictBase) -> list[float]:
        """Account for a collector batch: advance env steps, close finished episodes (:class:`EpisodeLog`), log
        their returns, move the progress bar. Returns the returns of the episodes that ended in this batch."""
        finished = self._episodes.record(batch, start=self.env_steps)
        for episode in finished:
            self.results.add_episode(*episode)
            self.log({"train/episode_return": episode.ret, "train/episode_length": episode.length}, episode.step)
        self.results.env_steps += batch.numel()
        last = self.results.episode_returns[-1] if self.results.episode_returns else float("nan")
        self.progress.batch_done(self.env_steps, batch.numel(), last, self.env_steps / max(self.elapsed, 1e-9))
        if finished:
            self.save_results()
        return [episode.ret for episode in finished]

    def evaluate(self, policy, env: EnvBase, *, steps: int, deterministic: bool = True) -> list[float]:
        """Play ``policy`` on ``env`` (not the training env) for up to ``steps`` env steps (:func:`play_episodes`:
        its mode, or sampled with ``deterministic=False``) and record the complete episodes at the current training
        step (``eval/episode_return``, the results' ``eval_*``); returns their returns. The time is the run's
        ``"evaluation"`` phase."""
        with self.timed("evaluation"):
            played = play_episodes(policy, env, steps=steps, deterministic=deterministic)
        for episode_return, length in played:
            self.results.add_eval_episode(self.env_steps, episode_return, length)
        returns = [episode_return for episode_return, _ in played]
        if returns:
            self.log({"eval/episode_return": sum(returns) / len(returns)})
        self.save_results()
        return returns

    def save_results(self) -> None:
        self.results.wall_clock_s = self.elapsed
        self.results.phase_seconds, self.results.subphase_seconds = self.phase_seconds, self.subphase_seconds
        if self._action_timer is not None:
            seconds = self._timed_before[0] + self._action_timer.seconds
            calls = self._timed_before[1] + self._action_timer.calls
            self.results.metrics.update(action_selection_total_s=seconds, action_selections=calls,
                                        action_selection_s=seconds / calls if calls else None)
        self.results.save(self.results_path)

    # ---- timing -------------------------------------------------------------------------------------------
    @contextmanager
    def timed(self, phase: str) -> Iterator[TimedBlock]:
        """Add the seconds inside the block to ``phase`` (the results' ``phase_seconds``, across resumes), each
        second once (:class:`~torchrl_mbrl.record.timing.PhaseTimer`: nested, one of the PHASES is itself, another
        name a sub-phase ``"<outer>/<name>"`` of the block around it). The block's ``seconds`` (its whole span, set
        on exit) serve the per-batch ``time/*_s`` logs: ``with run.timed("model_fit") as fit_time: ...``."""
        with self._phases.timed(phase) as block:
            yield block

    def add_seconds(self, phase: str, seconds: float) -> None:
        """Add ``seconds`` measured elsewhere (no :meth:`timed` block spans them) to ``phase``, or to a sub-phase
        ``"<outer>/<name>"``."""
        self._phases.add(phase, seconds)

    def add_to_summary(self, key: str, amount: float) -> None:
        """Add ``amount`` to the run-level value ``key`` of the results' ``metrics`` (0 before the first call;
        checkpointed with the results), for totals that are not phases of the loop (MB-MF's seconds per stage of
        its schedule, which span several phases)."""
        if not math.isfinite(amount):
            raise ValueError(f"{key}: amount must be finite, got {amount}")
        self.results.metrics[key] = self.results.metrics.get(key, 0.0) + float(amount)

    @property
    def phase_seconds(self) -> dict[str, float]:
        """Seconds per phase so far (the closed :meth:`timed` blocks), across resumes."""
        return self._phases.state_dict()

    @property
    def subphase_seconds(self) -> dict[str, float]:
        """Seconds per sub-phase (``"<outer>/<name>"``) so far, already counted in their phases."""
        return dict(self._phases.sub_seconds)

    def time_actions(self, policy):
        """Wrap the collector's policy in an :class:`ActionTimer`: the results file then reports its mean seconds
        per action (``metrics["action_selection_s"]``, across resumes), and each action moves the progress bar."""
        self._action_timer = ActionTimer(policy, progress="acting")
        return self._action_timer

    # ---- checkpoints --------------------------------------------------------------------------------------
    def checkpoint_due(self) -> bool:
        return self._next_checkpoint is not None and self.env_steps >= self._next_checkpoint

    def checkpoint(self, state: dict[str, Any]) -> None:
        """Save ``state`` (:meth:`RunCheckpoint.save`) with the run's position; a NaN or an inf in a module or an
        optimiser raises ``NonFiniteError`` and saves nothing. A SIGTERM or Ctrl-C waits until the files are written."""
        position = {"results": self.results, "carry": self._episodes.state_dict(), "elapsed": self.elapsed,
                    # taken with the elapsed time: their sum stays below it
                    "phase_seconds": self.phase_seconds, "subphase_seconds": self.subphase_seconds}
        self._checkpoint.save(state, position, env_steps=self.env_steps, in_episode=self._episodes.in_episode,
                              writing=self._signals.writing())
        if self.checkpoint_every:
            while self._next_checkpoint <= self.env_steps:
                self._next_checkpoint += self.checkpoint_every
        self.save_results()
        self._signals.raise_deferred()

    def restore(self, state: dict[str, Any], collector=None) -> bool:
        """Load the checkpoint into ``state``'s objects (:meth:`RunCheckpoint.load`: values without ``load_state_dict``
        are replaced in ``state``; ``collector``, over the env in ``state``, goes on exactly where the checkpoint
        left off) and the run's position; False if there is none or resume is off.

        The action timer starts from zero here: a collector calls its policy once on creation (to learn its
        output keys), and that call is not an action of the run."""
        if self._action_timer is not None:
            self._action_timer.reset()
        payload = self._checkpoint.load(state, collector, requested=self.results)
        if payload is None:
            # the global RNG from here on is the run's acting stream, whatever building the models drew before
            # (so the random phase sees the same actions whatever the model sizes)
            torch.manual_seed(spawn_seeds(self.results.seed, ACTING_STREAM + 1)[ACTING_STREAM])
            return False
        requested, self.results = self.results, upgrade_results(payload["results"])
        self.results.total_steps, self.results.config = requested.total_steps, requested.config
        metrics = self.results.metrics
        self._timed_before = (metrics.get("action_selection_total_s", 0.0), metrics.get("action_selections", 0))
        self._episodes.load_state_dict(payload["carry"])
        if payload["episode_lost"]:  # the env cannot save an episode in flight: the resumed run starts a new one
            self._episodes.drop_carried()
        self._elapsed, self._started = payload["elapsed"], time.perf_counter()
        # {}: a checkpoint from before the phases (or the sub-phases)
        self._phases.load_state_dict(payload.get("phase_seconds", {}), payload.get("subphase_seconds", {}))
        if self.checkpoint_every:
            self._next_checkpoint = (self.env_steps // self.checkpoint_every + 1) * self.checkpoint_every
        self.progress.env_steps = self.env_steps
        log.info("resumed %s at env step %d", self.dir, self.env_steps)
        return True

    # ---- the recipe's loop --------------------------------------------------------------------------------
    def collect(self, collector, batch_end: Callable[[int], int] | None = None):
        """The run's batches until ``total_steps`` (:meth:`BatchSchedule.join`, or the recipe's own ``batch_end``),
        from a collector built with ``frames_per_batch=run.collector_frames``, its time the ``"acting"`` phase; none
        for a run already done (a finished run resumed with the same budget is left as it is)."""
        if self.done:
            log.info("%s has already run its %d env steps: nothing to do", self.dir, self.results.total_steps)
            return
        yield from self.schedule.join(collector, self.env_steps, batch_end=batch_end, timed=lambda: self.timed("acting"))

    def end_of_batch(self, state: dict[str, Any]) -> None:
        """Checkpoint ``state`` when due (the last checkpoint is :meth:`close`'s)."""
        if not self.done and self.checkpoint_due():
            self.checkpoint(state)

    def close(self, collector, state: dict[str, Any]) -> RunResults:
        """Shut the collector down, take the final checkpoint and mark the run finished."""
        collector.shutdown()
        self.checkpoint(state)
        return self.finish()

    # ---- context, signals, end ----------------------------------------------------------------------------
    def __enter__(self) -> Run:
        """A run used as a context marks its results file ``"failed"`` with the error if the body raises, and
        ``"interrupted"`` on Ctrl-C or SIGTERM (which then exits the process with status 143); either signal during
        a checkpoint waits until its files are written. Inside, the progress bar hears :mod:`torchrl_mbrl.progress`."""
        self._signals.install()
        add_listener(self.progress.hear)
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        remove_listener(self.progress.hear)
        self._signals.uninstall()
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
        self.progress.close()
        if self.logger is not None and hasattr(self.logger, "experiment") and status != "running":
            finish = getattr(self.logger.experiment, "finish", None)
            if callable(finish):
                finish()
        if status != "running":
            self._lock.release()
        return self.results
