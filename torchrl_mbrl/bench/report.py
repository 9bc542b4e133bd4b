"""``bench report``: the paper's tables and learning curves from a sweep folder, ours beside the published values.

Writes, under ``<sweep>/report/`` (or ``out=``):

    report.md                 every table below, with the runs' status
    overview.md / .csv        ours (mean ± std, seeds, budget) beside the paper's Table 1, algorithms x envs: the
                              one table of results a reader needs, with the command that regenerates it
    table1.md / .csv          final performance, algorithms x envs (the paper's Table 1)
    noise.md / .csv           noisy envs (sigma_o, sigma_a), per env
    hyperparameters.md / .csv the hyper-parameter grid (e.g. planning horizon x population)
    termination.md / .csv     the early-termination schemes A-E
    wall_clock.md / .csv      hours per run and the real-time test; where the runs timed their phases, the
                              seconds per 1,000 env steps of each phase (wall_clock_phases.csv)
    curves/<env>.png          learning curves of the algorithms, mean over seeds, shaded between the seeds' min and
                              max, the paper's value a dashed line; a log x-axis where budgets differ over 10x
    curves/<algo>_<env>_variants.png   the same for the variants (noise, scheme, grid point) of one algorithm
    curves/<algo>/<env>/<variant>.csv   per-seed curves: step,return,seed

``<env>`` in a file name is the env's folder name (``config.env_folder``: ``gym-Pendulum-v1`` for
``gym:Pendulum-v1``). The suite's envs come in the paper's order, then the others in their sweep's order; a cell
without a paper value shows ours alone. ``baselines=`` (``benchmarks/random_baseline.py``'s ``random.csv``) adds
a random policy's row to the overview.

The CSVs hold plain numbers (``4000``, not ``4,000``); only the Markdown is formatted. Several sweep folders
(``dir=[a,b]``) are reported together, each run named by its folder; ``tables=[overview]`` writes only the
tables named.

A table is written only when the sweep has runs for it. Every number is computed from the runs'
``results.json``; the published ones come from ``paper_results.json`` (transcribed from the paper).

No run is left out unseen. ``report.md`` names, by run folder:
- stale runs (left out of the tables): a run whose recorded settings differ from the sweep's (``grid.json`` of
  its last ``bench run``), and the runs ``bench run`` moved aside to ``<run>.stale-<n>/``, with each differing key
  and both values;
- runs with non-finite episode returns (each episode's index and env step): their metric is the mean of their
  finite episodes, and a table cell says how many of its seeds have any; a seed with no finite episode has no
  metric, is counted in the cell's seeds and named, and the mean is over the others;
- rows whose runs differ in a setting (mixed in one mean), beside the settings the runs share.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np

from torchrl_mbrl.bench.config import SCHEMES, Recipe, env_folder, find_recipes, find_recipes_dir
from torchrl_mbrl.bench.grid import Job, variant_name
from torchrl_mbrl.bench.jobs import JOB_FILE, STALE_DIR, STALE_FILE, describe_settings, error_line, stale_settings
from torchrl_mbrl.bench.metrics import (
    action_seconds, env_dt, final_performance, finite_episodes, learning_curve, mean_std, nonfinite_episodes, real_time,
)
from torchrl_mbrl.extras import require
from torchrl_mbrl.record import RunResults
from torchrl_mbrl.record.results import DamagedFileError, read_json
from torchrl_mbrl.record.run import RESUMABLE_CHANGES
from torchrl_mbrl.record.timing import PHASES
from torchrl_mbrl.suite import ENV_NAMES

__all__ = ["TABLES", "RunRecord", "collect_runs", "display_name", "paper_key", "paper_results", "paper_value",
           "write_curves", "write_report"]

log = logging.getLogger(__name__)
NOISE_KEYS = ("obs_noise", "action_noise")
#: settings that differ from run to run of one row by design (or do not change results): never "mixed settings"
PER_RUN = {"seed", *RESUMABLE_CHANGES} - {"total_steps"}


def _recipes_folder() -> Path | None:
    """The recipes folder (:func:`~torchrl_mbrl.bench.config.find_recipes_dir`); None outside a checkout."""
    try:
        return find_recipes_dir()
    except ValueError:
        return None


@cache
def _recipes_in(folder: Path) -> dict[str, Recipe]:
    return find_recipes(folder)


def _recipes() -> dict[str, Recipe]:
    """The checkout's recipes, which declare each algorithm's names; none where the report runs outside one."""
    folder = _recipes_folder()
    return {} if folder is None else _recipes_in(folder)


@cache
def _names(folder: Path | None, algo: str) -> tuple[str, str | None]:
    """``algo``'s display name and paper key, as its recipe in ``folder`` declares them; where none does, the
    name upper-cased (``PETS-CEM`` for ``pets_cem``) and the name itself."""
    recipe = None if folder is None else _recipes_in(folder).get(algo)

    def declared(name: str, fallback: Any) -> Any:
        try:
            return fallback if recipe is None else getattr(recipe, name)
        except Exception as error:  # noqa: BLE001 - a report reads results; a recipe that fails to import
            # here (a missing simulator, a declaration it lacks) costs only its name
            log.warning("%s: the recipe's %s could not be read (%s); using %r", algo, name, error, fallback)
            return fallback

    return declared("display_name", algo.upper().replace("_", "-")), declared("paper_key", algo)


def display_name(algo: str) -> str:
    """The algorithm's name in tables and plots: its recipe's ``DISPLAY_NAME``."""
    return _names(_recipes_folder(), algo)[0]


def paper_key(algo: str) -> str | None:
    """The algorithm's key in ``paper_results.json``: its recipe's ``PAPER_KEY`` (None: the paper has no row for
    it)."""
    return _names(_recipes_folder(), algo)[1]


@cache
def paper_results() -> dict[str, Any]:
    """The paper's numbers (Table 1, wall-clock, noise and early-termination tables) as shipped data."""
    return json.loads(resources.files("torchrl_mbrl.bench").joinpath("paper_results.json").read_text())


#: the budget (env steps) of the paper's Table 1, its noise and early-termination tables
PAPER_STEPS = 200_000
#: budgets further apart than this share a log x-axis in one figure (a 400-step run on a linear axis of 200,000
#: steps is a few pixels at its left edge)
LOG_X_RATIO = 10


def paper_value(algo: str, env: str, axes: dict[str, Any] | None = None) -> list[float] | None:
    """The paper's ``[mean, std]`` for a run of ``algo`` on ``env`` with ``axes`` (its study variant): Table 1 for
    the base variant, the noise table for one noise level, the early-termination table for a scheme; None where
    the paper has none (or reports N. A.)."""
    paper, axes = paper_results(), axes or {}
    if not axes:
        return paper["table1"].get(paper_key(algo), {}).get(env)
    if len(axes) == 1 and set(axes) <= set(NOISE_KEYS):
        return paper["noise"].get(paper_key(algo), {}).get(env, {}).get(variant_name(axes))
    if set(axes) == {"scheme"}:
        return paper["termination"].get(paper_key(algo), {}).get(env.removesuffix("-ET"), {}).get(axes["scheme"])
    return None


@dataclass
class RunRecord:
    """One run found in a sweep folder."""

    algo: str
    env: str
    seed: int
    axes: dict[str, Any]
    status: str
    results: RunResults | None
    error: str | None = None
    run_dir: Path = field(default_factory=Path)
    key: str = ""  # the run folder, relative to the sweep folder: what the report names it by
    stale: dict[str, tuple[Any, Any]] | None = None  # a stale run: {setting: (recorded, the sweep's)}
    moved_from: str | None = None  # a stale run bench run moved aside: the folder (key) it was in
    sweep: str = ""  # the sweep folder it was found in, as given to the report
    env_rank: int = sys.maxsize  # where its env first comes in its sweep's grid (the report's order of other envs)

    @property
    def in_tables(self) -> bool:
        """A finished run of the sweep's current settings."""
        return self.status == "finished"

    @property
    def variant(self) -> str:
        return variant_name(self.axes)

    @property
    def base_env(self) -> str:
        return self.env.removesuffix("-ET") if "scheme" in self.axes else self.env


def _sweep_grid(sweep_dir: Path) -> dict[str, dict[str, Any]]:
    """The jobs of the sweep's last ``bench run`` (its ``grid.json``) by run folder: what each run should have
    recorded. ``{}`` without one (loose runs) or for an unreadable one."""
    path = sweep_dir / "grid.json"
    try:
        jobs = json.loads(path.read_text()) if path.exists() else []
        return {Job(**job).key: job for job in jobs}
    except (ValueError, TypeError):  # damaged, or written by another version: no settings to compare against
        return {}


def _stale_record(run_dir: Path) -> dict[str, tuple[Any, Any]] | None:
    """What differed, from the ``stale.json`` bench run wrote when it moved the run aside; None without one."""
    try:
        differs = read_json(run_dir / STALE_FILE)["differs"]
        return {k: (v["recorded"], v["asked"]) for k, v in differs.items()}
    except (OSError, DamagedFileError, KeyError, TypeError):
        return None


def collect_runs(sweep_dir: str | Path) -> list[RunRecord]:
    """Every run under ``sweep_dir``: those the harness launched (``job.json``) and loose recipe runs
    (a ``results.json`` alone counts as the base variant).

    A run is ``stale`` (left out of the tables, with the settings that differ) when ``bench run`` moved it aside
    (``<run>.stale-<n>/``), or when its recorded settings differ from those the sweep's ``grid.json`` asks."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"no sweep folder {sweep_dir}")
    grid = _sweep_grid(sweep_dir)
    env_rank: dict[str, int] = {}
    for job in grid.values():  # the sweep's order of envs (its envs=[...]), for the tables of envs beyond the suite
        env_rank.setdefault(job["env"], len(env_rank))
    records = []
    dirs = {p.parent for p in sweep_dir.rglob(JOB_FILE)} | {p.parent for p in sweep_dir.rglob("results.json")}
    for run_dir in sorted(dirs):
        key = run_dir.relative_to(sweep_dir).as_posix()
        moved = STALE_DIR.match(run_dir.name)
        job_path, results_path = run_dir / JOB_FILE, run_dir / "results.json"
        try:
            record = read_json(job_path) if job_path.exists() else None
            results = RunResults.load(results_path) if results_path.exists() else None
        except DamagedFileError as exc:  # reported as damaged, named; the other runs go on
            parts = run_dir.relative_to(sweep_dir).parts
            algo, env = (parts + ("?", "?"))[:2]
            seed = (moved["name"] if moved else parts[-1] if parts else "").removeprefix("seed")
            records.append(RunRecord(algo, env, int(seed) if seed.isdigit() else -1, {}, "damaged", None, str(exc),
                                     run_dir, key))
            continue
        if record:
            job = record["job"]
            algo, env, seed, axes = job["algo"], job["env"], job["seed"], job["axes"]
            status = "finished" if results is not None and results.status == "finished" else record["status"]
            error = record.get("error") if status == "failed" else None
        else:
            algo, env, seed, axes = results.algorithm, results.env, results.seed, {}
            status, error = results.status, results.error
        run = RunRecord(algo, env, seed, axes, status, results, error, run_dir, key)
        original = (Path(key).parent / moved["name"]).as_posix() if moved else key
        asked = grid.get(original)
        differs = stale_settings(asked, results) if asked is not None and results is not None else {}
        if moved:
            run.status, run.moved_from = "stale", original
            run.stale = _stale_record(run_dir) or differs
        elif differs:
            run.status, run.stale = "stale", differs
        records.append(run)
    for run in records:
        run.sweep = str(sweep_dir)
        run.env_rank = env_rank.get(run.env, sys.maxsize)
    return records


# ---- formatting ----------------------------------------------------------------------------------------------
def _cell(mean: float, std: float) -> str:
    return "n/a" if math.isnan(mean) else f"{mean:.1f} ± {std:.1f}"


def _paper_cell(value: list[float] | None) -> str:
    return "" if value is None else f" ({value[0]:.1f} ± {value[1]:.1f})"


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(map(str, r)) + " |" for r in rows])


def _write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def _algo_order(algos: set[str]) -> list[str]:
    """The algorithms in the rows' order of the paper's Table 1, then those it has no row for, by name."""
    rows = list(paper_results()["table1"])
    known = sorted((a for a in algos if paper_key(a) in rows), key=lambda a: (rows.index(paper_key(a)), a))
    return known + sorted(algos - set(known))


def _env_order(envs: set[str], records: list[RunRecord] = ()) -> list[str]:
    """The suite's envs in the paper's order, then the others in the order of their sweeps' ``envs`` (the first
    sweep given first; ``records`` say where each env comes), then by name."""
    order = list(ENV_NAMES) + [n.removesuffix("-ET") for n in ENV_NAMES]
    rank: dict[str, int] = {}
    for r in records:
        for env in (r.env, r.base_env):
            rank[env] = min(rank.get(env, sys.maxsize), r.env_rank)
    return sorted(envs, key=lambda e: (0, order.index(e), "") if e in order else (1, rank.get(e, sys.maxsize), e))


def _budgets(runs: list[RunRecord]) -> list[int]:
    return sorted({r.results.total_steps for r in runs if r.results is not None})


def _steps_label(runs: list[RunRecord]) -> str:
    """The runs' budgets for Markdown: ``4,000`` or ``4,000/10,000``."""
    return "/".join(f"{s:,}" for s in _budgets(runs))


def _steps_csv(runs: list[RunRecord]) -> int | str:
    """The runs' budgets for a CSV: a plain number (``4000``), or ``4000/10000`` for a row mixing budgets (a row
    its ``mixed_settings`` names)."""
    steps = _budgets(runs)
    return steps[0] if len(steps) == 1 else "/".join(map(str, steps))


def run_metric(run: RunRecord, window: int) -> float:
    """A run's final performance, over its finite episodes (:func:`~torchrl_mbrl.bench.metrics.finite_episodes`)."""
    return final_performance(finite_episodes(run.results), window)


def _differing_keys(configs: list[dict[str, Any]], skip: set[str]) -> list[str]:
    """The settings whose value is not the same in every one of ``configs`` (in the first config's key order). A key
    some configs lack (a setting the recipe gained or stopped recording since a run) cannot be compared, as in
    :func:`~torchrl_mbrl.bench.jobs.stale_settings`."""
    keys = [k for k in dict.fromkeys(k for c in configs for k in c) if k not in skip and all(k in c for c in configs)]
    return [k for k in keys if len({json.dumps(c[k], sort_keys=True, default=str) for c in configs}) > 1]


class _Group:
    """Finished runs of one (algorithm, env, variant), one per seed: the final performance over seeds, with
    the seeds that have non-finite episodes, those without a metric, and the settings the runs do not share."""

    def __init__(self, runs: list[RunRecord], window: int):
        self.runs = [r for r in runs if r.in_tables]
        self.mean, self.std, self.n, left_out = mean_std([run_metric(r, window) for r in self.runs])
        self.no_metric = [self.runs[i] for i in left_out]
        self.nonfinite = [r for r in self.runs if nonfinite_episodes(r.results)]
        self.mixed = _differing_keys([r.results.config for r in self.runs], PER_RUN)

    def cell(self) -> str:
        notes = []
        if self.nonfinite:
            notes.append(f"{len(self.nonfinite)} of {len(self.runs)} seeds with non-finite episodes")
        if self.no_metric:
            notes.append(f"{len(self.no_metric)} of {len(self.runs)} seeds without a metric")
        if self.mixed:
            notes.append(f"mixed settings: {', '.join(self.mixed)}")
        return _cell(self.mean, self.std) + (f" [{'; '.join(notes)}]" if notes else "")

    def csv(self) -> list[Any]:
        """The columns :data:`HEALTH` of the CSV tables."""
        return [len(self.nonfinite), len(self.no_metric), " ".join(self.mixed)]


CELL_NOTES = ("In square brackets after a cell: how many of its seeds have non-finite episodes (their metric is the "
              "mean of their finite episodes) or no metric at all (left out of the mean), and the settings its runs "
              "do not share; report.md names each run.")
#: the CSV columns after each table's own: how many seeds had non-finite episodes, how many no metric at all
#: (counted in ``seeds``, not in the mean), and the settings its runs do not share
HEALTH = ["seeds_nonfinite", "seeds_without_metric", "mixed_settings"]


def _groups(records: list[RunRecord], window: int, keep) -> dict[tuple[str, str, str], _Group]:
    grouped: dict[tuple[str, str, str], list[RunRecord]] = {}
    for r in records:
        if keep(r):
            grouped.setdefault((r.algo, r.base_env, r.variant), []).append(r)
    return {k: _Group(v, window) for k, v in grouped.items()}


# ---- tables --------------------------------------------------------------------------------------------------
def table1(records: list[RunRecord], window: int):
    groups = _groups(records, window, lambda r: not r.axes)
    if not groups:
        return None
    algos = _algo_order({a for a, _, _ in groups})
    ours_envs = {e for _, e, _ in groups}
    # the paper's layout: three blocks of six envs; a block is shown when we ran any of its envs; the envs beyond
    # the suite in a block of their own (no paper value: ours alone)
    blocks = [list(ENV_NAMES[i:i + 6]) for i in range(0, len(ENV_NAMES), 6)]
    others = [e for e in _env_order(ours_envs, records) if e not in ENV_NAMES]
    blocks = [b for b in blocks if ours_envs & set(b)] + ([others] if others else [])
    paper = paper_results()["table1"]
    tables, csv_rows = [], []
    for envs in blocks:
        rows = []
        for algo in algos:
            runs = [r for (a, e, _), g in groups.items() if a == algo and e in envs for r in g.runs]
            if not runs and envs is others:  # no paper values to show in a row of ours alone
                continue
            row = [f"{display_name(algo)} ({_steps_label(runs) or '-'} steps)"]
            for env in envs:
                g = groups.get((algo, env, "base"))
                published = paper.get(paper_key(algo), {}).get(env)
                row.append((g.cell() if g else "") + _paper_cell(published))
                if g and g.runs:
                    csv_rows.append([algo, env, g.mean, g.std, len(g.runs), _steps_csv(g.runs),
                                     *(published if published else ["", ""]), *g.csv()])
            rows.append(row)
        tables.append(_markdown(["algorithm", *envs], rows))
    text = (f"Final performance: mean ± std over seeds of the mean return of the episodes ending in the last "
            f"{window:,} env steps (the last half of shorter runs); in brackets the paper's Table 1 (200k steps, "
            f"4 seeds). {CELL_NOTES}\n\n" + "\n\n".join(tables))
    return text, ["algorithm", "env", "mean", "std", "seeds", "total_steps", "paper_mean", "paper_std", *HEALTH], csv_rows


def noise_table(records: list[RunRecord], window: int):
    noisy = [r for r in records if r.axes and set(r.axes) <= set(NOISE_KEYS) and r.status != "stale"]
    if not noisy:
        return None
    groups = _groups(records, window, lambda r: not r.axes or set(r.axes) <= set(NOISE_KEYS))
    paper = paper_results()["noise"]
    sections, csv_rows = [], []
    for env in _env_order({r.env for r in noisy}, records):
        # the paper's column order: sigma_o levels (largest first), then sigma_a levels
        axes = {r.variant: r.axes for r in noisy if r.env == env}
        variants = ["base"] + sorted(axes, key=lambda v: (not axes[v].get("obs_noise"), -axes[v].get("obs_noise", 0),
                                                          -axes[v].get("action_noise", 0)))
        algos = _algo_order({r.algo for r in noisy if r.env == env})
        rows = []
        for algo in algos:
            row = [display_name(algo)]
            for variant in variants:
                g = groups.get((algo, env, variant))
                published = paper.get(paper_key(algo), {}).get(env, {}).get("clean" if variant == "base" else variant)
                row.append((g.cell() if g else "") + _paper_cell(published))
                if g and g.runs:
                    csv_rows.append([algo, env, variant, g.mean, g.std, len(g.runs), *(published or ["", ""]), *g.csv()])
            rows.append(row)
        sections.append(f"### {env}\n\n" + _markdown(["algorithm", *("clean" if v == "base" else v for v in variants)], rows))
    text = ("Noisy environments: final performance with observation noise sigma_o or action noise sigma_a; in "
            f"brackets the paper's (appendix tables, where it reports the env). {CELL_NOTES}\n\n" + "\n\n".join(sections))
    return text, ["algorithm", "env", "variant", "mean", "std", "seeds", "paper_mean", "paper_std", *HEALTH], csv_rows


def hyperparameter_table(records: list[RunRecord], window: int):
    swept = [r for r in records if r.axes and not set(r.axes) & {*NOISE_KEYS, "scheme"} and r.status != "stale"]
    if not swept:
        return None
    groups = _groups(records, window, lambda r: r in swept)
    keys = list(dict.fromkeys(k for r in swept for k in r.axes))  # the grid's order
    sections, csv_rows = [], []
    for algo in _algo_order({r.algo for r in swept}):
        for env in _env_order({r.env for r in swept if r.algo == algo}, records):
            points = sorted({tuple(r.axes.items()) for r in swept if (r.algo, r.env) == (algo, env)})

            def cell(point: dict) -> str:
                g = groups.get((algo, env, variant_name(point)))
                return g.cell() if g else ""

            for point in map(dict, points):
                g = groups[(algo, env, variant_name(point))]
                csv_rows.append([algo, env, *(point.get(k, "") for k in keys), g.mean, g.std, len(g.runs), *g.csv()])
            point_keys = [k for k, _ in points[0]]
            if len(point_keys) == 2:  # a grid: first key down, second across
                down, across = point_keys
                rows_v = sorted({dict(p)[down] for p in points})
                cols_v = sorted({dict(p)[across] for p in points})
                table = _markdown([f"{down} \\ {across}", *map(str, cols_v)],
                                  [[f"{down}={rv}", *(cell({down: rv, across: cv}) for cv in cols_v)] for rv in rows_v])
            else:
                table = _markdown([*point_keys, "final performance"], [[*(v for _, v in p), cell(dict(p))] for p in points])
            sections.append(f"### {display_name(algo)} on {env}\n\n{table}")
    text = ("Hyper-parameter grid (e.g. the planning-horizon study): final performance per setting. The paper shows "
            f"its planning-horizon grid as a figure, so there are no published values to set beside these. {CELL_NOTES}\n\n"
            + "\n\n".join(sections))
    return text, ["algorithm", "env", *keys, "mean", "std", "seeds", *HEALTH], csv_rows


def termination_table(records: list[RunRecord], window: int):
    schemed = [r for r in records if set(r.axes) == {"scheme"} and r.status != "stale"]
    if not schemed:
        return None
    groups = _groups(records, window, lambda r: r in schemed)
    paper = paper_results()["termination"]
    schemes = [s for s in SCHEMES if any(r.axes["scheme"] == s for r in schemed)]
    rows, csv_rows = [], []
    for algo in _algo_order({r.algo for r in schemed}):
        for env in _env_order({r.base_env for r in schemed if r.algo == algo}, records):
            row = [display_name(algo), env]
            for s in schemes:
                g = groups.get((algo, env, variant_name({"scheme": s})))
                published = paper.get(paper_key(algo), {}).get(env, {}).get(s)
                row.append((g.cell() if g else "") + _paper_cell(published))
                if g and g.runs:
                    csv_rows.append([algo, env, s, g.mean, g.std, len(g.runs), *(published or ["", ""]), *g.csv()])
            rows.append(row)
    legend = ("A: env never terminates, planning ignores termination; B: -ET env, planning scores the predicted next observation, whose alive bonus penalises termination; "
              "C: -ET env, planned rewards after a termination are zero; D: -ET env, planning ignores termination; "
              "E: C plus 100 env steps past the termination.")
    text = (f"Early termination: final performance per scheme ({legend}) In brackets the paper's (PETS-CEM: its "
            f"learned-dynamics table; GT-CEM/GT-RS: its ground-truth tables, read as A = no ET, D = ET-unaware, "
            f"C = ET, E = ET with tau = 100). {CELL_NOTES}\n\n" + _markdown(["algorithm", "env", *schemes], rows))
    return text, ["algorithm", "env", "scheme", "mean", "std", "seeds", "paper_mean", "paper_std", *HEALTH], csv_rows


def wall_clock_table(records: list[RunRecord]):
    done = [r for r in records if not r.axes and r.status == "finished"]
    if not done:
        return None
    paper_hours, paper_rt = paper_results()["wall_clock_hours"], paper_results()["real_time"]
    envs = _env_order({r.env for r in done}, records)
    rows, csv_rows = [], []
    for algo in _algo_order({r.algo for r in done}):
        row, verdicts = [display_name(algo)], []
        for env in envs:
            runs = [r for r in done if r.algo == algo and r.env == env]
            if not runs:
                row.append("")
                continue
            hours = float(np.mean([r.results.wall_clock_s for r in runs])) / 3600
            seconds = [s for s in (action_seconds(r.results) for r in runs) if s is not None]
            per_action = float(np.mean(seconds)) if seconds else None
            fast = [v for v in (real_time(r.results) for r in runs) if v is not None]
            verdicts += fast
            published = paper_hours.get(paper_key(algo), {}).get(env)
            mark = "" if not fast else (" ✓" if all(fast) else " ✗")
            text = f"{hours:.2g} h" + (f", {per_action * 1e3:.2f} ms/act{mark}" if per_action is not None else "")
            row.append(text + (f" ({published} h)" if published is not None else ""))
            dt = env_dt(env)
            csv_rows.append([algo, env, hours, per_action if per_action is not None else "", "" if dt is None else dt,
                             all(fast) if fast else "", _steps_csv(runs), published if published is not None else ""])
        ours = ("yes" if all(verdicts) else "no") if verdicts else "n/a"
        theirs = {True: "yes", False: "no"}.get(paper_rt.get(paper_key(algo)), "n/a")
        rows.append([*row, f"{ours} ({theirs})"])
    text = ("Wall-clock hours per run (mean over seeds) and milliseconds per action (✓: faster than the env's time "
            "step dt, the paper's real-time test; ✗: slower); real-time: every env's ✓. In brackets the paper's (200k "
            "steps, its hardware).\n\n"
            + _markdown(["algorithm", *envs, "real-time"], rows))
    return text, ["algorithm", "env", "hours", "action_s", "env_dt", "real_time", "total_steps", "paper_hours"], csv_rows


def phase_table(records: list[RunRecord]):
    """Seconds per 1,000 env steps of each phase of the loop (``results.phase_seconds``), mean over seeds; the
    rest is the wall-clock time no phase claims (setup, bookkeeping, checkpoints). Only runs that timed their
    phases (results written before ``phase_seconds`` existed have none) are shown."""
    timed = [r for r in records if not r.axes and r.status == "finished" and r.results.phase_seconds
             and r.results.env_steps > 0]
    if not timed:
        return None
    extra = sorted({p for r in timed for p in r.results.phase_seconds} - set(PHASES))  # a recipe's own phases
    phases = [*PHASES, *extra]
    rows, csv_rows = [], []
    for algo in _algo_order({r.algo for r in timed}):
        for env in _env_order({r.env for r in timed if r.algo == algo}, records):
            runs = [r for r in timed if (r.algo, r.env) == (algo, env)]
            per_run = []  # each run's seconds per 1,000 env steps: total, each phase, rest
            for res in (r.results for r in runs):
                seconds = [res.wall_clock_s, *(res.phase_seconds.get(p, 0.0) for p in phases),
                           res.wall_clock_s - sum(res.phase_seconds.values())]
                per_run.append([x / res.env_steps * 1000 for x in seconds])
            total, *split, rest = np.mean(per_run, axis=0).tolist()
            rows.append([display_name(algo), env, _steps_label(runs), f"{total:.3g}",
                         *(f"{x:.3g}" if x else "-" for x in split), f"{rest:.3g}"])
            csv_rows.append([algo, env, len(runs), total, *split, rest])
    text = ("Where the time goes: seconds per 1,000 env steps of each phase of the loop, mean over seeds (acting: the "
            "collector, env steps plus the policy or planner; model_fit: dynamics or GP fitting; policy_update: "
            "policy, value or actor-critic optimisation, imagined rollouts included; evaluation: deterministic "
            "evaluation episodes; rest: what no phase claims, setup and checkpoints included).\n\n"
            + _markdown(["algorithm", "env", "steps", "total", *phases, "rest"], rows))
    return text, ["algorithm", "env", "seeds", "total_s_per_1000", *(f"{p}_s_per_1000" for p in phases),
                  "rest_s_per_1000"], csv_rows


def _seeds(n: int) -> str:
    return f"{n} seed" + ("s" if n != 1 else "")


def _budget(steps: int) -> str:
    """``200k``, ``1.5k``, ``400``: a budget in a table cell."""
    return f"{steps / 1000:g}k" if steps >= 1000 else str(steps)


#: the overview's row of a baseline file (``benchmarks/random_baseline.py``'s ``random.csv``)
RANDOM_ROW = "Random policy"


def read_baselines(path: str | Path) -> dict[str, dict[str, float]]:
    """A random-policy baseline file by env: ``{env: {"seeds", "episodes", "mean", "std", "min", "max"}}``;
    ``path`` is the ``random.csv`` that ``benchmarks/random_baseline.py`` writes (or its ``random.md``, whose
    ``.csv`` lies beside it)."""
    path = Path(path)
    path = path.with_suffix(".csv") if path.suffix == ".md" else path
    if not path.is_file():
        raise FileNotFoundError(f"no baseline file {path} (benchmarks/random_baseline.py writes random.csv)")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    needed = {"env", "seeds", "episodes", "mean", "std", "min", "max"}
    if not rows or not needed <= set(rows[0]):
        raise ValueError(f"{path}: expected the columns {', '.join(sorted(needed))} of benchmarks/random_baseline.py")
    return {row["env"]: {k: float(row[k]) for k in needed - {"env"}} for row in rows}


def overview_table(records: list[RunRecord], window: int, baselines: dict[str, dict[str, float]] | None = None):
    """Every (algorithm, env) the runs cover: ours (mean ± std over seeds, with the seeds and the budget) beside
    the paper's Table 1; with ``baselines`` (:func:`read_baselines`), a last row of the random policy's returns on
    the envs it covers (beside the paper's random row).

    The runs of one cell are grouped by sweep folder and budget (each group one mean); the cell shows the group
    of the largest budget (the nearest the paper's), then of the most seeds, then the first sweep given. The
    CSV has every group, ``shown`` marking the cell's."""
    units: dict[tuple[str, str, str, int], list[RunRecord]] = {}
    for r in records:
        if r.in_tables and not r.axes:
            units.setdefault((r.algo, r.env, r.sweep, r.results.total_steps), []).append(r)
    if not units:
        return None
    groups = {key: _Group(runs, window) for key, runs in units.items()}
    shown: dict[tuple[str, str], tuple[str, str, str, int]] = {}
    for key, g in groups.items():  # in the order the sweeps were given: a tie keeps the first
        best = shown.get(key[:2])
        if best is None or (key[3], len(g.runs)) > (best[3], len(groups[best].runs)):
            shown[key[:2]] = key
    algos = _algo_order({a for a, _ in shown})
    envs = _env_order({e for _, e in shown}, records)
    blocks = [[e for e in envs if e in ENV_NAMES[i:i + 6]] for i in range(0, len(ENV_NAMES), 6)]
    others = [e for e in envs if e not in ENV_NAMES]  # envs of no paper block, in a block of their own
    blocks = [b for b in blocks if b] + ([others] if others else [])
    tables = []
    for block in blocks:
        rows = []
        for algo in algos:
            if not any((algo, env) in shown for env in block):
                continue
            row = [display_name(algo)]
            for env in block:
                published = paper_value(algo, env)
                theirs = "" if published is None else f"paper {published[0]:.1f} ± {published[1]:.1f}"
                key = shown.get((algo, env))
                if key is None:
                    row.append(theirs)
                    continue
                g = groups[key]
                ours = f"{g.cell()} ({_seeds(len(g.runs))}, {_budget(key[3])})"
                row.append(f"{ours} vs {theirs}" if theirs else ours)
            rows.append(row)
        if baselines and any(env in baselines for env in block):
            row = [RANDOM_ROW]
            for env in block:
                published = paper_results()["table1"].get("random", {}).get(env)
                theirs = "" if published is None else f" vs paper {published[0]:.1f} ± {published[1]:.1f}"
                b = baselines.get(env)
                row.append("" if b is None else f"{_cell(b['mean'], b['std'])} ({b['episodes']:.0f} episodes){theirs}")
            rows.append(row)
        tables.append(_markdown(["algorithm", *block], rows))
    csv_rows = []
    for key, g in groups.items():
        algo, env, sweep, steps = key
        published = paper_value(algo, env)
        csv_rows.append([algo, env, sweep, steps, len(g.runs), g.mean, g.std, *(published or ["", ""]),
                         shown[(algo, env)] == key, *g.csv()])
    csv_rows.sort(key=lambda row: (algos.index(row[0]), envs.index(row[1]), -row[3]))
    for env in envs if baselines else ():
        if env in baselines:
            b, published = baselines[env], paper_results()["table1"].get("random", {}).get(env)
            csv_rows.append(["random_policy", env, "", "", int(b["seeds"]), b["mean"], b["std"], *(published or ["", ""]),
                             True, "", "", ""])
    sweeps = list(dict.fromkeys(r.sweep for rs in units.values() for r in rs))
    text = (f"Final performance of each algorithm on each env: ours as mean ± std over seeds of the mean return of "
            f"the episodes ending in the last {window:,} env steps (the last half of shorter runs), with the seeds "
            f"and the budget in env steps; beside it the paper's Table 1 ({PAPER_STEPS // 1000}k steps, 4 seeds). "
            f"Where several sweeps or budgets ran a cell, it shows the largest budget, then the most seeds; "
            f"overview.csv has every one. {CELL_NOTES}"
            + (f" {RANDOM_ROW}: the return of uniform random actions, mean ± std over its episodes "
               f"(benchmarks/random_baseline.py)." if baselines else "")
            + f"\n\nSweeps: {', '.join(f'`{s}`' for s in sweeps)}.\n\n"
            + "\n\n".join(tables))
    header = ["algorithm", "env", "sweep", "total_steps", "seeds", "mean", "std", "paper_mean", "paper_std", "shown"]
    return text, [*header, *HEALTH], csv_rows


# ---- curves --------------------------------------------------------------------------------------------------
def write_curves(records: list[RunRecord], out: Path, *, on_figure: Callable[[Path, Any], None] | None = None
                 ) -> list[Path]:
    """Per-seed curve CSVs for every (algorithm, env, variant), and the figures: one PNG per env of the base
    variants, one per algorithm and env of its variants.

    In a figure each curve is the mean over seeds, shaded between the seeds' min and max (a vertical bar for a
    curve of one point, which is drawn as a marker); the paper's value at its budget is a dashed line of the
    curve's colour (one legend entry for them all). Budgets more than :data:`LOG_X_RATIO` apart get a log x-axis, so that every curve keeps
    its shape in the one figure that compares them. ``on_figure(path, figure)`` is called before each figure is
    saved (to inspect what is drawn)."""
    matplotlib = require("matplotlib", "bench", what="the report's figures")

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    # every run of the sweep's settings with episodes (unfinished ones too, as far as they got); not stale ones
    finished = [r for r in records if r.results is not None and r.results.episode_returns and r.status != "stale"]
    curves: dict[tuple[str, str, str], list[tuple[int, np.ndarray, np.ndarray]]] = {}
    axes_of: dict[tuple[str, str, str], dict[str, Any]] = {}
    for r in finished:
        steps, values = learning_curve(r.results)
        if len(steps):  # a run without a finite episode has no curve (report.md names it)
            curves.setdefault((r.algo, r.base_env, r.variant), []).append((r.seed, steps, values))
            axes_of[(r.algo, r.base_env, r.variant)] = r.axes
    written = []
    for (algo, env, variant), seeds in curves.items():
        path = out / "curves" / algo / env_folder(env) / f"{variant}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_csv(path, ["step", "return", "seed"],
                   [[int(s), float(v), seed] for seed, steps, values in sorted(seeds, key=lambda x: x[0])
                    for s, v in zip(steps, values)])
        written.append(path)

    def plot(title: str, lines: dict[str, tuple[str, str, str]], path: Path) -> None:
        """One figure of ``lines`` (legend label: curve key)."""
        fig, ax = plt.subplots(figsize=(6.5, 4))
        budgets, banded, papers = [], False, False
        for label, key in lines.items():
            seeds = curves[key]
            grid = np.unique(np.concatenate([s for _, s, _ in seeds]))
            stacked = np.stack([np.interp(grid, s, v, left=np.nan) for _, s, v in seeds])
            budgets.append(int(grid[-1]))
            # a curve of one point has no segment to draw: its marker is the curve
            (line,) = ax.plot(grid, np.nanmean(stacked, axis=0), marker="o" if len(grid) == 1 else None,
                              label=f"{label} ({_seeds(len(seeds))})")
            if len(seeds) > 1:  # the seeds' range
                low, high = np.nanmin(stacked, axis=0), np.nanmax(stacked, axis=0)
                if len(grid) == 1:
                    ax.vlines(grid, low, high, color=line.get_color(), alpha=0.4, linewidth=4)
                else:
                    ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
                banded = True
            published = paper_value(key[0], key[1], axes_of[key])
            if published is not None:  # one legend entry says what the dashed lines are; the colour says whose
                ax.axhline(published[0], color=line.get_color(), linestyle="--", linewidth=1, label="_paper",
                           gid=f"paper: {label}")
                papers = True
        if max(budgets) > LOG_X_RATIO * min(budgets):
            ax.set_xscale("log")
        handles = ax.get_legend_handles_labels()[0]
        if banded:
            handles.append(Patch(color="grey", alpha=0.3, label="shaded: min–max over the seeds"))
        if papers:
            handles.append(Line2D([], [], color="grey", linestyle="--", linewidth=1,
                                  label=f"dashed: the paper, {PAPER_STEPS // 1000}k steps (the curve's colour)"))
        ax.set(title=title, xlabel="env steps" + (" (log scale)" if ax.get_xscale() == "log" else ""),
               ylabel="episode return (5-iteration window)")
        ax.grid(alpha=0.3)
        # beside the axes, where it hides no curve
        ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1), borderaxespad=0)
        if on_figure is not None:
            on_figure(path, fig)
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)

    # one figure per env comparing the algorithms (base variants) ...
    for env in _env_order({env for _, env, variant in curves if variant == "base"}, records):
        algos = _algo_order({a for a, e, v in curves if e == env and v == "base"})
        plot(env, {display_name(a): (a, env, "base") for a in algos}, out / "curves" / f"{env_folder(env)}.png")
    # ... and one per algorithm and env comparing its variants (noise levels, schemes, grid points)
    for algo, env in sorted({(a, e) for a, e, v in curves if v != "base"}):
        variants = sorted(v for a, e, v in curves if (a, e) == (algo, env))
        plot(f"{display_name(algo)} on {env}", {v: (algo, env, v) for v in variants},
             out / "curves" / f"{algo}_{env_folder(env)}_variants.png")
    return written


# ---- the report ----------------------------------------------------------------------------------------------
BOOKKEEPING = {"env", "seed", "total_steps", "run_dir", "resume", "progress", "logger", "wandb_project", "wandb_group",
               "wandb_mode", "checkpoint_every"}


def _rows(runs: list[RunRecord]) -> dict[tuple[str, str, str], list[RunRecord]]:
    rows: dict[tuple[str, str, str], list[RunRecord]] = {}
    for r in runs:
        rows.setdefault((r.algo, r.base_env, r.variant), []).append(r)
    return rows


def _value(value: Any) -> str:
    return json.dumps(value, default=str) if isinstance(value, (list, dict)) else str(value)


def _settings_section(records: list[RunRecord]) -> str:
    """Per recipe, the settings every one of its runs changed from the recipe's config, and the names of those
    its runs do not share: between rows (grid points, per-env defaults) and within a row (mixed in one mean,
    detailed by :func:`_mixed_section`). Stale and damaged runs are not among them."""
    recipes = _recipes()
    runs = [r for r in records if r.results is not None and r.status != "stale"]
    lines = []
    for algo in _algo_order({r.algo for r in runs}):
        mine = [r for r in runs if r.algo == algo]
        configs = [r.results.config for r in mine]
        if algo not in recipes or not configs:
            continue
        defaults = recipes[algo].defaults()
        changed = {k: v for k, v in configs[0].items() if k not in BOOKKEEPING and k in defaults and v != defaults[k]
                   and all(c.get(k) == v for c in configs)}
        differing = _differing_keys(configs, BOOKKEEPING)
        within = list(dict.fromkeys(k for row in _rows([r for r in mine if r.in_tables]).values()
                                    for k in _differing_keys([r.results.config for r in row], PER_RUN)))
        between = [k for k in differing if k not in within]
        parts = [" ".join(f"{k}={_value(v)}" for k, v in changed.items())] if changed else []
        if between:
            parts.append(f"differing between rows: {', '.join(between)}")
        if within:
            parts.append(f"differing between the runs of one row (see below): {', '.join(within)}")
        if parts:
            lines.append(f"- {display_name(algo)}: " + "; ".join(parts))
    return ("Settings beyond the recipes' defaults (shared by all runs of a recipe), and the settings its runs do "
            "not share:\n\n" + "\n".join(lines)) if lines else ""


def _mixed_section(records: list[RunRecord]) -> str:
    """The rows whose runs (averaged in one cell) differ in a setting, each run with its value."""
    lines = []
    for (algo, env, variant), runs in _rows([r for r in records if r.in_tables]).items():
        for key in _differing_keys([r.results.config for r in runs], PER_RUN):
            values = ", ".join(f"{_value(r.results.config.get(key))} (`{r.key}`)" for r in runs)
            lines.append(f"- {display_name(algo)} {env} {variant}: {key} {values}")
    if not lines:
        return ""
    return ("Rows mixing settings (their runs are averaged together though a setting differs; rerun the runs of "
            "the other settings, or give each setting its own sweep):\n\n" + "\n".join(lines))


def _stale_section(records: list[RunRecord]) -> str:
    stale = [r for r in records if r.status == "stale"]
    if not stale:
        return ""
    lines = []
    for r in stale:
        differs = describe_settings(r.stale, "in the sweep") if r.stale else "settings other than the sweep's"
        where = (f" (moved aside by `bench run`; `{r.moved_from}` holds the run at the sweep's settings)"
                 if r.moved_from else " (`bench run` moves it aside and runs it again)")
        lines.append(f"- `{r.key}`{where}: {differs}")
    return ("Stale runs (left out of the tables and curves: their recorded settings are not the ones the sweep "
            "asks for):\n\n" + "\n".join(lines))


def _episode_list(episodes: list[tuple[str, int, int]]) -> str:
    """``episode_returns[3] (ending at env step 800), episode_returns[5..9] (ending at env steps 1,200..2,000)``:
    consecutive episodes of one field as a range."""
    spans: list[list] = []  # [field, first index, last index, first step, last step]
    for name, i, step in episodes:
        if spans and spans[-1][0] == name and spans[-1][2] == i - 1:
            spans[-1][2], spans[-1][4] = i, step
        else:
            spans.append([name, i, i, step, step])
    return ", ".join(f"{name}[{a}] (ending at env step {sa:,})" if a == b else
                     f"{name}[{a}..{b}] (ending at env steps {sa:,}..{sb:,})" for name, a, b, sa, sb in spans)


def _nonfinite_section(records: list[RunRecord], window: int) -> str:
    """Every run (of the sweep's settings) with non-finite episode returns, each named with its episodes and what
    its metric is computed from; then the finished runs that have no metric at all (no finished episode)."""
    lines, without = [], []
    for r in records:
        if r.results is None or r.status == "stale":
            continue
        episodes = nonfinite_episodes(r.results)
        named = {f"{name}[{i}]" for name, i, _ in episodes}
        other = [n for n in (getattr(r.results, "nonfinite", None) or []) if n not in named]  # as saved, e.g. a metric
        metric = run_metric(r, window)
        stream = {"train": "training", "eval": "evaluation"}.get(r.results.metric_stream, r.results.metric_stream)
        if not episodes and not other:
            if r.in_tables and not math.isfinite(metric):
                without.append(f"- `{r.key}`: no finished {stream} episode in its {r.results.env_steps:,} env steps")
            continue
        text = _episode_list(episodes)
        if other:
            text += ("; " if text else "") + "non-finite when saved: " + ", ".join(other)
        finite, total = len(finite_episodes(r.results).metric_episodes()[1]), len(r.results.metric_episodes()[1])
        if math.isfinite(metric):
            outcome = f"metric {metric:.1f}, over its finite episodes ({finite} of its {total} {stream} episodes)"
        else:
            outcome = (f"none of its {total} {stream} episodes is finite: no metric (counted in its row's seeds, not "
                       f"in the mean)")
        lines.append(f"- `{r.key}` ({display_name(r.algo)} {r.env} {r.variant}, seed {r.seed}, {r.status}): {text}; {outcome}")
    sections = []
    if lines:
        sections.append(f"Runs with non-finite episodes ({len(lines)}; a NaN or inf return, written null in "
                        f"results.json; each run's metric is the mean of its finite episodes):\n\n" + "\n".join(lines))
    if without:
        sections.append("Runs without a metric (counted in their row's seeds, not in the mean):\n\n" + "\n".join(without))
    return "\n\n".join(sections)


def _status_section(records: list[RunRecord]) -> str:
    counts: dict[str, int] = {}
    for r in records:
        counts[r.status] = counts.get(r.status, 0) + 1
    lines = [f"Runs: {len(records)} ({', '.join(f'{n} {s}' for s, n in sorted(counts.items()))})."]
    hours = sum(r.results.wall_clock_s for r in records if r.results is not None) / 3600
    lines.append(f"Compute: {hours:.2f} run-hours in all.")
    failed = [r for r in records if r.status == "failed"]
    if failed:
        lines.append("\nFailed runs:\n")
        lines += [f"- `{r.key}` {r.algo} {r.env} {r.variant}: {error_line(r.error)}" for r in failed]
    damaged = [r for r in records if r.status == "damaged"]
    if damaged:
        lines.append("\nDamaged runs (left out of the tables):\n")
        lines += [f"- {r.error}" for r in damaged]
    return "\n".join(lines)


#: the tables ``bench report`` writes, by file name
TABLES = ("overview", "table1", "noise", "hyperparameters", "termination", "wall_clock")


def _runs_of(sweep_dirs: list[Path]) -> list[RunRecord]:
    """The runs of every sweep folder; with several, each named by its folder's path (keys stay unique)."""
    records = []
    for index, sweep_dir in enumerate(sweep_dirs):
        runs = collect_runs(sweep_dir)
        for r in runs:  # the envs of the first sweep given first
            r.env_rank = r.env_rank if r.env_rank == sys.maxsize else index * 1_000_000 + r.env_rank
        if len(sweep_dirs) > 1:
            for r in runs:
                r.key = f"{sweep_dir.as_posix()}/{r.key}"
                r.moved_from = r.moved_from and f"{sweep_dir.as_posix()}/{r.moved_from}"
        records += runs
    return records


def _command_line(sweep_dirs: list[Path], out: Path, window: int, tables: tuple[str, ...] | None,
                  baselines: Path | None = None) -> str:
    """The ``bench report`` command that writes this report again."""
    dirs = sweep_dirs[0].as_posix() if len(sweep_dirs) == 1 else f"[{','.join(d.as_posix() for d in sweep_dirs)}]"
    return (f"python -m torchrl_mbrl.bench report dir={dirs} to={out.as_posix()}"
            + (f" window={window}" if window != 5000 else "") + (f" tables=[{','.join(tables)}]" if tables else "")
            + (f" baselines={baselines.as_posix()}" if baselines is not None else ""))


def write_report(sweep_dir: str | Path | list[str | Path], out: str | Path | None = None, *, window: int = 5000,
                 curves: bool = True, tables: str | list[str] | None = None,
                 baselines: str | Path | None = None) -> Path:
    """Write the report of the runs under ``sweep_dir`` to ``out``; returns ``out``.

    Args:
        sweep_dir: a sweep folder, or several, whose runs are reported together (each named by its folder).
        out: the report folder; by default ``<sweep_dir>/report`` of a single sweep folder (several need one).
        window: the final-performance window, in env steps.
        curves: whether to draw the learning curves.
        tables: only these of :data:`TABLES` (their ``.md`` and ``.csv``, no ``report.md`` and no curves); by
            default every table, ``report.md`` and the curves.
        baselines: a random-policy baseline file (``benchmarks/random_baseline.py``'s ``random.csv``), shown as
            the overview's last row (:func:`read_baselines`).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1 env steps, got {window}")
    sweep_dirs = [Path(d) for d in sweep_dir] if isinstance(sweep_dir, (list, tuple)) else [Path(sweep_dir)]
    tables = [tables] if isinstance(tables, str) else tables
    if not sweep_dirs:
        raise ValueError("no sweep folder given")
    unknown = sorted(set(tables or ()) - set(TABLES))
    if unknown:
        raise ValueError(f"unknown table(s) {', '.join(unknown)}; valid: {', '.join(TABLES)}")
    if out is None and len(sweep_dirs) > 1:
        raise ValueError(f"{len(sweep_dirs)} sweep folders: name the report folder (to=...)")
    baseline_file = None if baselines is None else Path(baselines)
    baseline_values = None if baseline_file is None else read_baselines(baseline_file)
    records = _runs_of(sweep_dirs)
    if not records:
        raise FileNotFoundError(f"no runs (results.json or job.json) under {', '.join(map(str, sweep_dirs))}")
    out = Path(out) if out is not None else sweep_dirs[0] / "report"
    out.mkdir(parents=True, exist_ok=True)
    selected = tuple(tables) if tables else TABLES
    builders = {
        "overview": ("Overview: ours beside the paper", lambda: overview_table(records, window, baseline_values)),
        "table1": ("Final performance", lambda: table1(records, window)),
        "noise": ("Noisy environments", lambda: noise_table(records, window)),
        "hyperparameters": ("Hyper-parameter grid", lambda: hyperparameter_table(records, window)),
        "termination": ("Early termination", lambda: termination_table(records, window)),
        "wall_clock": ("Wall-clock time", lambda: wall_clock_table(records)),
    }
    built = {name: (builders[name][0], builders[name][1]()) for name in TABLES if name in selected}
    phases = phase_table(records) if "wall_clock" in built else None
    if phases is not None and built["wall_clock"][1] is not None:  # the per-phase split, inside the wall-clock section
        text, header, rows = phases
        _write_csv(out / "wall_clock_phases.csv", header, rows)
        heading, wall = built["wall_clock"]
        wall_text = wall[0] + "\n\n### Seconds per 1,000 env steps, by phase\n\n" + text
        built["wall_clock"] = (heading, (wall_text, *wall[1:]))
    written = []  # the tables' sections of report.md
    for name, (heading, table) in built.items():
        if table is None:
            continue
        text, header, rows = table
        if name == "overview":  # the file a reader may meet alone: how it was made, and how to make it again
            text = (f"Generated by `bench report` from the runs' results.json files; regenerate it, never edit it "
                    f"by hand:\n\n    {_command_line(sweep_dirs, out, window, tables and selected, baseline_file)}\n\n{text}")
        (out / f"{name}.md").write_text(f"## {heading}\n\n{text}\n")
        _write_csv(out / f"{name}.csv", header, rows)
        written.append(f"## {heading}\n\n{text}")
    if tables:
        return out
    title = ", ".join(d.name for d in sweep_dirs)
    sections = [f"# Benchmark report: {title}\n\n{_status_section(records)}"]
    for section in (_stale_section(records), _nonfinite_section(records, window), _settings_section(records),
                    _mixed_section(records), *written):
        if section:
            sections.append(section)
    if curves:
        pngs = [p for p in write_curves(records, out) if p.suffix == ".png"]
        sections.append("## Learning curves\n\n" + "\n".join(f"![{p.stem}]({p.relative_to(out)})" for p in pngs))
    (out / "report.md").write_text("\n\n".join(sections) + "\n")
    return out
