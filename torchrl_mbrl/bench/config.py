"""A sweep's settings: parsed from ``key=value`` overrides (and an optional YAML file), validated up front.

Values are YAML, as on a Hydra command line: ``algos=[pets_cem,sac]``, ``seeds=4``,
``total_steps={sac:10000,pets_cem:600}``, ``grid.horizon=[10,20,30]`` (dots nest).
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import re
import sys
import types
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from torchrl_mbrl.envs.tasks import TASK_FORMS, task_problem
from torchrl_mbrl.recipe.footprint import Plan
from torchrl_mbrl.suite import ENV_NAMES

__all__ = [
    "LAUNCHERS", "NOISE_MODES", "RECIPES_DIR_VARIABLE", "SCHEMES", "Recipe", "SweepConfig", "canonical_env",
    "env_folder", "find_recipes", "find_recipes_dir", "load_sweep_config", "parse_overrides",
]

LAUNCHERS = ("local", "ray", "slurm")
RECIPES_DIR_VARIABLE = "TORCHRL_MBRL_RECIPES_DIR"  # where the recipes are, for a harness run outside a checkout's root
NOISE_MODES = ("one_at_a_time", "product")
# The paper's early-termination schemes (appendix): (ET env?, the planning settings each run gets)
SCHEMES: dict[str, tuple[bool, dict[str, Any]]] = {
    # no termination anywhere
    "A": (False, {"termination": "ignore", "reward_observation": "current", "termination_grace": 0}),
    # terminating env; the planner scores each predicted next observation, whose alive bonus is the penalty for
    # terminating (PETS's ET config, POPLIN's gym_fhopper cost: no mask, no extra penalty)
    "B": (True, {"termination": "ignore", "reward_observation": "next", "termination_grace": 0}),
    # terminating env; rewards after a planned termination are zero (MBBL's check_done=1)
    "C": (True, {"termination": "mask", "reward_observation": "current", "termination_grace": 0}),
    # terminating env; planning unaware of it (MBBL's check_done=0: the alive bonus of the current observation)
    "D": (True, {"termination": "ignore", "reward_observation": "current", "termination_grace": 0}),
    # C, plus 100 env steps past the boundary to learn the dynamics there
    "E": (True, {"termination": "mask", "reward_observation": "current", "termination_grace": 100}),
}


@dataclass
class SweepConfig:
    """Everything a sweep runs; see the README's "Benchmark harness" section.

    Axes (their product is the grid): ``algos`` x ``envs`` x seeds x noise x ``schemes`` x ``grid``.

    Args:
        name: the sweep's name: its folder under ``out`` and its wandb group.
        algos: recipe names (folders of ``recipes_dir``).
        envs: env strings, any that :func:`torchrl_mbrl.envs.get_task` accepts (:data:`~torchrl_mbrl.envs.TASK_FORMS`):
            suite names, ``gym:<id>``, ``dmc:<domain>-<task>`` (``dmc/`` is an alias, recorded as ``dmc:``) or a
            registered name; with ``schemes``, the base names of the suite's -ET envs (``Hopper`` for
            Hopper/Hopper-ET).
        seeds: a count ``n`` (seeds 0..n-1) or a list of seeds.
        total_steps: env steps per run: one number, ``{algo: steps}``, or per env ``{algo: {env: steps}}``.
        obs_noise / action_noise: noise levels (sigma_o, sigma_a). ``noise_mode="one_at_a_time"`` (the paper's
            study) runs the clean env plus each level alone; ``"product"`` every (obs, action) pair.
        schemes: early-termination schemes (``A``-``E``, :data:`SCHEMES`), for recipes with a ``termination`` option.
        grid: hyper-parameter axis ``{key: [values]}`` (product over keys), applied to the recipes that have the key.
        overrides: fixed settings ``{algo: {key: value}}`` (``all`` applies to every recipe), not part of the grid.
        out: the folder holding every sweep (``out/name/...``).
        launcher: ``local`` (process pool), ``ray`` (Ray core; ``address`` of a cluster or a fresh local
            instance), or ``slurm`` (submitit; ``slurm`` holds its executor parameters).
        jobs: runs at a time (local; 0: cores // threads); also the CPUs of a fresh local Ray instance.
        threads: CPU threads per run.
        retry_failed: run failed runs again (they resume from their checkpoints).
        logger / wandb_project / wandb_mode: the recipes' logger (CSV always with ``csv``; ``wandb`` for one
            wandb group per sweep).
        window: env steps of the final-performance window (the paper's 5000).
        recipes_dir: where the recipes live (default: ``$TORCHRL_MBRL_RECIPES_DIR``, else ``./recipes``).
        dry_run: print the grid and stop.
    """

    name: str = "sweep"
    algos: list[str] = field(default_factory=lambda: ["pets_cem"])
    envs: list[str] = field(default_factory=lambda: ["CartPole"])
    seeds: int | list[int] = 1
    total_steps: int | dict[str, int | dict[str, int]] = 200_000
    obs_noise: list[float] = field(default_factory=list)
    action_noise: list[float] = field(default_factory=list)
    noise_mode: str = "one_at_a_time"
    schemes: list[str] = field(default_factory=list)
    grid: dict[str, list] = field(default_factory=dict)
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    out: str = "runs/bench"
    launcher: str = "local"
    jobs: int = 0
    threads: int = 1
    address: str | None = None
    slurm: dict[str, Any] = field(default_factory=dict)
    retry_failed: bool = True
    logger: str = "csv"
    wandb_project: str = "torchrl_mbrl"
    wandb_mode: str = "offline"
    window: int = 5000
    recipes_dir: str | None = None
    dry_run: bool = False

    # ---- derived --------------------------------------------------------------------------------------------
    @property
    def sweep_dir(self) -> Path:
        return Path(self.out) / self.name

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)

    def steps_for(self, algo: str, env: str | None = None) -> int:
        """The budget of ``algo``'s runs on ``env`` (a sweep env, before a scheme picks X or X-ET)."""
        budget = self.total_steps[algo] if isinstance(self.total_steps, dict) else self.total_steps
        return budget[canonical_env(env)] if isinstance(budget, dict) else budget

    @property
    def parallel_jobs(self) -> int:
        return self.jobs or max(1, (os.cpu_count() or 1) // self.threads)

    def recipe_names(self) -> list[str]:
        return sorted(find_recipes(self.recipes_dir))

    def recipe(self, algo: str) -> Recipe:
        return find_recipes(self.recipes_dir)[algo]

    def recipe_defaults(self, algo: str) -> dict[str, Any]:
        return self.recipe(algo).defaults()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    # ---- checks ---------------------------------------------------------------------------------------------
    def validate(self) -> SweepConfig:
        """Check every value (raising ``ValueError`` naming it and the valid choices) and fill ``recipes_dir``."""
        self.recipes_dir = str(find_recipes_dir(self.recipes_dir))
        recipes = self.recipe_names()
        for name, values in (("algos", self.algos), ("envs", self.envs), ("schemes", self.schemes)):
            if not isinstance(values, list) or (name != "schemes" and not values):
                raise ValueError(f"{name} must be a non-empty list, got {values!r}")
        for algo in self.algos:
            if algo not in recipes:
                raise ValueError(f"unknown algorithm {algo!r}; valid (recipes in {self.recipes_dir}): {', '.join(recipes)}")
        self._check_envs()
        seeds = self.seed_list if _is_int(self.seeds) or isinstance(self.seeds, list) else None
        if not seeds or not all(_is_int(s) and s >= 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be a count >= 1 or a list of distinct seeds >= 0, got {self.seeds!r}")
        if not isinstance(self.total_steps, (int, dict)) or isinstance(self.total_steps, bool):
            raise ValueError(f"total_steps must be an integer or a mapping {{algo: steps}} (quote it in a shell: "
                             f"'total_steps={{sac:10000,pets_cem:600}}'), got {self.total_steps!r}")
        steps = self.total_steps if isinstance(self.total_steps, dict) else {a: self.total_steps for a in self.algos}
        missing = [a for a in self.algos if a not in steps]
        if missing:
            raise ValueError(f"total_steps has no budget for {', '.join(missing)}")
        for algo, budget in steps.items():  # one budget, or one per env {env: steps}
            if isinstance(budget, dict):
                budget = steps[algo] = {canonical_env(str(e)): n for e, n in budget.items()}
                lacking = [e for e in self.envs if e not in budget] if algo in self.algos else []
                if lacking:
                    raise ValueError(f"total_steps.{algo} has no budget for {', '.join(lacking)}")
        bad = {a: s for a, s in steps.items()
               if not (_is_int(s) and s >= 1) and not (isinstance(s, dict) and all(_is_int(n) and n >= 1 for n in s.values()))}
        if bad:
            raise ValueError(f"total_steps must be integers >= 1 (per recipe, or per recipe and env), got {bad}")
        for label, levels in (("obs_noise", self.obs_noise), ("action_noise", self.action_noise)):
            if not isinstance(levels, list) or not all(_is_number(x) and 0 <= x < float("inf") for x in levels):
                raise ValueError(f"{label} must be a list of noise levels >= 0, got {levels!r}")
        for key in ("retry_failed", "dry_run"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"{key} must be true or false, got {getattr(self, key)!r}")
        self._check_choice("noise_mode", self.noise_mode, NOISE_MODES)
        self._check_choice("launcher", self.launcher, LAUNCHERS)
        self._check_choice("logger", self.logger, ("csv", "wandb", "none"))
        for scheme in self.schemes:
            self._check_choice("scheme", scheme, tuple(SCHEMES))
        for key, value in (("jobs", self.jobs), ("threads", self.threads), ("window", self.window)):
            if not _is_int(value) or value < (0 if key == "jobs" else 1):
                raise ValueError(f"{key} must be an integer >= {0 if key == 'jobs' else 1}, got {value!r}")
        self._check_recipe_keys()
        return self

    def _check_envs(self) -> None:
        """Every env string names a task (or, with ``schemes``, a suite env with an -ET pair), the ``dmc/`` alias
        is written ``dmc:``, and no two envs share a run folder."""
        self.envs = [canonical_env(env) if isinstance(env, str) else env for env in self.envs]
        for env in self.envs:
            if not isinstance(env, str):
                raise ValueError(f"envs holds {env!r}, not an env string; valid: {TASK_FORMS}")
            if self.schemes:  # the schemes pair an env with its -ET twin: only the suite has such pairs
                if env not in ENV_NAMES and f"{env}-ET" not in ENV_NAMES:
                    raise ValueError(f"env {env!r} with schemes {self.schemes}: early-termination schemes exist only "
                                     f"for the suite's envs with an -ET pair "
                                     f"({', '.join(n.removesuffix('-ET') for n in ENV_NAMES if n.endswith('-ET'))}); "
                                     f"run it in a sweep without schemes")
                continue
            problem = task_problem(env)
            if problem is not None:
                raise ValueError(problem if env in problem else f"env {env!r}: {problem}")
        folders: dict[str, str] = {}
        for env in self.envs:
            other = folders.setdefault(env_folder(env), env)
            if other != env:
                raise ValueError(f"envs {other!r} and {env!r} would share the run folder {env_folder(env)!r}; "
                                 f"keep one of them (or register the other under another name)")

    @staticmethod
    def _check_choice(label: str, value: Any, valid: tuple[str, ...]) -> None:
        if value not in valid:
            raise ValueError(f"unknown {label} {value!r}; valid: {', '.join(valid)}")

    def _check_recipe_keys(self) -> None:
        defaults = {algo: self.recipe_defaults(algo) for algo in self.algos}
        if not isinstance(self.grid, dict) or not all(isinstance(v, list) and v for v in self.grid.values()):
            raise ValueError(f"grid must map keys to non-empty lists of values, got {self.grid!r}")
        for key in self.grid:
            if not any(key in d for d in defaults.values()):
                raise ValueError(f"grid key {key!r} is a setting of none of {', '.join(self.algos)}")
        if self.schemes:
            lacking = [a for a, d in defaults.items() if not {"termination", "reward_observation"} <= set(d)]
            if lacking:
                raise ValueError(f"schemes need recipes with a termination option; {', '.join(lacking)} have none")
            for env in self.envs:
                base = env.removesuffix("-ET")
                if f"{base}-ET" not in ENV_NAMES or ("A" in self.schemes and base not in ENV_NAMES):
                    raise ValueError(f"env {env!r} has no early-termination pair for schemes {self.schemes}; "
                                     f"valid: {', '.join(n.removesuffix('-ET') for n in ENV_NAMES if n.endswith('-ET'))}")
        if not isinstance(self.overrides, dict):
            raise ValueError(f"overrides must map algorithms (or 'all') to settings, got {self.overrides!r}")
        recipes = self.recipe_names()
        for algo, settings in self.overrides.items():
            # a sweep file may hold settings for recipes a command line leaves out of algos; typos are errors
            if algo != "all" and algo not in recipes:
                raise ValueError(f"overrides for unknown recipe {algo!r}; valid: all, {', '.join(recipes)}")
            if not isinstance(settings or {}, dict):
                raise ValueError(f"overrides.{algo} must map settings to values, got {settings!r}")
            for key in settings or {}:
                for target in (self.algos if algo == "all" else [algo]):
                    if target not in defaults:
                        defaults[target] = self.recipe_defaults(target)
                    if key not in defaults[target]:
                        raise ValueError(f"{target} has no setting {key!r} (overrides.{algo}); "
                                         f"valid: {', '.join(k for k in defaults[target] if k != 'hydra')}")


def canonical_env(env: str) -> str:
    """An env string as the sweep records it: ``dmc/<domain>-<task>`` (the alias) becomes ``dmc:<domain>-<task>``;
    every other form is kept as written.

    Examples:
        >>> canonical_env("dmc/cartpole-swingup"), canonical_env("gym:Pendulum-v1"), canonical_env("Hopper")
        ('dmc:cartpole-swingup', 'gym:Pendulum-v1', 'Hopper')
    """
    return f"dmc:{env[len('dmc/'):]}" if env.startswith("dmc/") else env


def env_folder(env: str) -> str:
    """The folder (and file-name part) of an env's runs, curves and report rows: a suite name is kept as it is (the
    folders of committed results), every other character than a letter, digit, ``_``, ``.``, ``+`` or ``-``
    becomes ``-`` (``gym:Pendulum-v1`` -> ``gym-Pendulum-v1``), and a leading ``.`` becomes ``_``.

    Examples:
        >>> env_folder("Hopper-ET"), env_folder("gym:Pendulum-v1"), env_folder("dmc:cartpole-swingup")
        ('Hopper-ET', 'gym-Pendulum-v1', 'dmc-cartpole-swingup')
    """
    folder = re.sub(r"[^\w.+-]", "-", env)
    return "_" + folder[1:] if folder.startswith(".") else folder


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)  # true is an int to Python, not a seed count


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Recipe:
    """One algorithm's entry point and config: ``recipes/<folder>/<folder>.py`` with either ``config.yaml``
    (a folder of one algorithm, named after it) or one ``<algo>.yaml`` per algorithm of a family (e.g.
    ``recipes/shooting/pets_cem.yaml``, run with ``--config-name pets_cem``).

    The script declares, beside its ``train``, what the harness needs to know of it: ``DISPLAY_NAME``,
    ``PAPER_KEY`` (each a value, or for a family a dict algorithm -> value) and ``schedule(cfg, total_steps)``
    (:mod:`torchrl_mbrl.recipe.footprint`), read by :attr:`display_name`, :attr:`paper_key` and :meth:`plan`."""

    name: str
    script: Path
    config: Path

    @property
    def config_name(self) -> str:
        """The ``--config-name`` to pass, or ``""`` for a folder's single ``config.yaml``."""
        return "" if self.config.name == "config.yaml" else self.config.stem

    def defaults(self) -> dict[str, Any]:
        return yaml.safe_load(self.config.read_text())

    @property
    def display_name(self) -> str:
        """The algorithm's name in tables and plots: the recipe's ``DISPLAY_NAME``."""
        return self._declared("DISPLAY_NAME", str, "a str")

    @property
    def paper_key(self) -> str | None:
        """The algorithm's key in the paper's tables (``paper_results.json``): the recipe's ``PAPER_KEY``; None
        where the paper has no row for it."""
        return self._declared("PAPER_KEY", (str, type(None)), "a str or None")

    def plan(self, cfg: Any, total_steps: int) -> Plan:
        """The recipe's ``schedule(cfg, total_steps)``: the batches and per-batch work of a run of ``total_steps``
        env steps at the settings ``cfg`` (what :meth:`settings` returns)."""
        schedule = getattr(self.module(), "schedule", None)
        if not callable(schedule):
            raise ValueError(f"{self.script} has no schedule(cfg, total_steps) -> Plan beside its train")
        return schedule(cfg, total_steps)

    def _declared(self, name: str, kind: type | tuple[type, ...], expected: str) -> Any:
        """The module-level ``name`` of the recipe: a value, or for a family of variants a dict variant -> value."""
        module = self.module()
        if not hasattr(module, name):
            raise ValueError(f"{self.script} declares no {name} (a value, or a dict variant -> value) beside its train")
        value = getattr(module, name)
        if isinstance(value, dict):
            if self.name not in value:
                raise ValueError(f"{self.script}: {name} has no entry for the variant {self.name!r}; "
                                 f"it has {', '.join(map(repr, value))}")
            value = value[self.name]
        if not isinstance(value, kind):
            raise ValueError(f"{self.script}: {name} of {self.name!r} is {value!r}; expected {expected}")
        return value

    def module(self) -> types.ModuleType:
        """The recipe script imported as a module (once per process): its ``configure`` and ``train``."""
        name = f"recipe_{self.script.stem}_{hashlib.sha1(str(self.script.resolve()).encode()).hexdigest()[:8]}"
        if name not in sys.modules:
            spec = importlib.util.spec_from_file_location(name, self.script)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module  # before executing it: its dataclasses look themselves up there
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
        return sys.modules[name]

    def settings(self, overrides: list[str]) -> Any:
        """The settings the recipe's command line ``overrides`` would run with: Hydra's composition, then the
        recipe's ``configure`` (per-env defaults, validation).

        Raises:
            ValueError: an override Hydra refuses (an unknown key, bad syntax), or the recipe's
                :class:`~torchrl_mbrl.recipe.ConfigError` naming every bad key.
        """
        from hydra import compose, initialize_config_dir
        from hydra.errors import HydraException

        try:
            with initialize_config_dir(config_dir=str(self.config.parent), version_base=None):
                cfg = compose(config_name=self.config.stem, overrides=list(overrides))
        except HydraException as exc:
            raise ValueError(f"{self.name}: {exc}") from None
        configure = getattr(self.module(), "configure", None)
        if configure is None:
            raise ValueError(f"{self.script} has no configure(cfg, command_line) to validate its settings")
        return configure(cfg, list(overrides))


def find_recipes(path: str | os.PathLike | None = None) -> dict[str, Recipe]:
    """Every recipe of the recipes folder (:func:`find_recipes_dir`), by algorithm name."""
    recipes: dict[str, Recipe] = {}
    for folder in sorted(p for p in find_recipes_dir(path).iterdir() if p.is_dir()):
        script = folder / f"{folder.name}.py"
        if not script.exists():
            continue
        if (folder / "config.yaml").exists():
            recipes[folder.name] = Recipe(folder.name, script, folder / "config.yaml")
            continue
        for config in sorted(folder.glob("*.yaml")):
            if config.name != "env_overrides.yaml":
                recipes[config.stem] = Recipe(config.stem, script, config)
    return recipes


def find_recipes_dir(path: str | os.PathLike | None = None) -> Path:
    """The recipes folder: ``path`` (a sweep's ``recipes_dir``), else ``$TORCHRL_MBRL_RECIPES_DIR``, else
    ``./recipes`` (a checkout's root), else the ``recipes/`` of the checkout this package is installed from in
    editable mode (``pip install -e``, as the README installs it)."""
    if path:
        candidates = [(Path(path), "recipes_dir")]
    elif os.environ.get(RECIPES_DIR_VARIABLE):
        candidates = [(Path(os.environ[RECIPES_DIR_VARIABLE]), f"${RECIPES_DIR_VARIABLE}")]
    else:
        candidates = [(Path.cwd() / "recipes", "the working directory")]
        checkout = editable_checkout()
        if checkout is not None:
            candidates.append((checkout / "recipes", "the editable install's checkout"))
    for candidate, _ in candidates:
        if candidate.is_dir():
            return candidate.resolve()
    tried = ", ".join(f"{candidate} (from {source})" for candidate, source in candidates)
    raise ValueError(f"no recipes folder at {tried}: pass recipes_dir=<folder> to the sweep, or set "
                     f"{RECIPES_DIR_VARIABLE}=<folder>, or run from the repository's root")


def editable_checkout() -> Path | None:
    """The source folder of an editable install of this package (pip's ``direct_url.json``); None otherwise."""
    for distribution in importlib.metadata.distributions(name="torchrl_mbrl"):  # an egg-info in the source
        text = distribution.read_text("direct_url.json")                         # folder may come first
        info = json.loads(text) if text else {}
        url = urllib.parse.urlparse(info.get("url", ""))
        if info.get("dir_info", {}).get("editable") and url.scheme == "file":
            return Path(urllib.parse.unquote(url.path))
    return None


def parse_overrides(overrides: list[str]) -> dict[str, Any]:
    """``["a=1", "grid.horizon=[10,20]"]`` -> ``{"a": 1, "grid": {"horizon": [10, 20]}}`` (values parsed as YAML)."""
    result: dict[str, Any] = {}
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"expected key=value, got {item!r}")
        if text.startswith("{"):  # Hydra's dict syntax {a:1,b:2}: YAML needs a space after each colon, but for
            # the colon of an env string's prefix (a budget per env: {pets_cem:{gym:Pendulum-v1:2000}})
            text = re.sub(r"(?<=[\w\-])(?<!(?<![\w\-])gym)(?<!(?<![\w\-])dmc):(?=\S)", ": ", text)
        value = yaml.safe_load(text) if text else None
        *parents, leaf = key.split(".")
        node = result
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"{item!r}: {part} is not a mapping")
        node[leaf] = value
    return result


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def load_sweep_config(overrides: list[str]) -> SweepConfig:
    """A validated :class:`SweepConfig` from command-line overrides; ``config=file.yaml`` loads a base file."""
    values = parse_overrides(overrides)
    path = values.pop("config", None)
    if path:
        values = _merge(yaml.safe_load(Path(path).read_text()) or {}, values)
    valid = [f.name for f in dataclasses.fields(SweepConfig)]
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise ValueError(f"unknown sweep setting(s) {', '.join(unknown)}; valid: {', '.join(valid)}")
    return SweepConfig(**values).validate()
