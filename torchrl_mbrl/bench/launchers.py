"""Where a sweep's jobs run: a local process pool, a Ray cluster, or Slurm through submitit.

Every launcher executes :func:`~torchrl_mbrl.bench.jobs.run_job` on each job and hands the outcomes to
``on_done`` as they arrive. Ray and Slurm need the sweep folder on a file system their workers share.
"""
from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from torchrl_mbrl.bench.jobs import run_job

__all__ = ["launch"]

Outcome = dict[str, Any]


def launch_local(jobs: list[dict], on_done: Callable[[Outcome], None], *, parallel: int) -> None:
    """A pool of ``parallel`` workers, each running one job's process at a time."""
    pool = ThreadPoolExecutor(parallel)
    try:
        for future in as_completed([pool.submit(run_job, job) for job in jobs]):
            on_done(future.result())
    finally:  # on Ctrl-C start nothing new; the running recipes get the same SIGINT and stop
        pool.shutdown(wait=True, cancel_futures=True)


def launch_ray(jobs: list[dict], on_done: Callable[[Outcome], None], *, address: str | None, threads: int,
               parallel: int) -> None:
    """Ray core tasks (``num_cpus=threads`` each) on the cluster at ``address``, or on a fresh local instance of
    ``parallel * threads`` CPUs."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError('launcher=ray needs Ray: pip install -e ".[ray]"') from exc
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else parallel * threads, include_dashboard=False,
                 log_to_driver=False)
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(run_job)
        pending = [task.remote(job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_done(ray.get(done[0]))
    finally:
        if started:
            ray.shutdown()


def launch_slurm(jobs: list[dict], on_done: Callable[[Outcome], None], *, folder: Path, threads: int, name: str,
                 parameters: dict[str, Any]) -> None:
    """One Slurm job array through submitit. ``parameters`` are submitit's (``slurm_partition``, ``timeout_min``,
    ``mem_gb``, ``slurm_array_parallelism``, ...); ``cluster: local`` runs them on this machine (submitit's
    local executor) and ``cluster: debug`` in this process."""
    try:
        import submitit
    except ImportError as exc:
        raise ImportError('launcher=slurm needs submitit: pip install -e ".[slurm]"') from exc
    parameters = dict(parameters)
    executor = submitit.AutoExecutor(folder=folder, cluster=parameters.pop("cluster", None))
    executor.update_parameters(**{"name": name, "cpus_per_task": threads, "timeout_min": 24 * 60, **parameters})
    submitted = executor.map_array(run_job, jobs)
    for job in submitit.helpers.as_completed(submitted):
        on_done(job.result())


def launch(launcher: str, jobs: list[dict], on_done: Callable[[Outcome], None], *, config) -> None:
    if launcher == "local":
        launch_local(jobs, on_done, parallel=config.parallel_jobs)
    elif launcher == "ray":
        launch_ray(jobs, on_done, address=config.address, threads=config.threads, parallel=config.parallel_jobs)
    elif launcher == "slurm":
        launch_slurm(jobs, on_done, folder=config.sweep_dir / "submitit", threads=config.threads, name=config.name,
                     parameters=config.slurm)
    else:
        raise ValueError(f"unknown launcher {launcher!r}; valid: local, ray, slurm")
