"""A sweep's grid: one :class:`Job` per algorithm x env x seed x noise x scheme x hyper-parameter point."""
from __future__ import annotations

import importlib.util
import itertools
import json
import os
import re
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from torchrl_mbrl.bench.config import SCHEMES, SweepConfig, env_folder
from torchrl_mbrl.envs.tasks import ENV_MODULES_VARIABLE
from torchrl_mbrl.recipe import ConfigError, host_checks

__all__ = ["Job", "check_job_settings", "expand_grid", "job_environment", "resolve_job_configs", "variant_name"]


def _format(value: Any) -> str:
    return f"[{','.join(map(_format, value))}]" if isinstance(value, (list, tuple)) else str(value)


def variant_name(axes: dict[str, Any]) -> str:
    """The folder of a grid point: ``"base"`` or ``"obs_noise=0.1,horizon=20"`` (axes in sweep order)."""
    return ",".join(f"{k}={_format(v)}" for k, v in axes.items()) or "base"


@dataclass
class Job:
    """One run of the grid.

    ``axes`` are the grid coordinates besides algorithm, env and seed (they name the run's folder);
    ``settings`` every override the recipe gets (axes translated to recipe keys, plus the sweep's fixed
    ``overrides``). ``env`` is the env the recipe runs (an early-termination scheme picks X or X-ET).
    ``config`` is the recipe's whole resolved config for this job (what its ``results.json`` will record),
    filled by :func:`resolve_job_configs`; a run that recorded other values is stale (``jobs.stale_settings``).
    ``environ`` holds the variables the recipe's process gets beside the worker's own
    (:func:`job_environment`: the user's env registrations), whichever launcher runs it.
    """

    algo: str
    env: str
    seed: int
    total_steps: int
    run_dir: str
    axes: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    recipe: str = ""
    config_name: str = ""  # the recipe's --config-name (a family's variant), if any
    threads: int = 1
    logger: str = "csv"
    wandb_project: str = "torchrl_mbrl"
    wandb_mode: str = "offline"
    wandb_group: str = ""
    config: dict[str, Any] = field(default_factory=dict)
    environ: dict[str, str] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """The run's folder in its sweep: ``<algo>/<env folder>/<variant>/seed<k>`` (``config.env_folder``:
        ``gym:Pendulum-v1`` runs in ``gym-Pendulum-v1``)."""
        return str(Path(self.algo) / env_folder(self.env) / variant_name(self.axes) / f"seed{self.seed}")

    def overrides(self) -> list[str]:
        """The recipe's Hydra overrides; always ``resume=true``, so a rerun continues."""
        args = {
            "env": self.env, "seed": self.seed, "total_steps": self.total_steps, "run_dir": self.run_dir,
            "resume": "true", "progress": "false", "logger": self.logger,
            **({"wandb_group": self.wandb_group, "wandb_project": self.wandb_project, "wandb_mode": self.wandb_mode}
               if self.logger == "wandb" else {}),
            **self.settings,
        }
        return [f"{k}={_hydra_value(v)}" for k, v in args.items()]

    def command(self) -> list[str]:
        """The recipe's command line: this Python, the script, its ``--config-name`` and :meth:`overrides`."""
        config = [f"--config-name={self.config_name}"] if self.config_name else []
        return [sys.executable, self.recipe, *config, *self.overrides()]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _hydra_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, str) and not re.fullmatch(r"[\w./:+-]*", value):
        # e.g. a run_dir with "=" and "," (variant folders): quoted, Hydra reads it as one string
        return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"
    return _format(value)


def _noise_points(config: SweepConfig) -> list[dict[str, float]]:
    if not config.obs_noise and not config.action_noise:
        return [{}]
    if config.noise_mode == "product":
        return [{"obs_noise": o, "action_noise": a} for o in config.obs_noise or [0.0] for a in config.action_noise or [0.0]]
    # the paper's study: the clean env, then each level alone
    return [{}] + [{"obs_noise": o} for o in config.obs_noise] + [{"action_noise": a} for a in config.action_noise]


def job_environment(environ: dict[str, str] | None = None) -> dict[str, str]:
    """What a job's process needs of this (the driver's) environment to see the user's registered envs:
    ``TORCHRL_MBRL_ENVS`` and a ``PYTHONPATH`` that finds each module it names where this process finds it (a
    recipe's process starts in its script's folder, and a Ray or Slurm worker has an environment of its own).
    ``{}`` when the variable is not set.

    Examples:
        >>> job_environment({})
        {}
        >>> job_environment({"TORCHRL_MBRL_ENVS": "json", "PYTHONPATH": "/opt/lib"})["PYTHONPATH"].endswith("/opt/lib")
        True
    """
    environ = os.environ if environ is None else environ
    modules = [m.strip() for m in environ.get(ENV_MODULES_VARIABLE, "").split(",") if m.strip()]
    if not modules:
        return {}
    folders = []
    for module in modules:
        try:
            spec = importlib.util.find_spec(module.split(".")[0])
        except (ImportError, ValueError):  # get_task names the module that fails to import, in the job's log
            spec = None
        origin = spec.origin if spec is not None and spec.origin not in (None, "built-in", "frozen") else None
        if origin is not None:  # the folder holding the module (or its top-level package's folder)
            top = Path(origin).resolve().parent
            folders.append(str(top.parent if Path(origin).name == "__init__.py" else top))
    paths = list(dict.fromkeys([*folders, *filter(None, environ.get("PYTHONPATH", "").split(os.pathsep))]))
    return {ENV_MODULES_VARIABLE: ",".join(modules), **({"PYTHONPATH": os.pathsep.join(paths)} if paths else {})}


def expand_grid(config: SweepConfig) -> list[Job]:
    """Every job of a validated sweep, in a stable order (algorithm, env, variant, seed)."""
    jobs: dict[str, Job] = {}
    environ = job_environment()
    for algo in config.algos:
        recipe = config.recipe(algo)
        defaults = recipe.defaults()
        fixed = {**(config.overrides.get("all") or {}), **(config.overrides.get(algo) or {})}
        grid_keys = [k for k in config.grid if k in defaults]  # a recipe without a grid key runs once for it
        grid_points = [dict(zip(grid_keys, values)) for values in itertools.product(*(config.grid[k] for k in grid_keys))]
        for env in config.envs:
            for noise, scheme, point in itertools.product(_noise_points(config), config.schemes or [None], grid_points):
                axes: dict[str, Any] = {**noise}
                settings: dict[str, Any] = {**fixed, **noise}
                run_env = env
                if scheme is not None:
                    terminating, planning = SCHEMES[scheme]
                    base = env.removesuffix("-ET")
                    run_env = f"{base}-ET" if terminating else base
                    axes["scheme"] = scheme
                    settings.update(planning)
                axes.update(point)
                settings.update(point)
                for seed in config.seed_list:
                    job = Job(
                        algo=algo, env=run_env, seed=seed, total_steps=config.steps_for(algo, env), run_dir="",
                        axes=axes, settings=settings, recipe=str(recipe.script), config_name=recipe.config_name,
                        threads=config.threads, logger=config.logger, wandb_project=config.wandb_project,
                        wandb_mode=config.wandb_mode, wandb_group=config.name, environ=environ,
                    )
                    job.run_dir = str((config.sweep_dir / job.key).resolve())
                    jobs.setdefault(job.key, job)  # e.g. schemes A of Hopper and Hopper-ET are one run
    return list(jobs.values())


def resolve_job_configs(config: SweepConfig, jobs: list[Job]) -> dict[tuple[str, str], list[str]]:
    """Fill each job's :attr:`Job.config` with the settings its recipe resolves from its overrides (Hydra's
    composition, then the recipe's ``configure``: per-env defaults, validation), as its ``results.json`` will
    record them; a job whose settings the recipe refuses keeps ``{}``.

    Seeds and run folders aside, jobs that share a recipe, env and settings are resolved once.

    Returns:
        ``{(algo, problem): [runs]}``: every bad setting, with the runs (``env/variant``) it concerns.
    """
    problems: dict[tuple[str, str], list[str]] = {}
    resolved: dict[tuple, dict[str, Any]] = {}
    for job in jobs:
        signature = (job.algo, job.env, tuple(sorted((k, repr(v)) for k, v in job.settings.items())), job.total_steps)
        if signature not in resolved:
            resolved[signature] = {}
            try:
                settings = config.recipe(job.algo).settings(job.overrides())
            except ConfigError as exc:
                for problem in exc.problems:
                    problems.setdefault((job.algo, problem), []).append(f"{job.env}/{variant_name(job.axes)}")
            else:
                values = settings.to_dict() if hasattr(settings, "to_dict") else dict(settings)
                # as the results file will hold them: lists, not tuples
                resolved[signature] = json.loads(json.dumps(values, default=str))
        if resolved[signature]:  # the same for every job of the signature but for its seed and folder
            job.config = {**resolved[signature], "seed": job.seed, "run_dir": job.run_dir}
    return problems


def check_job_settings(config: SweepConfig, jobs: list[Job]) -> None:
    """Validate every job's settings with its recipe's own schema (its ``configure``), before anything runs, and
    fill each job's :attr:`Job.config` (:func:`resolve_job_configs`).

    Raises:
        ValueError: one line per bad setting, with the runs it concerns.
    """
    # a cluster's workers are other machines: what this host has (a GPU, its memory) says nothing about them
    with host_checks(config.launcher == "local"):
        problems = resolve_job_configs(config, jobs)
    if problems:
        lines = [f"{algo}: {problem} (runs {', '.join(runs)})" for (algo, problem), runs in problems.items()]
        raise ValueError(f"{len(lines)} invalid recipe setting(s) in this sweep; nothing was run:\n  " + "\n  ".join(lines))
