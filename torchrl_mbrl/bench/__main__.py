"""The benchmark harness's command line.

    python -m torchrl_mbrl.bench run algos=[pets_cem,sac] envs=[CartPole,Pendulum] seeds=4 total_steps=200000
    python -m torchrl_mbrl.bench run config=benchmarks/sweeps/small_envs.yaml launcher=ray address=auto
    python -m torchrl_mbrl.bench status config=benchmarks/sweeps/small_envs.yaml
    python -m torchrl_mbrl.bench report config=benchmarks/sweeps/small_envs.yaml      # or dir=<sweep folder>

``run`` and ``status`` take the sweep settings of :class:`~torchrl_mbrl.bench.SweepConfig` as ``key=value``;
``report`` takes ``dir`` (the sweep folder, or several as ``[a,b]``, reported together; default ``out/name`` of
the settings), ``to`` (default ``<dir>/report``; several folders need one), ``window``, ``tables`` (only those
tables, e.g. ``[overview]``) and ``baselines`` (the ``random.csv`` of ``benchmarks/random_baseline.py``: a random
policy's row in the overview). ``envs`` take any env string (a suite name, ``gym:<id>``, ``dmc:<domain>-<task>``,
a registered name; the jobs see the modules of ``$TORCHRL_MBRL_ENVS``). ``run`` exits with status 1 if any run
failed, was interrupted or has a damaged ``results.json`` / ``job.json`` (named, not run; the others go on). A run whose ``results.json``
recorded other settings than the sweep now asks for (an edited sweep file) is ``stale`` in ``status``; ``run``
moves it aside, whole, to ``<run>.stale-<n>/`` and runs it again; ``report`` lists it apart. A user error (an
unknown setting, algorithm or env, a missing file, bad seeds) prints one line and exits with status 2; ``--help``
prints this and every sweep setting with its default.
"""
from __future__ import annotations

import logging
import sys
from collections import Counter
from pathlib import Path

from torchrl_mbrl.bench.config import SweepConfig, load_sweep_config, parse_overrides
from torchrl_mbrl.bench.grid import expand_grid, resolve_job_configs
from torchrl_mbrl.bench.jobs import describe_settings, job_status, stale_run
from torchrl_mbrl.bench.report import write_report
from torchrl_mbrl.bench.sweep import run_sweep
from torchrl_mbrl.extras import require
from torchrl_mbrl.recipe.help import dataclass_help

yaml = require("yaml", "bench", what="torchrl_mbrl.bench")

COMMANDS = ("run", "status", "report")


def _report(args: list[str]) -> int:
    values = parse_overrides(args)
    base = yaml.safe_load(Path(values.pop("config")).read_text()) if "config" in values else {}
    valid = ("dir", "to", "window", "name", "out", "tables", "baselines")
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise ValueError(f"unknown report setting(s) {', '.join(unknown)}; valid: config, {', '.join(valid)}")
    settings = SweepConfig(name=values.get("name", base.get("name", "sweep")), out=values.get("out", base.get("out", "runs/bench")))
    dirs = values.get("dir") or settings.sweep_dir
    sweep_dir = [Path(d) for d in dirs] if isinstance(dirs, list) else Path(dirs)
    out = write_report(sweep_dir, values.get("to"), window=int(values.get("window", base.get("window", 5000))),
                       tables=values.get("tables"), baselines=values.get("baselines"))
    if not values.get("tables"):  # only the tables asked for: no report.md
        print((out / "report.md").read_text())
    print(f"report written to {out}")
    return 0


def help_text() -> str:
    """This module's docstring, then every sweep setting: its type, default and description
    (:class:`~torchrl_mbrl.bench.SweepConfig`)."""
    return f"{__doc__.rstrip()}\n\nsweep settings (key=value, or keys of a config=<file>.yaml):\n{dataclass_help(SweepConfig)}"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("-h", "--help", "help"):
        print(help_text())
        return 0
    if not argv or argv[0] not in COMMANDS:
        print(__doc__)
        print(f"expected a command, one of: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    try:
        return _command(argv[0], argv[1:])
    except (ValueError, KeyError, FileNotFoundError, yaml.YAMLError) as exc:  # the user's input: one line, no traceback
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {message}", file=sys.stderr)
        return 2


def _command(command: str, args: list[str]) -> int:
    if command == "report":
        return _report(args)
    config = load_sweep_config(args)
    if command == "status":
        jobs = expand_grid(config)
        resolve_job_configs(config, jobs)  # what each run should have recorded (bad settings: `run` names them)
        statuses = [(job_status(job.to_dict()), job) for job in jobs]
        for status, job in statuses:
            note = f"  recorded {describe_settings(stale_run(job.to_dict()))}" if status == "stale" else ""
            print(f"{status:>8}  {job.key}{note}")
        print(", ".join(f"{n} {s}" for s, n in Counter(s for s, _ in statuses).most_common()))
        return 0
    summary = run_sweep(config)
    print(summary)
    return 1 if summary.failed or summary.interrupted or summary.damaged else 0


if __name__ == "__main__":
    sys.exit(main())
