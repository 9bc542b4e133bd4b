"""Running a sweep: expand the grid, skip what is finished, launch the rest, record every outcome.

A run that recorded other settings than the sweep now asks for is stale (``jobs.stale_settings``): it is moved
aside to ``<run>.stale-<n>/`` and run again, never reused and never averaged with the others.

    out/name/sweep.yaml                    the sweep's settings (rewritten at each start)
    out/name/grid.json                     every job of the grid
    out/name/<algo>/<env>/<variant>/seed<k>/
        results.json, checkpoint.pt, logs/  the recipe's (torchrl_mbrl.record.Run)
        job.json, job.log                  the harness's: status, attempts, exit status, error; the output
    out/name/<algo>/<env>/<variant>/seed<k>.stale-<n>/
        ... and stale.json                 a stale run's files, as they were, and what differed
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

from torchrl_mbrl.bench.config import SweepConfig
from torchrl_mbrl.bench.grid import Job, check_job_settings, expand_grid
from torchrl_mbrl.bench.jobs import damaged_file, describe_settings, error_line, job_status, mark_finished, stale_run
from torchrl_mbrl.bench.launchers import launch
from torchrl_mbrl.extras import require

yaml = require("yaml", "bench", what="torchrl_mbrl.bench")
tqdm = require("tqdm.auto", "bench", what="torchrl_mbrl.bench").tqdm

__all__ = ["SweepSummary", "run_sweep"]

log = logging.getLogger(__name__)


@dataclass
class SweepSummary:
    """What a call to :func:`run_sweep` did: job keys by outcome."""

    skipped: list[str] = field(default_factory=list)  # finished before this call
    finished: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # key -> error
    interrupted: list[str] = field(default_factory=list)  # killed by a signal: the next call resumes them
    not_run: list[str] = field(default_factory=list)  # failed earlier and retry_failed=false
    damaged: dict[str, str] = field(default_factory=dict)  # key -> which file cannot be read (not run)
    stale: dict[str, str] = field(default_factory=dict)  # key -> the settings that differed (moved aside, run again)

    def __str__(self) -> str:
        lines = [f"{len(self.finished)} finished, {len(self.skipped)} already finished, {len(self.failed)} failed"
                 + (f", {len(self.interrupted)} interrupted" if self.interrupted else "")
                 + (f", {len(self.not_run)} failed earlier (not retried)" if self.not_run else "")
                 + (f", {len(self.damaged)} damaged (not run)" if self.damaged else "")
                 + (f", {len(self.stale)} stale (moved aside, run again)" if self.stale else "")]
        lines += [f"FAILED {key}: {error_line(error)}" for key, error in self.failed.items()]
        lines += [f"DAMAGED {key}: {message}" for key, message in self.damaged.items()]
        lines += [f"STALE {key}: {message}" for key, message in self.stale.items()]
        return "\n".join(lines)


def run_sweep(config: SweepConfig) -> SweepSummary:
    """Run every unfinished job of ``config`` (validated) and return what happened; a failing job is recorded
    in its ``job.json`` and the sweep goes on."""
    jobs = expand_grid(config)
    # every run's settings, by its recipe's schema, before any runs; each job's config (what its results record)
    check_job_settings(config, jobs)
    sweep_dir = config.sweep_dir
    summary = SweepSummary()
    todo: list[Job] = []
    statuses = [job_status(job.to_dict()) for job in jobs]
    for job, status in zip(jobs, statuses):
        if status == "finished":
            summary.skipped.append(job.key)
            if not config.dry_run:
                mark_finished(job.to_dict())
        elif status == "stale":  # another run's settings: kept aside by run_job, and this job run afresh
            summary.stale[job.key] = f"recorded {describe_settings(stale_run(job.to_dict()))}"
            log.warning("run %s is stale: %s", job.key, summary.stale[job.key])
            todo.append(job)
        elif status == "failed" and not config.retry_failed:
            summary.not_run.append(job.key)
        elif status == "damaged":  # the other runs go on; this one waits for the user
            summary.damaged[job.key] = damaged_file(job.run_dir) or "unreadable run files"
            log.warning("run %s not started: %s", job.key, summary.damaged[job.key])
        else:
            todo.append(job)
    if config.dry_run:
        for job, status in zip(jobs, statuses):
            print(f"{status:>8}  {job.key}  {' '.join(job.command()[2:])}")
        print(f"{len(jobs)} jobs, {len(todo)} to run")
        return summary
    sweep_dir.mkdir(parents=True, exist_ok=True)
    (sweep_dir / "sweep.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    (sweep_dir / "grid.json").write_text(json.dumps([job.to_dict() for job in jobs], indent=1))
    log.info("sweep %s: %d jobs, %d finished, %d to run on %s", config.name, len(jobs), len(summary.skipped),
             len(todo), config.launcher)
    started = time.perf_counter()
    progress = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="run", desc=f"sweep {config.name}")
    by_dir = {job.run_dir: job.key for job in todo}

    def on_done(record: dict) -> None:
        key = by_dir[record["job"]["run_dir"]]
        if key in summary.stale and record.get("replaced"):
            summary.stale[key] += f"; the old run is in {record['replaced']['moved_to']}"
        if record["status"] == "finished":
            summary.finished.append(key)
        elif record["status"] == "interrupted":
            summary.interrupted.append(key)
        else:
            summary.failed[key] = record.get("error") or ""
            log.warning("run %s failed (exit status %s): %s", key, record.get("returncode"), record.get("error"))
        progress.update(1)
        progress.set_postfix(failed=len(summary.failed), hours=f"{(time.perf_counter() - started) / 3600:.2f}")

    try:
        if todo:
            launch(config.launcher, [job.to_dict() for job in todo], on_done, config=config)
    finally:
        progress.close()
    return summary
