"""Running one job: its own process, a lock on its folder, and a ``job.json`` saying how it went.

``run_job`` is what every launcher executes (a pool thread, a Ray task, a Slurm job): it takes the run
folder's lock (so a restarted sweep never runs a job twice at once: it waits for a straggler instead),
skips a finished run, and otherwise runs the recipe with ``resume=true`` so an interrupted run continues
from its last checkpoint. The outcome (``finished`` / ``failed`` / ``interrupted``, exit status, error) goes to
``run_dir/job.json``; the recipe's output to ``run_dir/job.log``.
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
from torchrl_mbrl.record.results import DamagedFileError, read_json

__all__ = ["JOB_FILE", "job_status", "mark_finished", "read_job_record", "run_job"]

log = logging.getLogger(__name__)

JOB_FILE = "job.json"
LOG_FILE = "job.log"


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def read_job_record(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    path = Path(run_dir) / JOB_FILE
    return read_json(path) if path.exists() else None


def _finished_results(run_dir: Path, total_steps: int) -> RunResults | None:
    path = run_dir / "results.json"
    if not path.exists():
        return None
    results = RunResults.load(path)
    if results.status != "finished":
        return None
    if results.total_steps != total_steps:
        raise ValueError(f"{run_dir} finished a {results.total_steps}-step run; this sweep asks {total_steps} steps: "
                         f"use another sweep name (or out) for a different budget")
    return results


def job_status(job: dict[str, Any]) -> str:
    """``finished``, ``failed``, ``interrupted`` (killed by a signal), ``running`` (started and not ended: still
    going, or its sweep was killed), ``pending``, or ``damaged`` (its ``results.json`` or ``job.json`` cannot
    be read: :func:`damaged_file` says which)."""
    run_dir = Path(job["run_dir"])
    try:
        if _finished_results(run_dir, job["total_steps"]) is not None:
            return "finished"
        record = read_job_record(run_dir)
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
        if _finished_results(run_dir, job["total_steps"]) is not None:
            return mark_finished(job)
        command = Job(**job).command()  # built where the job runs: that machine's Python
        threads = str(job.get("threads", 1))
        # HYDRA_FULL_ERROR: the whole traceback in job.log, ending with the recipe's own error
        environ = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "PYTHONUNBUFFERED": "1",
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
        except ValueError as exc:
            finished, record["error"] = None, str(exc)
        if done.returncode == 0 and finished is not None:
            record["status"] = "finished"
        else:
            results_path = run_dir / "results.json"
            recorded = RunResults.load(results_path).error if results_path.exists() else None
            tail = _error_tail(log_path)
            # killed by a signal or Ctrl-C: not the run's fault, so a rerun always resumes it
            interrupted = done.returncode < 0 or done.returncode == 130 or "KeyboardInterrupt" in (recorded or tail)
            record.update(status="interrupted" if interrupted else "failed", log_tail=tail,
                          error=record["error"] or recorded or recipe_error(tail) or tail or f"exit status {done.returncode}")
        _write_json(run_dir / JOB_FILE, record)
        return record
