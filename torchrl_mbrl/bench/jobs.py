"""Running one job: its own process, a lock on its folder, and a ``job.json`` saying how it went.

``run_job`` is what every launcher executes (a pool thread, a Ray task, a Slurm job): it takes the run
folder's lock (so a restarted sweep never runs a job twice at once: it waits for a straggler instead),
skips a finished run, and otherwise runs the recipe with ``resume=true`` so an interrupted run continues
from its last checkpoint. The outcome (``finished`` / ``failed`` / ``interrupted``, exit status, error) goes to
``run_dir/job.json``; the recipe's output to ``run_dir/job.log``.

A run whose ``results.json`` recorded settings other than the ones the sweep now asks for (an edited sweep
file, a recipe's changed default) is *stale*: it is neither reused nor resumed. ``run_job`` moves its files
aside to ``<run_dir>.stale-<n>/`` (with a ``stale.json`` naming what differs) and runs the job afresh, so the
sweep ends with every run at its current settings and no recorded result is overwritten or lost.
"""
from __future__ import annotations

import fcntl
import json
import logging
import os
import re
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from torchrl_mbrl.bench.grid import Job
from torchrl_mbrl.record import RunResults
from torchrl_mbrl.record.files import RunDirBusyError, RunDirLock
from torchrl_mbrl.record.results import DamagedFileError, json_safe, read_json
from torchrl_mbrl.record.run import RESUMABLE_CHANGES

__all__ = ["JOB_FILE", "STALE_FILE", "describe_settings", "job_status", "mark_finished", "move_aside",
           "read_job_record", "run_job", "stale_run", "stale_settings"]

log = logging.getLogger(__name__)

JOB_FILE = "job.json"
LOG_FILE = "job.log"
STALE_FILE = "stale.json"  # in a moved-aside run: what differed, and where it was
#: a moved-aside run's folder: ``seed0.stale-1``
STALE_DIR = re.compile(r"^(?P<name>.+)\.stale-(?P<n>\d+)$")


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def read_job_record(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    path = Path(run_dir) / JOB_FILE
    return read_json(path) if path.exists() else None


def _load_results(run_dir: Path) -> RunResults | None:
    path = run_dir / "results.json"
    return RunResults.load(path) if path.exists() else None


def stale_settings(job: dict[str, Any], results: RunResults) -> dict[str, tuple[Any, Any]]:
    """``{key: (recorded, asked)}``: the settings ``results`` recorded with another value than ``job`` (a
    :meth:`Job.to_dict` whose ``config`` :func:`~torchrl_mbrl.bench.grid.resolve_job_configs` filled) asks for.

    The settings a resume may change (``run_dir``, the logger, ``checkpoint_every``, ...) do not count, nor does
    ``total_steps`` (a budget of its own: see ``run_job``); a key only one side has (a setting the recipe gained
    or lost since the run, or one the recipe derives and records) cannot be compared and does not count either.
    A job without a resolved ``config`` is never stale."""
    asked, recorded = job.get("config") or {}, results.config
    # compared as the results file holds them (an inf setting is recorded as null)
    return {key: (recorded[key], asked[key]) for key in sorted(asked)
            if key in recorded and key not in RESUMABLE_CHANGES and json_safe(recorded[key]) != json_safe(asked[key])}


def stale_run(job: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """:func:`stale_settings` of the run in the job's folder; ``{}`` if it has no ``results.json``."""
    results = _load_results(Path(job["run_dir"]))
    return stale_settings(job, results) if results is not None else {}


def describe_settings(differs: dict[str, tuple[Any, Any]], asked: str = "now") -> str:
    """``"batch_size (32 recorded, 64 now)"`` for each key of :func:`stale_settings`."""
    return ", ".join(f"{key} ({old!r} recorded, {new!r} {asked})" for key, (old, new) in differs.items())


def move_aside(run_dir: Path, differs: dict[str, tuple[Any, Any]]) -> Path:
    """Move a stale run's files (all but the locks, which the caller holds) to ``<run_dir>.stale-<n>/`` (the first
    free ``n``) with a :data:`STALE_FILE` naming what differs; returns that folder.

    ``results.json`` moves last: a crash midway leaves it behind, so the next call finds the run stale again and
    moves the rest, and a fresh run never resumes the old checkpoint."""
    n = 1
    while (target := run_dir.with_name(f"{run_dir.name}.stale-{n}")).exists():
        n += 1
    target.mkdir()
    _write_json(target / STALE_FILE, {"moved_from": str(run_dir), "moved": time.time(),
                                      "differs": {k: {"recorded": old, "asked": new} for k, (old, new) in differs.items()}})
    entries = sorted((p for p in run_dir.iterdir() if p.name not in (".lock", "run.lock")),
                     key=lambda p: p.name == "results.json")
    for entry in entries:
        os.replace(entry, target / entry.name)
    return target


def _finished(results: RunResults | None, run_dir: Path, total_steps: int) -> RunResults | None:
    if results is None or results.status != "finished":
        return None
    if results.total_steps != total_steps:
        raise ValueError(f"{run_dir} finished a {results.total_steps}-step run; this sweep asks {total_steps} steps: "
                         f"use another sweep name (or out) for a different budget")
    return results


def _finished_results(run_dir: Path, total_steps: int) -> RunResults | None:
    return _finished(_load_results(run_dir), run_dir, total_steps)


def job_status(job: dict[str, Any]) -> str:
    """``finished``, ``failed``, ``interrupted`` (killed by a signal), ``running`` (started and not ended: still
    going, or its sweep was killed), ``pending``, ``stale`` (its ``results.json``, finished or not, recorded
    other settings than the job asks for: :func:`stale_settings`), or ``damaged`` (its ``results.json`` or
    ``job.json`` cannot be read: :func:`damaged_file` says which)."""
    run_dir = Path(job["run_dir"])
    try:
        results = _load_results(run_dir)
        record = read_job_record(run_dir)
        if record and record.get("settings_mismatch"):  # moving it aside again would only loop: a bug to report
            return "failed"
        if results is not None and stale_settings(job, results):
            return "stale"
        if _finished(results, run_dir, job["total_steps"]) is not None:
            return "finished"
    except DamagedFileError:
        return "damaged"
    return record["status"] if record else "pending"


def mark_finished(job: dict[str, Any]) -> dict[str, Any]:
    """The ``job.json`` record of a run whose results say finished, rewritten if it says otherwise (a killed
    sweep's leftover process finished the run after the sweep had written ``running``)."""
    run_dir = Path(job["run_dir"])
    record = read_job_record(run_dir) or {"attempts": 0}
    if record.get("status") != "finished":
        record.update(job=job, status="finished", error=None)
        _write_json(run_dir / JOB_FILE, record)
    return record


def damaged_file(run_dir: str | os.PathLike) -> str | None:
    """What is damaged in a run folder (the message naming the file), or None."""
    for name in ("results.json", JOB_FILE):
        path = Path(run_dir) / name
        if path.exists():
            try:
                read_json(path) if name == JOB_FILE else RunResults.load(path)
            except DamagedFileError as exc:
                return str(exc)
    return None


def _error_tail(log: Path, lines: int = 20) -> str:
    if not log.exists():
        return ""
    return "\n".join(log.read_text(errors="replace").splitlines()[-lines:])


# the line a failing recipe ends with: Python's "ValueError: ...", or a recipe's own "error: ..." (bad settings)
_ERROR_LINE = re.compile(r"^(?:[A-Za-z_][\w.]*(?:Error|Exception|Interrupt|Exit)\b|error:)")


def recipe_error(tail: str) -> str | None:
    """The recipe's own error in the end of its output: from the last exception line (or ``error:`` line) to
    the end, without Hydra's advice on ``HYDRA_FULL_ERROR``; None if there is none."""
    lines = [line for line in tail.splitlines() if "HYDRA_FULL_ERROR" not in line]
    starts = [i for i, line in enumerate(lines) if _ERROR_LINE.match(line)]
    return "\n".join(lines[starts[-1]:]).strip() if starts else None


def error_line(error: str | None) -> str:
    """One line for a summary: the first line of the recipe's error (a traceback's exception line), else the last."""
    if not error:
        return "?"
    found = recipe_error(error)
    return found.splitlines()[0] if found else error.strip().splitlines()[-1]


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run one job (a :meth:`Job.to_dict`) to its end; returns its ``job.json`` record."""
    run_dir = Path(job["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / ".lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # another process (e.g. a killed sweep's straggler) runs it: wait, then skip it
            log.warning("%s is being run by another process: waiting for it", run_dir)
            fcntl.flock(lock, fcntl.LOCK_EX)
        record = read_job_record(run_dir) or {"attempts": 0}
        results = _load_results(run_dir)
        differs = stale_settings(job, results) if results is not None else {}
        if differs:  # a run of other settings: kept whole beside this folder, and the job starts afresh
            guard = RunDirLock(run_dir)
            try:
                guard.acquire()
            except RunDirBusyError as exc:  # a run started by hand in this folder keeps its files; the job fails
                record.update(job=job, status="failed", error=str(exc))
                _write_json(run_dir / JOB_FILE, record)
                return record
            try:
                moved = move_aside(run_dir, differs)
            finally:
                guard.release()
            log.warning("%s recorded other settings than the sweep asks: %s; moved to %s, running it again",
                        run_dir, describe_settings(differs), moved)
            record = {"attempts": 0, "replaced": {"moved_to": str(moved), "differs": {
                key: {"recorded": old, "asked": new} for key, (old, new) in differs.items()}}}
        elif _finished(results, run_dir, job["total_steps"]) is not None:
            return mark_finished(job)
        command = Job(**job).command()  # built where the job runs: that machine's Python
        threads = str(job.get("threads", 1))
        # HYDRA_FULL_ERROR: the whole traceback in job.log, ending with the recipe's own error
        # the driver's registrations (Job.environ) reach the recipe wherever the launcher runs it
        environ = {**os.environ, **(job.get("environ") or {}), "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "PYTHONUNBUFFERED": "1",
                   "HYDRA_FULL_ERROR": "1"}
        record.update(job=job, status="running", attempts=record["attempts"] + 1, host=socket.gethostname(),
                      started=time.time(), command=command, returncode=None, error=None)
        _write_json(run_dir / JOB_FILE, record)
        log_path = run_dir / LOG_FILE
        with open(log_path, "a") as output:
            output.write(f"\n=== attempt {record['attempts']} on {record['host']}: {' '.join(command)}\n")
            output.flush()
            # the child inherits the lock's descriptor: the lock lasts as long as the recipe does
            done = subprocess.run(command, env=environ, stdout=output, stderr=subprocess.STDOUT,
                                  pass_fds=(lock.fileno(),))
        record.update(returncode=done.returncode, ended=time.time())
        try:
            finished = _finished_results(run_dir, job["total_steps"])
            if finished is not None and stale_settings(job, finished):
                # the recipe recorded other values than the harness resolved: the next sweep would call the run
                # stale again, so say so now instead of re-running it at every call
                record["settings_mismatch"] = True
                raise ValueError(f"{run_dir} recorded other settings than the sweep resolved for it: "
                                 f"{describe_settings(stale_settings(job, finished), 'resolved')}; the harness "
                                 f"and the recipe disagree (a bug to report)")
        except ValueError as exc:
            finished, record["error"] = None, str(exc)
        if done.returncode == 0 and finished is not None:
            record["status"] = "finished"
        else:
            results_path = run_dir / "results.json"
            results = RunResults.load(results_path) if results_path.exists() else None
            recorded = results.error if results is not None else None
            tail = _error_tail(log_path)
            # killed by a signal or Ctrl-C (the run records "interrupted"): not the run's fault, so a rerun always
            # resumes it
            interrupted = (done.returncode < 0 or done.returncode in (130, 143) or "KeyboardInterrupt" in (recorded or tail)
                           or (results is not None and results.status == "interrupted"))
            record.update(status="interrupted" if interrupted else "failed", log_tail=tail,
                          error=record["error"] or recorded or recipe_error(tail) or tail or f"exit status {done.returncode}")
        _write_json(run_dir / JOB_FILE, record)
        return record
