"""The results file every recipe writes and the benchmark harness reads."""
from __future__ import annotations

import json
import math
import os
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["RESULTS_FORMAT", "DamagedFileError", "RunResults", "final_performance", "json_safe", "library_versions"]


class DamagedFileError(ValueError):
    """A run's JSON file (``results.json``, ``job.json``) that cannot be read: the message names the file."""


def read_json(path: str | os.PathLike) -> dict:
    """A JSON object from ``path``, or :class:`DamagedFileError` naming the file (truncated, overwritten...)."""
    try:
        data = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DamagedFileError(f"{path} is damaged ({exc}): delete it to let the run start again, or restore a copy") from None
    if not isinstance(data, dict):
        raise DamagedFileError(f"{path} is damaged (not a JSON object): delete it or restore a copy")
    return data

RESULTS_FORMAT = "torchrl_mbrl.results/1"


def library_versions() -> dict[str, str]:
    """Versions of the libraries a result depends on."""
    import gymnasium
    import mujoco
    import tensordict
    import torch
    import torchrl

    import torchrl_mbrl

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "torchrl_mbrl": torchrl_mbrl.__version__,
    }


@dataclass
class RunResults:
    """One run: its identity, configuration, and the return of every finished training episode.

    ``episode_steps[i]`` is the number of env steps taken when episode ``i`` ended; ``status`` is
    ``"running"`` until the run completes (``"finished"``), dies (``"failed"``, with ``error``) or is stopped by
    SIGTERM or Ctrl-C (``"interrupted"``); only a SIGKILL leaves ``"running"``, which the next resume takes up.
    ``metrics`` holds run-level statistics, e.g. ``action_selection_s`` (mean seconds per action of the policy).
    ``nonfinite`` lists the places of the numbers that were NaN or infinite when the file was written (saved as
    ``null``: the file is strict JSON), e.g. ``"episode_returns[3]"`` for an episode a faulty reward spoiled.

    Evaluation episodes (a deterministic policy on a separate env, :meth:`Run.evaluate`) are ``eval_*``:
    ``eval_steps[i]`` is the training env step at which evaluation episode ``i`` was played. ``metric_stream``
    says which stream the paper's metric and the learning curves use: ``"train"`` (the training episodes, as
    MBBL reported its own algorithms) or ``"eval"`` (as rlkit reported SAC and TD3).

    ``phase_seconds`` splits ``wall_clock_s`` by phase of the recipe's loop (``Run.timed``; the names in
    :data:`~torchrl_mbrl.record.timing.PHASES`, plus any a recipe adds), each second counted once; what no phase
    claims (setup, bookkeeping, checkpoints) is the rest. Results written before it existed load with ``{}``.
    ``subphase_seconds`` holds the finer splits a recipe times inside a phase (``"policy_update/imagination"``):
    those seconds are already in their phase's total, so they are never summed with ``phase_seconds``.

    Examples:
        >>> r = RunResults("sac", "Pendulum", 0, total_steps=600, env_steps=600,
        ...                episode_steps=[200, 400, 600], episode_returns=[-10.0, 50.0, 150.0])
        >>> r.final_performance(window=400)   # a short run: episodes ending in its last 300 steps
        100.0
    """

    algorithm: str
    env: str
    seed: int
    config: dict = field(default_factory=dict)
    total_steps: int = 0
    env_steps: int = 0
    episode_steps: list[int] = field(default_factory=list)
    episode_returns: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    eval_steps: list[int] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    eval_lengths: list[int] = field(default_factory=list)
    metric_stream: str = "train"
    wall_clock_s: float = 0.0
    phase_seconds: dict[str, float] = field(default_factory=dict)
    subphase_seconds: dict[str, float] = field(default_factory=dict)
    status: str = "running"
    error: str | None = None
    versions: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    nonfinite: list[str] = field(default_factory=list)
    format: str = RESULTS_FORMAT

    def add_episode(self, step: int, episode_return: float, length: int) -> None:
        self.episode_steps.append(int(step))
        self.episode_returns.append(float(episode_return))
        self.episode_lengths.append(int(length))

    def add_eval_episode(self, step: int, episode_return: float, length: int) -> None:
        self.eval_steps.append(int(step))
        self.eval_returns.append(float(episode_return))
        self.eval_lengths.append(int(length))

    def metric_episodes(self) -> tuple[list[int], list[float]]:
        """``(steps, returns)`` of the stream the metric uses (:attr:`metric_stream`)."""
        if self.metric_stream == "eval":
            return self.eval_steps, self.eval_returns
        return self.episode_steps, self.episode_returns

    def final_performance(self, window: int = 5000) -> float:
        """:func:`final_performance` of this run."""
        return final_performance(self, window)

    def truncate(self, env_steps: int) -> None:
        """Drop the episodes recorded after ``env_steps`` (on resume from a checkpoint)."""
        keep = sum(1 for s in self.episode_steps if s <= env_steps)
        del self.episode_steps[keep:], self.episode_returns[keep:], self.episode_lengths[keep:]
        self.env_steps = env_steps

    def nonfinite_episodes(self) -> list[int]:
        """Indices of the training episodes whose return is NaN or infinite (a fault in the env or the data)."""
        return [i for i, r in enumerate(self.episode_returns) if not math.isfinite(r)]

    def to_json(self) -> str:
        """Strict JSON (no ``NaN`` or ``Infinity`` literals, which strict parsers reject): a non-finite number is
        written as ``null`` and its place listed in ``nonfinite`` (``"episode_returns[3]"``)."""
        data = asdict(self)
        data["nonfinite"] = []
        data = _finite_json(data, "", data["nonfinite"])
        self.nonfinite = data["nonfinite"]  # the object says what its file says
        return json.dumps(data, indent=1, allow_nan=False)

    def save(self, path: str | os.PathLike) -> None:
        """Write as strict JSON (:meth:`to_json`), atomically (a reader never sees a half-written file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(self.to_json())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> RunResults:
        """Read a results file; the returns written as ``null`` (non-finite when saved) come back as NaN."""
        data = read_json(path)
        if data.get("format") != RESULTS_FORMAT:
            raise ValueError(f"{path}: not a {RESULTS_FORMAT} results file (format {data.get('format')!r})")
        for key in ("episode_returns", "eval_returns"):
            if isinstance(data.get(key), list):
                data[key] = [math.nan if r is None else r for r in data[key]]
        try:
            return cls(**data)
        except TypeError as exc:  # missing or unknown fields
            raise DamagedFileError(f"{path} is damaged ({exc}): delete it or restore a copy") from None


def json_safe(value):
    """``value`` as a results file holds it: non-finite floats as None, tuples as lists (to compare a setting with
    its recorded value).

    Examples:
        >>> json_safe({"max_grad_norm": float("inf"), "hidden_sizes": (64, 64)})
        {'max_grad_norm': None, 'hidden_sizes': [64, 64]}
    """
    return _finite_json(value, "", [])


def _finite_json(value, where: str, nonfinite: list[str]):
    """``value`` with every non-finite float replaced by None, each place appended to ``nonfinite``."""
    if isinstance(value, float) and not math.isfinite(value):
        nonfinite.append(where)
        return None
    if isinstance(value, dict):
        return {k: _finite_json(v, f"{where}.{k}" if where else str(k), nonfinite) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v, f"{where}[{i}]", nonfinite) for i, v in enumerate(value)]
    return value


def final_performance(result: RunResults, window: int = 5000) -> float:
    """The paper's metric (``window=5000``): mean return of the episodes that ended in the last ``window``
    env steps (the last episode if none did); NaN for a run with no finished episode. Episodes with a non-finite
    return are left out (NaN if no other episode is left). The episodes are those
    of the run's :attr:`~RunResults.metric_stream` (evaluation episodes count at the step they were played).

    A run shorter than ``2 * window`` steps (``total_steps``, its budget) uses its last half, so the metric
    never reaches back into the first half of a short run; a result without a budget (``total_steps=0``)
    keeps the full window."""
    episode_steps, episode_returns = result.metric_episodes()
    finite = [(s, r) for s, r in zip(episode_steps, episode_returns) if math.isfinite(r)]
    if not finite:
        return float("nan")
    # an episode whose return is non-finite (a faulty reward) is left out; RunResults.nonfinite and the
    # harness's report name it
    episode_steps, episode_returns = (list(v) for v in zip(*finite))
    if result.total_steps > 0:
        window = min(window, max(result.total_steps // 2, 1))
    steps = np.asarray(episode_steps)
    last = max(result.env_steps, int(steps[-1]))
    mask = steps > last - window
    returns = np.asarray(episode_returns)
    return float(returns[mask].mean()) if mask.any() else float(returns[-1])
