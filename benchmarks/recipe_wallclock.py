"""Where each recipe's wall-clock time goes, per phase, and what the paper's 200k-step run would cost here.

Every algorithm the harness knows (its recipe registry, ``torchrl_mbrl.bench.config.find_recipes``: each variant of
the shooting family counts as one) runs at its DEFAULT settings for a short budget, on Pendulum and on HalfCheetah,
in this process, into a temporary run folder. Its ``results.json`` splits the wall-clock time by phase
(``phase_seconds``: acting, model_fit, policy_update, evaluation, and a recipe's own, MB-MF's relabelling); while it
runs, this script also notes the phase totals after every batch and the size of every model fit. From these it
projects each phase to the full run (``--full-steps``, the paper's 200k) under the recipe's own schedule (its
``schedule(cfg, total_steps)``, a :class:`torchrl_mbrl.recipe.footprint.Plan`):

- acting (env steps plus the policy or planner) and the rest (setup, bookkeeping, checkpoints): seconds per env step
  after the warm-up (the random phase), times the full run's remaining steps; the warm-up as measured; checkpoints
  at the cost of the short run's last one, times the full run's count;
- policy updates, evaluation and any other per-batch work (and the model fits of SVG, SLBO and GPS, a fixed amount
  per batch): seconds per round (one batch's updates), times the full run's rounds (ME-TRPO and MB-MPO skip the
  round after their last batch);
- model fits that grow with the data, which do not scale linearly with env steps: RS, PETS-RS, PETS-CEM, ME-TRPO and
  MB-MPO fit a number of epochs over every stored transition after each batch, so their time is the measured
  seconds per minibatch step times the minibatch steps of every fit of the full run (epochs x ceil(training rows /
  batch size), the rows growing as the recipe stores them, capped by its buffer, less its hold-out); early-stopped
  fits (ME-TRPO, MB-MPO) at the short run's mean epochs per fit, with the bound at the epoch cap in the notes.
  PILCO's sparse GP (up to 1000 L-BFGS iterations over the newest 20,000 transitions, after every episode): seconds
  per (row x objective evaluation) times the full run's, at the short run's evaluations per warm-started fit;
- MB-MF: its pretraining (random steps, MPC with 8 model fits, cloning, DAgger with relabelling) happens once, in
  the first 13-14k steps: measured whole, then PPO per step and per round.

The default budgets are the smallest that get past each recipe's warm-up and through one or two iterations of its
loop: one or two batches after the random phase (ME-TRPO: the random paths, one fit and policy phase, one on-policy
batch), one SLBO stage, MB-MF to one PPO batch after pretraining, GPS until the dynamics prior's window of 20
episodes is full plus one iteration, three PILCO episodes, one batch of the planners on the true model (50-200 steps:
nothing learns, so acting's rate is all there is). At the defaults some take long (PETS and RS plan with the
paper's models on the CPU, ME-TRPO and MB-MPO imagine 50k-400k steps per update): ``--steps`` shortens any of them.

    python benchmarks/recipe_wallclock.py --out benchmarks/results/recipe_wallclock.md
    python benchmarks/recipe_wallclock.py --algorithms sac ppo --envs Pendulum --steps 300
    python benchmarks/recipe_wallclock.py --algorithms pets_cem rs --steps pets_cem=1200 rs=4000

The table goes to stdout and to ``--out`` (markdown, rewritten after every run, with the raw measurements in a
``.json`` beside it).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

import torch

from timing import markdown_table
from torchrl_mbrl.bench.config import Recipe, env_folder, find_recipes
from torchrl_mbrl.bench.report import paper_results
from torchrl_mbrl.modules.gp import SparseGPWorldModel
from torchrl_mbrl.recipe import ConfigError
from torchrl_mbrl.recipe.footprint import Plan
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.record.timing import PHASES
import torchrl_mbrl.suite  # noqa: F401  (registers the suite's env names)
from torchrl_mbrl.envs.tasks import task_problem
from torchrl_mbrl.trainers import DynamicsTrainer

DEFAULT_ENVS = ("Pendulum", "HalfCheetah")
COLUMNS = ("acting", "model_fit", "policy_update", "evaluation", "other", "rest")  # "other": a recipe's own phases
LAUNCHERS_HINT = "needs a GPU or the cluster launchers (launcher=ray / slurm)"


# ---- what a short run measures ------------------------------------------------------------------------------
@dataclass
class Mark:
    """The run's position and timings at the loop's start and after each batch."""

    env_steps: int
    elapsed: float
    phases: dict[str, float]


@dataclass
class Fit:
    """One model fit: the rows it was given, and its work (DynamicsTrainer: minibatch steps; GP: objective evaluations)."""

    rows: int
    newest: int | None  # rows passed apart as the newest batch (MBBL's RS holds out from them only)
    epochs: int
    work: int
    seconds: float


@dataclass
class Measurement:
    algorithm: str
    env: str
    budget: int
    results: RunResults | None = None
    marks: list[Mark] = field(default_factory=list)
    fits: list[Fit] = field(default_factory=list)
    fitter: dict[str, Any] = field(default_factory=dict)  # the model trainer's settings, read off the instance
    error: str | None = None


@contextmanager
def recording(measurement: Measurement):
    """Note the phase totals at the loop's start and after every batch, and the size of every model fit, of the
    recipe run inside the block (its classes patched for the block's duration only)."""
    collect, end_of_batch = Run.collect, Run.end_of_batch
    trainer_fit, gp_fit = DynamicsTrainer.fit, SparseGPWorldModel.fit

    def mark(run: Run) -> None:
        measurement.marks.append(Mark(run.env_steps, run.elapsed, run.phase_seconds))

    def marked_collect(self, *args, **kwargs):
        mark(self)  # what came before the loop is setup
        yield from collect(self, *args, **kwargs)

    def marked_end_of_batch(self, state):
        end_of_batch(self, state)
        mark(self)

    def counted_trainer_fit(self, data, **kwargs):
        steps, start = self.total_steps, time.perf_counter()
        result = trainer_fit(self, data, **kwargs)
        newest = kwargs.get("newest")
        measurement.fits.append(Fit(len(data) + (len(newest) if newest is not None else 0),
                                    None if newest is None else len(newest), result.epochs, self.total_steps - steps,
                                    time.perf_counter() - start))
        measurement.fitter = {"batch_size": self.batch_size, "epochs": self.epochs, "holdout_ratio": self.holdout_ratio,
                              "max_holdout": self.max_holdout, "early_stopping": self.early_stopping}
        return result

    def counted_gp_fit(self, data, **kwargs):
        start = time.perf_counter()
        trace = gp_fit(self, data, **kwargs)  # the objective at each evaluation
        measurement.fits.append(Fit(data.shape[0], None, 1, len(trace), time.perf_counter() - start))
        # torch's L-BFGS evaluates at most 5/4 of its iterations
        measurement.fitter = {"max_evaluations": kwargs.get("iterations", 1000) * 5 // 4}
        return trace

    with mock.patch.object(Run, "collect", marked_collect), mock.patch.object(Run, "end_of_batch", marked_end_of_batch), \
            mock.patch.object(DynamicsTrainer, "fit", counted_trainer_fit), \
            mock.patch.object(SparseGPWorldModel, "fit", counted_gp_fit):
        yield


# ---- the projection -----------------------------------------------------------------------------------------
@dataclass
class Batch:
    start: int
    end: int
    seconds: dict[str, float]  # per column: this batch's acting, the updates after it, and the rest


def _column(phase: str) -> str:
    return phase if phase in PHASES else "other"


def batches_of(m: Measurement) -> list[Batch]:
    out = []
    for before, after in zip(m.marks, m.marks[1:]):
        seconds = dict.fromkeys(COLUMNS, 0.0)
        for phase, total in after.phases.items():
            seconds[_column(phase)] += total - before.phases.get(phase, 0.0)
        seconds["rest"] = after.elapsed - before.elapsed - sum(seconds.values())  # what no phase claims
        out.append(Batch(before.env_steps, after.env_steps, seconds))
    return out


@dataclass
class Projection:
    seconds: dict[str, float | None]  # per column, for the full run; None: the short run cannot tell
    notes: list[str] = field(default_factory=list)

    @property
    def total(self) -> float | None:
        return None if any(v is None for v in self.seconds.values()) else sum(self.seconds.values())


def project(plan: Plan, m: Measurement, full_steps: int) -> Projection:
    """Each column's seconds in the full run, from the short run ``m`` and the recipe's schedule ``plan``."""
    batches, ran = batches_of(m), m.results.env_steps
    notes: list[str] = []
    unmeasured: dict[str, list[str]] = {}  # why -> the columns it leaves unknown
    acting_from = max(plan.fixed_until, plan.acting_from)
    rounds_from = max(plan.fixed_until, plan.rounds_from)

    def per_step(column: str, start: int) -> float | None:  # one-off part as measured, then per env step
        if ran < start or not [b for b in batches if b.end > start]:
            unmeasured.setdefault(f"the short run ({ran:,} steps) does not get past step {start:,}", []).append(column)
            return None
        once = sum(b.seconds[column] for b in batches if b.end <= start)
        later = [b for b in batches if b.end > start]
        return once + sum(b.seconds[column] for b in later) / sum(b.end - b.start for b in later) * (full_steps - start)

    round_rates: list[float] = []
    rounds = [b for b in batches if b.end > rounds_from]
    if plan.skips_last_round and rounds and rounds[-1] is batches[-1]:
        rounds = rounds[:-1]  # the run's last batch has no round after it
    full_rounds = sum(1 for _, end in plan.batches if end > rounds_from) - plan.skips_last_round

    def per_round(column: str) -> float | None:  # one-off part as measured, then per round of updates
        if ran < rounds_from or not rounds:
            unmeasured.setdefault(f"the short run ({ran:,} steps) has no round of updates after step {rounds_from:,}",
                                  []).append(column)
            return None
        once = sum(b.seconds[column] for b in batches if b.end <= rounds_from)
        round_rates.append(sum(b.seconds[column] for b in rounds) / len(rounds))
        return once + round_rates[-1] * full_rounds

    seconds: dict[str, float | None] = {"acting": per_step("acting", acting_from)}
    for column in ("policy_update", "evaluation", "other"):
        seconds[column] = per_round(column)
    seconds["model_fit"] = per_round("model_fit") if plan.model_fit == "per_round" else _project_fits(plan, m, notes)
    rest = per_step("rest", max(acting_from, rounds_from))
    if rest is not None:  # plus setup (before the loop), and the final checkpoint's cost for each of the full run's
        checkpoints = max(1, full_steps // plan.checkpoint_every) if plan.checkpoint_every else 1
        rest += m.marks[0].elapsed + (m.results.wall_clock_s - m.marks[-1].elapsed) * checkpoints
    seconds["rest"] = rest
    notes[:0] = [f"{', '.join(columns)}: unknown, {why}" for why, columns in unmeasured.items()]
    full_batch = dict(plan.batches)
    if any(round_rates) and batches and batches[-1].end < full_batch.get(batches[-1].start, batches[-1].end):
        notes.append(f"the short run's last batch is cut short ({batches[-1].end - batches[-1].start:,} of "
                     f"{full_batch[batches[-1].start] - batches[-1].start:,} steps): per-round rates are biased")
    return Projection({c: seconds[c] for c in COLUMNS}, notes)


def minibatch_steps(fit_rows: list[tuple[int, int | None]], fitter: dict[str, Any], epochs: float) -> float:
    """A DynamicsTrainer's optimiser steps over the fits ``fit_rows``: ``epochs`` x ceil(training rows / batch size)
    each, the hold-out (from all rows, or from the newest only) left out of the training rows."""
    total = 0.0
    for rows, newest in fit_rows:
        held_out = min(int((rows if newest is None else newest) * fitter["holdout_ratio"]), fitter["max_holdout"])
        total += epochs * math.ceil((rows - held_out) / fitter["batch_size"])
    return total


def _project_fits(plan: Plan, m: Measurement, notes: list[str]) -> float | None:
    """Model fits that grow with the data: seconds per unit of work, times the full run's work."""
    fits = m.fits
    if not fits:
        notes.append("model_fit: the short run fitted no model")
        return None
    fit_seconds = sum(b.seconds["model_fit"] for b in batches_of(m))
    work = sum(f.rows * f.work if plan.model_fit == "per_row_evaluation" else f.work for f in fits)
    if not work:
        notes.append("model_fit: the short run's fits did no work to measure")
        return None
    if plan.model_fit == "per_row_evaluation":  # PILCO's GP: each objective evaluation costs O(rows)
        warm = fits[1:] or fits  # the first fit starts cold; the later ones from the last fit's hyperparameters
        evaluations = sum(f.work for f in warm) / len(warm)
        cost = fit_seconds / work
        rows = sum(r for r, _ in plan.fit_rows)
        at_cap = cost * rows * m.fitter["max_evaluations"] / 3600
        notes.append(f"model_fit: {cost * 1e6:.3g} µs per (row x evaluation), {len(plan.fit_rows):,} fits at "
                     f"{evaluations:.0f} evaluations each (the short run's warm-started mean); <= {at_cap:.3g} h at "
                     f"L-BFGS's cap of {m.fitter['max_evaluations']}; the per-row cost is the short run's, at few rows "
                     f"(benchmarks/pilco_iteration.py measures it by data size)")
        return cost * rows * evaluations
    fitter = m.fitter
    cost = fit_seconds / work
    early = fitter["early_stopping"] and fitter["holdout_ratio"] > 0
    epochs = min(fitter["epochs"], sum(f.epochs for f in fits) / len(fits)) if early else fitter["epochs"]

    def steps(epochs_per_fit: float) -> float:
        return minibatch_steps(plan.fit_rows, fitter, epochs_per_fit)

    note = (f"model_fit: {cost * 1e3:.3g} ms per minibatch step ({sum(f.work for f in fits):,} in {len(fits)} fits), "
            f"x {steps(epochs):,.0f} steps in the full run's {len(plan.fit_rows):,} fits of up to "
            f"{max(r for r, _ in plan.fit_rows):,} rows at {epochs:.3g} epochs each")
    if early:
        note += (f" (early-stopped: the short run's mean; <= {cost * steps(fitter['epochs']) / 3600:.3g} h at the "
                 f"{fitter['epochs']}-epoch cap)")
    notes.append(note)
    return cost * steps(epochs)


# ---- running and reporting ----------------------------------------------------------------------------------
def measure(recipe, algo: str, env: str, budget: int, run_dir: Path, seed: int = 0, extra: tuple[str, ...] = ()
            ) -> Measurement:
    """A short run of ``recipe`` at its defaults (and the overrides ``extra``, which the tests use), recorded."""
    m = Measurement(algo, env, budget)
    overrides = [f"env={env}", f"seed={seed}", f"total_steps={budget}", f"run_dir={run_dir}", "progress=false", *extra]
    try:
        settings = recipe.settings(overrides)
        with recording(m):
            m.results = recipe.module().train(settings)
    except ConfigError as exc:
        m.error = f"invalid settings: {'; '.join(exc.problems)}"
    except Exception as exc:  # one recipe's failure is a row of the table, not the end of the benchmark
        m.error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    return m


def _number(x: float) -> str:
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def _hours(seconds: float | None) -> str:
    return "n/a" if seconds is None else _number(seconds / 3600)


def table(rows: list[tuple[Measurement, Projection | None]], recipes: dict[str, Recipe], full_steps: int,
          practical_hours: float, threads: int) -> str:
    paper = paper_results()["wall_clock_hours"]
    per_k = full_steps / 1000
    header = ["algorithm", "env", "short run", "acting / planning", "model fitting", "policy updates", "evaluation",
              "other phases", "rest", "total", f"projected h ({full_steps // 1000}k steps)", "paper h",
              f"practical on a 2-core CPU? (< {practical_hours:g} h)"]
    lines, notes = [], []
    for m, p in rows:
        recipe = recipes[m.algorithm]
        name, published = recipe.display_name, paper.get(recipe.paper_key, {}).get(m.env)
        paper_cell = "-" if published is None else f"{published:g}"
        if p is None:
            lines.append([name, m.env, f"{m.budget:,} steps", *["-"] * 7, "n/a", paper_cell, f"failed: {m.error}"])
            continue
        r = m.results
        cells = ["n/a" if p.seconds[c] is None else _number(p.seconds[c] / per_k) if p.seconds[c] else "-"
                 for c in COLUMNS]
        total = p.total
        if total is None:
            known = sum(v for v in p.seconds.values() if v is not None)
            verdict, hours = "n/a (a longer short run tells)", f">= {_hours(known)}"
        else:
            verdict = "yes" if total / 3600 < practical_hours else f"no: {LAUNCHERS_HINT}"
            hours = _hours(total)
        lines.append([name, m.env, f"{r.env_steps:,} steps, {_number(r.wall_clock_s)} s", *cells,
                      "n/a" if total is None else _number(total / per_k), hours, paper_cell, verdict])
        notes += [f"- {name} {m.env}: {note}" for note in p.notes]
    text = [
        f"Seconds per 1,000 env steps of each phase, averaged over the projected {full_steps:,}-step run, at each "
        f"recipe's default settings; {threads} torch thread(s) per run on a {os.cpu_count()}-core {platform.machine()} "
        f"host (torch {torch.__version__}, {time.strftime('%Y-%m-%d')}). Measured by "
        "a short run of each (`short run`: its steps and wall-clock), projected as follows. Acting / planning "
        "(the collector: env steps plus the policy or planner) and the rest (setup, bookkeeping, checkpoints): the "
        "warm-up (random phase) as measured, then seconds per env step; checkpoints at the short run's last one's "
        "cost (a lower bound where the buffer grows). Policy updates, evaluation, other phases (MB-MF: relabelling) and per-batch model fits (SVG, SLBO, "
        "GPS): seconds per round of updates x the full run's rounds. Model fits that grow with the data (RS, PETS, "
        "ME-TRPO, MB-MPO): seconds per minibatch step x the minibatch steps of the full run's fits (epochs x "
        "training rows / batch size as the recipe stores and holds out; early-stopped fits at the short run's mean "
        "epochs); PILCO's GP: seconds per (row x objective evaluation) x the full run's. MB-MF's pretraining and "
        "GPS's first iterations (the dynamics window filling) as measured. Paper h: the paper's wall-clock for "
        "200k steps on its own hardware (where it gives one). GT-RS and GT-CEM step MuJoCo on all cores (the "
        "recipes' default), whatever the torch threads.",
        "",
        markdown_table(header, lines),
    ]
    if notes:
        text += ["", "How each projection was made, and what the short run could not tell:", "", *notes]
    return "\n".join(text) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    recipes = find_recipes()
    paper_order = {key: i for i, key in enumerate(paper_results()["table1"])}  # the paper's rows, then the others
    known = sorted(recipes, key=lambda a: (paper_order.get(recipes[a].paper_key, len(paper_order)), a))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithms", nargs="+", default=known, metavar="ALGO", help=f"default: all ({' '.join(known)})")
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), metavar="ENV")
    parser.add_argument("--steps", nargs="+", default=[], metavar="[ALGO=]N",
                        help="the short runs' budget: N for every algorithm, ALGO=N for one (default: per recipe)")
    parser.add_argument("--full-steps", type=int, default=200_000, help="the run to project (the paper's 200k)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--practical-hours", type=float, default=24.0, help="projected hours a 2-core CPU is practical for")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--runs-dir", type=Path, default=None, help="keep the short runs here (default: a temporary folder)")
    parser.add_argument("--out", type=Path, default=None, help="write the markdown table here (and the raw numbers beside it)")
    args = parser.parse_args(argv)
    for algo in args.algorithms:
        if algo not in recipes:
            parser.error(f"unknown algorithm {algo!r}; valid: {', '.join(known)}")
    for env in args.envs:
        problem = task_problem(env)
        if problem is not None:
            parser.error(problem)
    budgets: dict[str, int] = {}
    for item in args.steps:
        algo, sep, count = item.rpartition("=")
        if sep and algo not in args.algorithms:
            parser.error(f"--steps {item}: {algo!r} is not one of the algorithms run ({', '.join(args.algorithms)})")
        if not count.isdigit() or int(count) < 1:
            parser.error(f"--steps {item}: expected N or ALGO=N with N an integer >= 1")
        for target in ([algo] if sep else [a for a in args.algorithms if a not in budgets]):
            budgets[target] = int(count)
    for key, value in (("--full-steps", args.full_steps), ("--threads", args.threads)):
        if value < 1:
            parser.error(f"{key} {value}: expected an integer >= 1")
    args.budgets, args.recipes = budgets, recipes
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.runs_dir is not None:
        run_all(args, args.runs_dir)
    else:
        with tempfile.TemporaryDirectory(prefix="recipe_wallclock_") as runs_dir:
            run_all(args, Path(runs_dir))


def run_all(args: argparse.Namespace, runs_dir: Path) -> None:
    rows: list[tuple[Measurement, Projection | None]] = []
    todo = [(a, e) for a in args.algorithms for e in args.envs]
    for i, (algo, env) in enumerate(todo, 1):
        recipe = args.recipes[algo]
        try:
            full = recipe.settings([f"env={env}", f"total_steps={args.full_steps}", "progress=false"])
            plan = recipe.plan(full, args.full_steps)
        except ConfigError as exc:
            rows.append((Measurement(algo, env, 0, error=f"invalid settings: {'; '.join(exc.problems)}"), None))
            continue
        budget = args.budgets.get(algo, plan.budget)
        print(f"[{i}/{len(todo)}] {algo} on {env}: {budget:,} steps ...", file=sys.stderr, flush=True)
        m = measure(recipe, algo, env, budget, runs_dir / algo / env_folder(env), args.seed)
        projection = None if m.error else project(plan, m, args.full_steps)
        print(f"[{i}/{len(todo)}] {algo} on {env}: " + (m.error or f"{m.results.wall_clock_s:.0f} s, projected "
              f"{_hours(projection.total)} h for {args.full_steps:,} steps"), file=sys.stderr, flush=True)
        rows.append((m, projection))
        if args.out:  # after every run: a long benchmark cut short keeps what it measured
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(table(rows, args.recipes, args.full_steps, args.practical_hours, args.threads))
            raw = [{**asdict(m), "projection": None if p is None else asdict(p)} for m, p in rows]
            args.out.with_suffix(".json").write_text(json.dumps(raw, indent=1, default=str))
    print(table(rows, args.recipes, args.full_steps, args.practical_hours, args.threads))


if __name__ == "__main__":
    main()
